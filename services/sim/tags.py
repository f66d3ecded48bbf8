"""AprilTag 36h11 textures, generated at start from OpenCV's dictionary (no binary assets).

OpenCV's ``generateImageMarker`` images are the official AprilTag images rotated 180 degrees
(checked against the AprilTag C library: it reads the rotated image as upright). The textures
here are the OFFICIAL images, so OpenCV's detector reports, for a tag seen upright, its corners
starting at the official bottom-right: ``opencv_corners[i] == official_corners[(i + 2) % 4]``
(see :data:`OPENCV_TO_OFFICIAL_SHIFT`).
"""

from __future__ import annotations

import cv2
import numpy as np

from services.common.tag_images import official_tag_image

OPENCV_TO_OFFICIAL_SHIFT = 2
"""OpenCV's corner i is the official corner (i + 2) % 4 (both in TL, TR, BR, BL order)."""

DEFAULT_CELL_PX = 40  # texture pixels per tag cell: 400x400 px per tag, sharp at 1 m altitude

_FAMILIES = ("36h11",)  # the world's tags (services/sim/world.py)

__all__ = ["DEFAULT_CELL_PX", "OPENCV_TO_OFFICIAL_SHIFT", "official_tag_image", "opencv_to_official",
           "tag_texture_png"]


def tag_texture_png(tag_id: int, family: str = "36h11", cell_px: int = DEFAULT_CELL_PX) -> bytes:
    """PNG bytes of the official image (:func:`services.common.tag_images.official_tag_image`:
    10x10 cells, the 8x8 black-bordered code plus a 1-cell white margin, ``cell_px`` pixels per
    cell), RGB as MuJoCo textures want."""
    if family not in _FAMILIES:
        raise ValueError(f"family {family!r}: only {sorted(_FAMILIES)} supported")
    img = official_tag_image(tag_id, family, cell_px=cell_px)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def opencv_to_official(corners: np.ndarray) -> np.ndarray:
    """Reorder OpenCV-detected corners (4x2) into the official TL, TR, BR, BL order."""
    return np.roll(np.asarray(corners), -OPENCV_TO_OFFICIAL_SHIFT, axis=0)
