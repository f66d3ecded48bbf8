"""Tag pictures: OpenCV's generated marker and the official AprilTag image (see
:mod:`services.detector.conventions` for why they differ by 180 degrees). One copy for the
simulator's textures and the detector's synthetic frames and tests."""

from __future__ import annotations

import cv2
import numpy as np

OPENCV_DICTS: dict[str, int] = {
    "16h5": cv2.aruco.DICT_APRILTAG_16h5,
    "25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "36h11": cv2.aruco.DICT_APRILTAG_36h11,
}


def opencv_tag_image(tag_id: int, family: str = "36h11", *, cell_px: int = 1) -> np.ndarray:
    """OpenCV's ``generateImageMarker`` image (black square only, no white margin)."""
    dic = cv2.aruco.getPredefinedDictionary(OPENCV_DICTS[family])
    cells = dic.markerSize + 2
    return cv2.aruco.generateImageMarker(dic, int(tag_id), cells * cell_px, borderBits=1)


def official_tag_image(tag_id: int, family: str = "36h11", *, cell_px: int = 1,
                       white_border: int = 1) -> np.ndarray:
    """The official AprilTag image (as ``apriltag_to_image``/apriltag-imgs draw it): OpenCV's
    generated marker rotated by 180 degrees, with a ``white_border``-cell white margin."""
    core = np.rot90(opencv_tag_image(tag_id, family, cell_px=1), 2)
    img = cv2.copyMakeBorder(np.ascontiguousarray(core), white_border, white_border, white_border,
                             white_border, cv2.BORDER_CONSTANT, value=255)
    if cell_px > 1:
        img = np.kron(img, np.ones((cell_px, cell_px), np.uint8))
    return np.ascontiguousarray(img)
