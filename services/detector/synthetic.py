"""Synthetic frames with exactly known tag corners, for the tests and bench/detector.py.

A tag (the official image, see :func:`services.detector.detect.official_tag_image`) is a plane seen
by a pinhole camera: its image is a known homography of the tag picture. Frames are rendered at
``SUPERSAMPLE`` times the resolution and box-filtered down (exact area averaging), so edges are
anti-aliased like a real camera's; the true corners are mapped through the same pixel-centre
conventions (OpenCV: centre of the top-left pixel is (0, 0)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from services.detector.detect import official_tag_image

SUPERSAMPLE = 4
_CELL_PX = 24  # tag picture resolution per cell (well above the supersampled frame's)


@dataclass
class TruthTag:
    id: int
    corners: np.ndarray  # (4, 2) TL, TR, BR, BL of the official image, OpenCV pixel centres
    size_px: float
    yaw: float  # rad, direction of the top edge in the image


@dataclass
class Scene:
    image: np.ndarray
    tags: list[TruthTag] = field(default_factory=list)


def _rot(rx: float, ry: float, rz: float) -> np.ndarray:
    cx, sx = math.cos(rx), math.sin(rx)
    cy, sy = math.cos(ry), math.sin(ry)
    cz, sz = math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return Rz @ Rx @ Ry


def tag_homography(center: tuple[float, float], size_px: float, yaw: float, tilt: tuple[float, float],
                   width: int, height: int, tag_side_px: int, cells: int, f: float = 500.0) -> np.ndarray:
    """Homography from the tag picture (``tag_side_px`` square, ``cells`` cells incl. its white
    margin, pixel centres) to the frame (pixel centres). ``size_px``: black-square edge when seen
    face-on at the centre's depth; ``yaw``: in-plane rotation (0 = upright, top edge up)."""
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    black = (cells - 2) / cells  # black square edge, as a fraction of the picture edge (= 1 m)
    Z = f * black / size_px
    t = np.array([(center[0] - cx) * Z / f, (center[1] - cy) * Z / f, Z])
    R = _rot(tilt[0], tilt[1], yaw)
    src = np.array([[-0.5, -0.5], [tag_side_px - 0.5, -0.5], [tag_side_px - 0.5, tag_side_px - 0.5],
                    [-0.5, tag_side_px - 0.5]], dtype=np.float64)  # picture outline, pixel edges
    dst = []
    for x, y in src:
        P = np.array([(x + 0.5) / tag_side_px - 0.5, (y + 0.5) / tag_side_px - 0.5, 0.0])
        X = R @ P + t
        dst.append([f * X[0] / X[2] + cx, f * X[1] / X[2] + cy])
    H = cv2.getPerspectiveTransform(src.astype(np.float32), np.array(dst, dtype=np.float32))
    return H.astype(np.float64)


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    p = np.c_[pts, np.ones(len(pts))] @ H.T
    return p[:, :2] / p[:, 2:3]


def background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """Smooth random texture (a few octaves of noise) around mid grey."""
    img = np.zeros((height, width), np.float32)
    for scale, amp in ((64, 50.0), (16, 20.0), (4, 8.0)):
        small = rng.normal(0.0, amp, (max(2, height // scale), max(2, width // scale))).astype(np.float32)
        img += cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    return np.clip(img + rng.uniform(90, 170), 0, 255)


def render(rng: np.random.Generator, tags: list[dict], *, width: int = 640, height: int = 480,
           family: str = "36h11", noise: float = 2.0, blur: float = 0.0, contrast: float = 1.0,
           bg: np.ndarray | None = None, tag_contrast: float = 1.0) -> Scene:
    """Render ``tags`` (dicts with ``id, center, size_px, yaw, tilt``) over a background.
    ``contrast`` scales the whole frame about mid gray, ``tag_contrast`` the tags' prints only (a
    faint tag: shadow or glare on it, a worn print)."""
    k = SUPERSAMPLE
    base = background(rng, width, height) if bg is None else bg.astype(np.float32)
    hi = cv2.resize(base, (width * k, height * k), interpolation=cv2.INTER_LINEAR)
    # low-res pixel centre x_l <-> high-res pixel centre x_h = k (x_l + 0.5) - 0.5
    A = np.array([[k, 0, (k - 1) / 2.0], [0, k, (k - 1) / 2.0], [0, 0, 1]])
    truths = []
    for spec in tags:
        pic = official_tag_image(spec["id"], family, cell_px=_CELL_PX).astype(np.float32)
        if tag_contrast != 1.0:
            pic = 128.0 + (pic - 127.5) * tag_contrast
        side = pic.shape[0]
        cells = side // _CELL_PX
        H = tag_homography(spec["center"], spec["size_px"], spec.get("yaw", 0.0),
                           spec.get("tilt", (0.0, 0.0)), width, height, side, cells)
        Hh = A @ H
        warped = cv2.warpPerspective(pic, Hh, (width * k, height * k), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        mask = cv2.warpPerspective(np.ones_like(pic), Hh, (width * k, height * k), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        hi = hi * (1.0 - mask) + warped * mask
        c = _CELL_PX
        black = np.array([[c, c], [side - c, c], [side - c, side - c], [c, side - c]], np.float64) - 0.5
        corners = _apply(H, black)
        d = corners[1] - corners[0]
        edge = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, 0), axis=1)))
        truths.append(TruthTag(id=spec["id"], corners=corners, size_px=edge, yaw=math.atan2(d[1], d[0])))
    img = cv2.resize(hi, (width, height), interpolation=cv2.INTER_AREA)
    if blur > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img = (img - 128.0) * contrast + 128.0
    if noise > 0:
        img = img + rng.normal(0.0, noise, img.shape)
    return Scene(image=np.clip(np.round(img), 0, 255).astype(np.uint8), tags=truths)


def random_scene(rng: np.random.Generator, *, width: int = 640, height: int = 480, family: str = "36h11",
                 n_max: int = 3, size_range: tuple[float, float] = (30.0, 200.0), max_tilt_deg: float = 40.0,
                 noise_range: tuple[float, float] = (0.0, 4.0), blur_max: float = 0.8,
                 n_ids: int = 100) -> Scene:
    """1..n_max non-overlapping tags: random id, size, yaw (full circle), tilt, noise, blur, contrast."""
    n = int(rng.integers(1, n_max + 1))
    # One tag per column of a 1 x n grid so they never overlap.
    cols = width / n
    specs = []
    ids = rng.choice(n_ids, size=n, replace=False)
    for i in range(n):
        max_size = min(size_range[1], cols * 0.55, height * 0.55)
        size = float(rng.uniform(size_range[0], max(size_range[0], max_size)))
        half = size * 0.9
        lo, hi = i * cols + half, (i + 1) * cols - half
        u = float(rng.uniform(lo, hi)) if hi > lo else (i + 0.5) * cols
        v = float(rng.uniform(half, height - half))
        tilt = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2)) / math.sqrt(2)
        specs.append(dict(id=int(ids[i]), center=(u, v), size_px=size,
                          yaw=float(rng.uniform(-math.pi, math.pi)), tilt=(float(tilt[0]), float(tilt[1]))))
    return render(rng, specs, width=width, height=height, family=family,
                  noise=float(rng.uniform(*noise_range)), blur=float(rng.uniform(0.0, blur_max)),
                  contrast=float(rng.uniform(0.6, 1.0)))


# Dim or flat light: the gray levels between a tag's black and white, as rates of 255 (26, 31, 38
# levels). random_scene's contrast (0.6-1.0) never goes there, and a faster threshold can lose
# exactly these tags: OpenCV's adaptiveThreshConstant 9 instead of 7 searched the synthetic set
# 1.22x faster with the same recall there and on the real photos, but found 20 instead of 39 of 40
# 100 px tags at 31 levels (bench/detector.py, "low c").
LOW_CONTRASTS = (0.10, 0.12, 0.15)
LOW_CONTRAST_SIZES_PX = (16.0, 24.0, 40.0, 100.0)


def low_contrast_scene(rng: np.random.Generator, contrast: float, size_px: float, *, width: int = 640,
                       height: int = 480, family: str = "36h11", max_tilt_deg: float = 30.0,
                       faint: bool = False) -> Scene:
    """One tag of ``size_px`` at ``contrast`` (a rate of 255 between black and white), any yaw, tilt
    up to ``max_tilt_deg`` per axis, noise 0-3 levels, blur up to 0.8 px, on the textured
    background. ``faint``: only the tag's print has that contrast, the frame around it its full one
    (a dim frame otherwise)."""
    spec = dict(id=int(rng.integers(0, 100)),
                center=(float(rng.uniform(0.19, 0.81) * width), float(rng.uniform(0.25, 0.75) * height)),
                size_px=size_px, yaw=float(rng.uniform(-math.pi, math.pi)),
                tilt=tuple(float(a) for a in np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))))
    return render(rng, [spec], width=width, height=height, family=family, noise=float(rng.uniform(0, 3)),
                  blur=float(rng.uniform(0, 0.8)), contrast=1.0 if faint else contrast,
                  tag_contrast=contrast if faint else 1.0)


def tag_free_scene(rng: np.random.Generator, kind: str, *, width: int = 640, height: int = 480) -> np.ndarray:
    """Frames with no tag: 'texture', 'noise', 'checker', 'flat', 'aruco' (another family's markers)."""
    if kind == "texture":
        img = background(rng, width, height)
    elif kind == "noise":
        img = rng.uniform(0, 255, (height, width))
    elif kind == "checker":
        sq = int(rng.integers(8, 60))
        yy, xx = np.mgrid[0:height, 0:width]
        img = (((yy // sq) + (xx // sq)) % 2) * 200.0 + 30.0
    elif kind == "flat":
        img = np.full((height, width), float(rng.uniform(0, 255)))
    elif kind == "aruco":
        img = np.full((height, width), 200.0)
        dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
        for i in range(3):
            m = cv2.aruco.generateImageMarker(dic, i, 120)
            img[60:180, 40 + i * 200:160 + i * 200] = m
    else:
        raise ValueError(kind)
    img = img + rng.normal(0.0, 2.0, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def radial_bias(found: np.ndarray, truth: np.ndarray) -> float:
    """Mean of the corner errors (4, 2) along the outward diagonals, px (> 0: the tag looks larger
    than it is: a depth read too near)."""
    ctr = truth.mean(axis=0)
    out = (truth - ctr) / np.linalg.norm(truth - ctr, axis=1)[:, None]
    return float(((found - truth) * out).sum(axis=1).mean())


def match(truth: list[TruthTag], found: list, max_dist: float = 10.0) -> tuple[int, list[float], int]:
    """(matched, per-corner errors of the matched tags in px, false detections). A detection
    matches a truth tag with the same id whose centre is within ``max_dist`` px + a third of its size."""
    from services.detector.detect import corners_array

    used = set()
    errs: list[float] = []
    matched = 0
    for t in truth:
        tc = t.corners.mean(axis=0)
        for j, d in enumerate(found):
            if j in used or d.id != t.id:
                continue
            c = corners_array(d)
            if np.linalg.norm(c.mean(axis=0) - tc) <= max_dist + t.size_px / 3:
                used.add(j)
                matched += 1
                errs.extend(np.linalg.norm(c - t.corners, axis=1).tolist())
                break
    return matched, errs, len(found) - len(used)
