"""Tags on a flat ground drawn without GL: each tag's printed face warped into the pixel windows
around it, integrated over the pixel's area.

When the whole view is ground and tags (``Simulator._view_on_ground``), a pinhole camera's image
of a tag is a homography of its print: every pixel's ray meets the plane of the tag's top, and the
plane is lit evenly (a directional light from above and an ambient one; no shadows, no specular).
So the tag windows of the pixel-area camera need no rasterizer: each window is a grid of
``DRAW_POINTS`` x ``DRAW_POINTS`` points a pixel, each point the print's value where its ray meets
the face (``cv2.warpPerspective``, bilinear), then each pixel's points averaged (``cv2.INTER_AREA``
at an integer factor). The points read a copy of the print prefiltered to at most ``TEXEL_POINTS``
points a texel (an area-averaged pyramid in 2^(1/4) steps: what GL's mipmaps do), so an edge's
profile is smooth and not aliased to the point grid; the whole acts like a pixel's box plus a blur
of at most half a pixel, a sensor's pixel behind a sharp lens.

Measured against the GL windows it replaces (the 2x2-point camera, tag 0 at 0.5-2.5 m, yaw 0-80
deg, 6 sub-pixel positions each; the detector's corners against the true projection,
``python bench/render.py --accuracy``): the worst radial corner bias 0.014 px at yaw 0 (GL 0.014),
0.013 at yaw 45 (GL 0.033: its 2x2 points), the largest corner error 0.024 px (GL 0.037); 0.6-1.4 ms
a frame at 2.5-0.5 m against GL's 1.0-3.1 (thread CPU, llvmpipe in the thread).

The gray levels are those GL's fixed lighting gives a white (1, 1, 1) material and the ground's
colour: ``round(255 * min(1, c * (ambient + diffuse)))`` for a colour c, the print black 0 and
white 1, the ground's colour converted to gray with OpenCV's weights as the renderer converts GL's
RGBA (tests/sim/test_sim_render.py compares them with GL's frames for three lights and grounds).
Not drawn: the 2 mm sides of a tag's box (a sliver of ambient gray GL draws at its outer edge,
outside the white margin), and anything but the tags and the ground (the caller then renders with
GL).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

DRAW_POINTS = 4  # points a pixel side: 4 x 4 = 16 points integrated per pixel
TEXEL_POINTS = 2.0  # a pyramid level has texels of at most this many points (half a pixel)
PYRAMID_STEP = 2 ** 0.25  # between pyramid levels: the prefilter changes by 19 % at most
BASE_CELL_PX = 80  # texels per cell of the pyramid's finest level (a 10-cell face: 800 px)
PAD_TEXELS = 2  # a ring of ground level around each level: the bilinear edge blends into ground

Window = tuple[int, int, int, int]  # x0, y0, x1, y1: output pixels, end exclusive, row 0 = top


def lit_level(colour: float, ambient: float, diffuse: float) -> int:
    """The 8-bit gray level of a surface of ``colour`` (0..1) facing a directional light straight
    above it, with the headlight's ambient (MuJoCo's fixed lighting, clamped)."""
    return int(round(255.0 * min(1.0, colour * (ambient + diffuse))))


@dataclass(frozen=True)
class TagFace:
    """One tag's printed face in the image: ``uv`` (4 x 2, pixels, the official image's TL, TR, BR,
    BL corners, pixel-centre convention) and the window around it."""

    tag_id: int
    uv: np.ndarray
    window: Window


class TagDrawer:
    """Draws :class:`TagFace` s into a frame filled with the ground level (see the module).

    ``prints``: per tag id the official image with its white margin (uint8, 0 or 255, square,
    any cells: one texel a cell is enough)."""

    def __init__(self, prints: dict[int, np.ndarray], *, white: int, black: int, ground: int) -> None:
        self.white, self.black, self.ground = white, black, ground
        self._levels: dict[int, list[np.ndarray]] = {}
        for tag_id, img in prints.items():
            cells = img.shape[0]
            level = black + (white - black) * (img.astype(np.float32) / 255.0)
            base = np.kron(level, np.ones((BASE_CELL_PX, BASE_CELL_PX), np.float32))
            levels, n = [], cells * BASE_CELL_PX
            while True:
                lv = base if n == base.shape[0] else cv2.resize(base, (n, n), interpolation=cv2.INTER_AREA)
                lv = np.clip(np.rint(lv), 0, 255).astype(np.uint8)
                levels.append(cv2.copyMakeBorder(lv, *(PAD_TEXELS,) * 4, cv2.BORDER_CONSTANT,
                                                 value=ground))
                if n <= cells:  # down to one texel a cell
                    break
                n = max(cells, int(round(n / PYRAMID_STEP)))
            self._levels[tag_id] = levels  # finest first

    def _level(self, tag_id: int, side_points: float) -> np.ndarray:
        """The coarsest level whose face has at least ``side_points / TEXEL_POINTS`` texels a side."""
        levels = self._levels[tag_id]
        want = side_points / TEXEL_POINTS
        pick = levels[0]
        for lv in levels:
            if lv.shape[0] - 2 * PAD_TEXELS < want:
                break
            pick = lv
        return pick

    def draw(self, out: np.ndarray, faces: Sequence[TagFace]) -> None:
        """Fill each face's window of ``out`` (H x W uint8, already the ground level) with every
        face that reaches into it (the windows of neighbouring tags may overlap)."""
        H, W = out.shape
        P = DRAW_POINTS
        boxes = [(f.uv[:, 0].min(), f.uv[:, 1].min(), f.uv[:, 0].max(), f.uv[:, 1].max()) for f in faces]
        for face in faces:
            x0, y0, x1, y1 = face.window
            x0, y0, x1, y1 = max(0, x0), max(0, y0), min(W, x1), min(H, y1)
            if x1 - x0 < 1 or y1 - y0 < 1:
                continue
            fine = np.full((P * (y1 - y0), P * (x1 - x0)), self.ground, np.uint8)
            for other, (bx0, by0, bx1, by1) in zip(faces, boxes, strict=True):
                if bx1 < x0 - 1 or by1 < y0 - 1 or bx0 > x1 or by0 > y1:
                    continue
                # output pixel u covers points P*u .. P*u + P - 1: point coordinate P*(u + 0.5) - 0.5
                pts = P * (other.uv - (x0, y0) + 0.5) - 0.5
                side = float(np.mean(np.linalg.norm(pts - np.roll(pts, 1, axis=0), axis=1)))
                tex = self._level(other.tag_id, side)
                a, b = PAD_TEXELS - 0.5, tex.shape[0] - PAD_TEXELS - 0.5  # the face's edges, texels
                src = np.array([[a, a], [b, a], [b, b], [a, b]], np.float32)
                H_fine_tex = cv2.getPerspectiveTransform(src, pts.astype(np.float32))
                cv2.warpPerspective(tex, H_fine_tex, (fine.shape[1], fine.shape[0]), dst=fine,
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_TRANSPARENT)
            out[y0:y1, x0:x1] = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)

