"""The sim's distorted camera: remap the wider pinhole render to the image the lens makes.

For every pixel of the distorted W x H image, :func:`lens_maps` undistorts its centre with the
lens (:class:`services.common.lens.Lens`, exact to 1e-9 px) and finds where that ray lies in the
pinhole render (same focal length, principal point at the render's centre); the maps are built
once, and every frame is one ``cv2.remap`` (bilinear). OpenCV's remap interpolates on a 1/32 px
grid (INTER_BITS = 5), whatever the map type: the sample positions are off by at most 1/64 px,
which averages out along a tag edge (the detected corners are checked against the projected
truth in tests/sim/test_sim_distortion.py). With ``supersample`` S the render and the maps are
S times finer and the remapped image is then block-averaged (INTER_AREA) to W x H: each output
pixel integrates the light over its own, distorted, area.

Cost per frame (640x480 remapped from an 820x644 render for k1 = -0.3, k2 = 0.09):
``python bench/sim.py --distortion plumb_bob:-0.3,0.09,0,0,0 --distortion-only``.
"""

from __future__ import annotations

import cv2
import numpy as np

from services.common.lens import Lens


class LensMaps:
    """Precomputed ``cv2.remap`` maps from the pinhole render to the distorted image."""

    def __init__(self, lens: Lens, out_size: tuple[int, int], render_size: tuple[int, int],
                 supersample: int = 1) -> None:
        s = supersample
        w, h = out_size
        wr, hr = render_size
        self.out_size = out_size
        self.fine_size = (w * s, h * s)  # what remap writes: the distorted image, S x finer
        i, j = np.meshgrid(np.arange(w * s, dtype=np.float64), np.arange(h * s, dtype=np.float64))
        u = (i + 0.5) / s - 0.5  # the output fine pixel's centre in output pixels
        v = (j + 0.5) / s - 0.5
        xy = lens.undistort(np.column_stack([u.ravel(), v.ravel()]))
        # render pixel coordinates of the ray (render centre wr/2 - 0.5), then on the S x finer render
        ur = s * (lens.fx * xy[:, 0] + wr / 2.0) - 0.5
        vr = s * (lens.fy * xy[:, 1] + hr / 2.0) - 0.5
        mx = ur.reshape(h * s, w * s).astype(np.float32)
        my = vr.reshape(h * s, w * s).astype(np.float32)
        # fixed-point maps: the same 1/32 px interpolation OpenCV uses anyway, ~2x faster remap
        self.map1, self.map2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        self.outside = int(np.count_nonzero((mx < 0) | (mx > wr * s - 1) | (my < 0) | (my > hr * s - 1)))

    def apply(self, render: np.ndarray) -> np.ndarray:
        """The pinhole render (row 0 = top, S x finer) -> the distorted W x H image."""
        out = cv2.remap(render, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if self.fine_size != self.out_size:
            return cv2.resize(out, self.out_size, interpolation=cv2.INTER_AREA)
        return out
