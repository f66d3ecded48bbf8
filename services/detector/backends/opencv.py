"""OpenCV's ``cv2.aruco`` as a backend: it finds and decodes the quads, then ``refine`` places the
corners: ``edges`` (default) = :func:`services.detector.edges.refine_quad_edges` at full
resolution (falls back to SUBPIX on a tag whose fit fails, counted in ``edge_fallbacks``);
``subpix``, ``none``, ``apriltag``, ``contour`` = OpenCV's CORNER_REFINE_* methods.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from schemas import TagDetection
from services.detector.backends import register
from services.detector.conventions import OPENCV_TO_OURS, Roi, clip_roi, make_detection
from services.detector.edges import refine_quad_edges
from services.detector.tag_images import OPENCV_DICTS

if TYPE_CHECKING:
    from services.detector.detect import Detector

_REFINE_METHODS: dict[str, int] = {
    "edges": cv2.aruco.CORNER_REFINE_NONE,  # our own edge fit runs after detection
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
}

# Adaptive-threshold window sizes (min, max, step). OpenCV's default (3, 23, 10) thresholds three
# times (3, 13, 23); the work is mostly per window. (3, 13, 10) keeps windows 3 (small tags) and 13:
# measured (bench/detector.py) ~1.8x faster with the same synthetic recall and corner error
# (also on 250-420 px tags, blur, low contrast, lighting gradients) and 35 vs 36 of the 47 small
# real tags of the Swarmathon photos (pupil-apriltags default: 29; measured with 4 px per cell). A
# single 7 or 9 px window is not enough: 23 of 47.
DEFAULT_THRESH_WINDOWS = (3, 13, 10)
OPENCV_THRESH_WINDOWS = (3, 23, 10)


def opencv_params(refine: str = "subpix", *, thresh_windows: tuple[int, int, int] = DEFAULT_THRESH_WINDOWS
                  ) -> cv2.aruco.DetectorParameters:
    """The detector parameters we use. ``minDistanceToBorder = 0``: OpenCV 4.12+/5.x otherwise
    miss ~3.7 % of clearly visible tags on plain backgrounds (measured; 4.10 did not), and 0
    restores 99.9 % with no extra false detections."""
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = _REFINE_METHODS[refine]
    p.minDistanceToBorder = 0
    p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = thresh_windows
    # Bits are read from an 8 px-per-cell warp instead of 4: small real tags decode more often
    # (Swarmathon photos: 38 vs 35 of 47 matched) for ~0.05 ms per frame, no false detections.
    p.perspectiveRemovePixelPerCell = 8
    return p


class OpenCVBackend:
    supports_roi = True

    def __init__(self, family: str, refine: str, thresh_windows: tuple[int, int, int],
                 decimate: int = 1) -> None:
        if refine not in _REFINE_METHODS:
            raise ValueError(f"refine {refine!r}: one of {', '.join(_REFINE_METHODS)}")
        self.family, self.refine, self.decimate = family, refine, decimate
        self.thresh_windows = thresh_windows
        self.edge_fallbacks = 0  # tags whose edge fit failed (SUBPIX used instead)
        dic = cv2.aruco.getPredefinedDictionary(OPENCV_DICTS[family])
        # Decimated search: SUBPIX on the small image (cheap) gets the corners within a pixel
        # or so of full size; the edge fit cannot start from polygon-approximation corners
        # that are 2-4 px off (measured on the ViSP photo).
        self._aruco_refine = "subpix" if decimate > 1 else refine
        self._params = opencv_params(self._aruco_refine, thresh_windows=thresh_windows)
        self._aruco = cv2.aruco.ArucoDetector(dic, self._params)
        self._aruco_roi = cv2.aruco.ArucoDetector(dic, self._params)  # window searches
        self._roi_side = 0  # larger side of the window its parameters are scaled for
        self._cells = dic.markerSize + 2  # black-square width in cells

    def _find_quads(self, gray: np.ndarray, roi: Roi) -> tuple[list[np.ndarray], np.ndarray | None]:
        """detectMarkers on the window, corners moved back to full-image pixels. The perimeter
        limits are rates of the searched image's larger side: they are rescaled so that the
        window keeps the full frame's limits in pixels (same candidates, same quads)."""
        x0, y0, x1, y1 = roi
        side = max(x1 - x0, y1 - y0)
        if side != self._roi_side:
            full = max(gray.shape)
            p = self._params
            q = opencv_params(self._aruco_refine, thresh_windows=self.thresh_windows)
            q.minMarkerPerimeterRate = p.minMarkerPerimeterRate * full / side
            q.maxMarkerPerimeterRate = p.maxMarkerPerimeterRate * full / side
            self._aruco_roi.setDetectorParameters(q)
            self._roi_side = side
        corners, ids, _rejected = self._aruco_roi.detectMarkers(gray[y0:y1, x0:x1])
        offset = np.array([x0, y0], dtype=np.float64)
        return [np.asarray(c, dtype=np.float64).reshape(4, 2) + offset for c in corners], ids

    def detect(self, gray: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        n = self.decimate
        h, w = gray.shape
        if roi is not None and n == 1 and (roi[0], roi[1], roi[2], roi[3]) != (0, 0, w, h):
            corners, ids = self._find_quads(gray, clip_roi(roi, w, h))
        elif n > 1 and min(gray.shape) >= 8 * n:
            small = cv2.resize(gray, (gray.shape[1] // n, gray.shape[0] // n), interpolation=cv2.INTER_AREA)
            corners, ids, _rejected = self._aruco.detectMarkers(small)
            # pixel centre i of the 1/n image covers full-size pixels n*i .. n*i + n - 1
            corners = [np.asarray(c, dtype=np.float64) * n + (n - 1) / 2.0 for c in corners]
        else:
            corners, ids, _rejected = self._aruco.detectMarkers(gray)
        # OpenCV 5: no tags -> ids is an EMPTY array (not None), shape (N,) (4.x: (N, 1)).
        if ids is None or len(ids) == 0:
            return []
        ids = np.asarray(ids).reshape(-1)
        out = []
        for i, c in zip(ids, corners, strict=True):
            quad = np.asarray(c, dtype=np.float64).reshape(4, 2)[OPENCV_TO_OURS]
            if self.refine == "edges":
                quad = self._refine_edges(gray, quad)
            elif n > 1 and self.refine == "subpix":
                quad = self._subpix(gray, quad)
            out.append(make_detection(int(i), quad, self.family))
        return out

    def _refine_edges(self, gray: np.ndarray, quad: np.ndarray) -> np.ndarray:
        fitted = refine_quad_edges(gray, quad, self._cells)
        if fitted is not None:
            return fitted
        self.edge_fallbacks += 1
        return self._subpix(gray, quad)

    def _subpix(self, gray: np.ndarray, quad: np.ndarray) -> np.ndarray:
        # OpenCV's SUBPIX on one tag with its own window rule: half-window = 0.3 cell, 1..5 px
        # (a larger one reaches the data bits' corners and converges there)
        side = float(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1).mean())
        win = max(1, min(5, round(0.3 * side / self._cells)))
        pts = quad.astype(np.float32).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.1)
        return cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), crit).reshape(4, 2).astype(np.float64)


@register("opencv")
def make(settings: Detector) -> OpenCVBackend:
    return OpenCVBackend(settings.family, settings.refine, settings.thresh_windows, settings.opencv_decimate)
