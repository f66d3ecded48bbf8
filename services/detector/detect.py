"""AprilTag detection as a pure function of the image: ``Detector(...).detect(gray) -> [TagDetection]``.

No zenoh here: the service (:mod:`services.detector.main`), the ``ibvs tags`` command, the tests
and the benchmark all call this module directly.

Corner convention (the one on the wire, see :class:`schemas.TagDetection`)
-------------------------------------------------------------------------
Pixels are in OpenCV's pixel-centre convention (the centre of the top-left pixel is (0, 0)).
Corners are the four outer corners of the black square, in the order

    0 = top-left, 1 = top-right, 2 = bottom-right, 3 = bottom-left

of the tag's OFFICIAL AprilTag image (``tag36_11_00000.png`` of AprilRobotics/apriltag-imgs, the
image ``apriltag_to_image()`` renders), i.e. clockwise on screen when the tag is seen from the front.
"Top" is the top of that official image. Measured facts this relies on (tests check each):

- ``cv2.aruco.generateImageMarker`` with an AprilTag dictionary draws the official image rotated
  by 180 degrees: ``official == np.rot90(generated, 2)`` for every id of 16h5, 25h9 and 36h11,
  checked against AprilTag's own family tables (36h10 is not in pupil-apriltags to check).
- OpenCV's ``detectMarkers`` returns corners as TL, TR, BR, BL of ITS OWN generated image, so in
  terms of the official image it returns BR, BL, TL, TR: ``ours = opencv[[2, 3, 0, 1]]``.
- AprilTag (pupil-apriltags, ViSP's ground truth) returns BL, BR, TR, TL of the official image
  (counter-clockwise on screen) with +0.5 px offset: ``ours = apriltag[[3, 2, 1, 0]] - 0.5``.

Consequence for a tag made with ``generateImageMarker`` and rendered upright (its generated image's
top edge toward image-up): corner 0 (our "top-left") is the BOTTOM-RIGHT corner of the generated
picture on screen, corner 1 its bottom-left, 2 its top-left, 3 its top-right. Anyone rendering
tags should render the official image (``official_tag_image``) or rotate the generated one by
180 degrees, so that "top" means the same thing to the detector, the simulator and the controller.
The yaw of the tag in the image is then ``atan2(c1 - c0)`` (the direction of its top edge,
left to right), defined over the full circle.
"""

from __future__ import annotations

import atexit
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from schemas import TAG_FAMILIES, Point2, TagDetection

log = logging.getLogger(__name__)

Backend = Literal["opencv", "pupil"]
Refine = Literal["edges", "subpix", "none", "apriltag", "contour"]
BACKENDS: tuple[str, ...] = ("opencv", "pupil")

OPENCV_DICTS: dict[str, int] = {
    "16h5": cv2.aruco.DICT_APRILTAG_16h5,
    "25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "36h11": cv2.aruco.DICT_APRILTAG_36h11,
}
PUPIL_FAMILIES: dict[str, str] = {"16h5": "tag16h5", "25h9": "tag25h9", "36h11": "tag36h11"}

# opencv corner i -> our corner: ours = opencv[OPENCV_TO_OURS]; see the module docstring.
OPENCV_TO_OURS = np.array([2, 3, 0, 1])
# AprilTag (pupil, ViSP, the C library's reference outputs): ours = apriltag[APRILTAG_TO_OURS] - 0.5
APRILTAG_TO_OURS = np.array([3, 2, 1, 0])
APRILTAG_PIXEL_OFFSET = 0.5

# pupil-apriltags overflows its heap on images under ~72x72 px after decimation: pad up to this.
_PUPIL_MIN_SIDE = 160

_REFINE_METHODS: dict[str, int] = {
    "edges": cv2.aruco.CORNER_REFINE_NONE,  # our own edge fit runs after detection
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
}


Roi = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, end exclusive


def clip_roi(roi: Roi, width: int, height: int) -> Roi:
    """``roi`` inside a width x height image, at least one pixel wide and high."""
    x0 = min(max(0, int(roi[0])), width - 1)
    y0 = min(max(0, int(roi[1])), height - 1)
    return x0, y0, max(x0 + 1, min(width, int(roi[2]))), max(y0 + 1, min(height, int(roi[3])))


class BadImage(ValueError):
    """The frame cannot be detected on (not 2-D, not uint8, empty)."""


def pupil_available() -> bool:
    try:
        import pupil_apriltags  # noqa: F401
    except Exception:
        return False
    return True


# Adaptive-threshold window sizes (min, max, step). OpenCV's default (3, 23, 10) thresholds three
# times (3, 13, 23); the work is mostly per window. (3, 13, 10) keeps windows 3 (small tags) and 13:
# measured (bench/detector.py) ~1.8x faster with the same synthetic recall and corner error
# (also on 250-420 px tags, blur, low contrast, lighting gradients) and 35 vs 36 of the 47 small
# real tags of the Swarmathon photos (pupil-apriltags default: 29; measured with 4 px per cell). A
# single 7 or 9 px window is not enough: 23 of 47.
DEFAULT_THRESH_WINDOWS = (3, 13, 10)
OPENCV_THRESH_WINDOWS = (3, 23, 10)


def opencv_params(refine: Refine = "subpix", *, thresh_windows: tuple[int, int, int] = DEFAULT_THRESH_WINDOWS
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


def quad_center(c: np.ndarray) -> tuple[float, float]:
    """Intersection of the diagonals = the homography image of the tag centre."""
    p0, p1, p2, p3 = (np.asarray(x, dtype=np.float64) for x in c)
    d1, d2 = p2 - p0, p3 - p1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        m = c.mean(axis=0)
        return float(m[0]), float(m[1])
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / den
    q = p0 + t * d1
    return float(q[0]), float(q[1])


def make_detection(tag_id: int, corners: np.ndarray, family: str, *, decision_margin: float = 0.0,
                   hamming: int = 0) -> TagDetection:
    """``corners``: (4, 2) in OUR order and convention."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    cu, cv_ = quad_center(c)
    return TagDetection(
        id=int(tag_id), family=family,  # type: ignore[arg-type]
        corners=[Point2(u=float(u), v=float(v)) for u, v in c],
        center=Point2(u=cu, v=cv_),
        decision_margin=max(0.0, float(decision_margin)), hamming=int(hamming),
    )


def corners_array(det: TagDetection) -> np.ndarray:
    """(4, 2) float array of a detection's corners (TL, TR, BR, BL)."""
    return np.array([[p.u, p.v] for p in det.corners], dtype=np.float64)


def tag_size_px(det: TagDetection) -> float:
    """Mean edge length of the quad, pixels."""
    c = corners_array(det)
    return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


def tag_yaw(det: TagDetection) -> float:
    """Direction of the tag's top edge (TL -> TR) in the image, rad in (-pi, pi]; 0 = upright."""
    c = corners_array(det)
    d = c[1] - c[0]
    return math.atan2(d[1], d[0])


def as_gray(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8 or image.size == 0:
        raise BadImage(f"expected a non-empty 2-D uint8 image, got "
                       f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
    return np.ascontiguousarray(image)


# -- edge refinement ------------------------------------------------------------------------------

_EDGE_STEP = 0.5  # px between samples along the normal
_EDGE_T = (0.12, 0.88)  # part of each side sampled (away from the corners)
_EDGE_K = (6, 20)  # samples per side: min, max (about one per 2 px of side)
_NEXT = np.array([1, 2, 3, 0])
_PREV = np.array([3, 0, 1, 2])


def _weighted_lines(E: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted total-least-squares lines through the points of each row: E (4, K, 2), W (4, K).
    Returns (centroids (4, 2), unit normals (4, 2)); closed form, no per-side loop."""
    sw = np.maximum(W.sum(axis=1), 1e-12)
    mu = (E * W[..., None]).sum(axis=1) / sw[:, None]
    q = E - mu[:, None, :]
    sxx = (W * q[..., 0] ** 2).sum(axis=1)
    syy = (W * q[..., 1] ** 2).sum(axis=1)
    sxy = (W * q[..., 0] * q[..., 1]).sum(axis=1)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the line
    return mu, np.stack([-np.sin(theta), np.cos(theta)], axis=1)


def refine_quad_edges(gray: np.ndarray, corners: np.ndarray, cells: int) -> np.ndarray | None:
    """AprilTag-style edge fit (its ``refine_edges``, done at full resolution): along each side
    of the black square, the edge point of each sample is the centroid of the dark-to-bright
    gradient (weights = gradient squared) across the side; a weighted total-least-squares line
    is fitted per side (one outlier pass) and the corners are the lines' intersections.

    ``corners``: (4, 2) cyclic quad, OpenCV pixel centres; ``cells``: black-square width in cells
    (the normal search stays within 0.6 cell so it never reaches the data bits). Returns the
    refined (4, 2) corners, or None when the fit is unusable (the caller falls back).
    Measured in bench/detector.py: ~0.01 px median corner error on the synthetic set (SUBPIX:
    0.21 px), 0.1 px from AprilTag's own output on the ViSP photo (SUBPIX: 0.29 px).
    """
    c = np.asarray(corners, dtype=np.float64)
    nxt = c[_NEXT]
    side = nxt - c
    L = np.hypot(side[:, 0], side[:, 1])
    if L.min() < 4.0:
        return None
    # shoelace sign: > 0 means clockwise on screen (y down), the black square on the right-hand
    # side of each directed edge; the outward normal is then (dy, -dx)
    area2 = float(np.sum(c[:, 0] * nxt[:, 1] - nxt[:, 0] * c[:, 1]))
    d = side / L[:, None]
    n = (1.0 if area2 > 0 else -1.0) * np.stack([d[:, 1], -d[:, 0]], axis=1)  # (4, 2)
    cell = L.min() / cells
    r = float(np.clip(0.6 * cell, 1.0, 4.0))
    offs = np.arange(-r, r + 1e-9, _EDGE_STEP)
    k = int(np.clip(L.min() / 2, *_EDGE_K))
    t = np.linspace(*_EDGE_T, k)
    P = c[:, None, :] + t[None, :, None] * side[:, None, :]  # (4, k, 2) sample points on the sides
    # intensities at offs + 1 and offs - 1 along the normal: a 2 px central difference
    so = np.concatenate([offs + 1.0, offs - 1.0])
    X = P[..., 0, None] + so * n[:, None, 0, None]  # (4, k, 2m)
    Y = P[..., 1, None] + so * n[:, None, 1, None]
    # crop the tag's neighbourhood before the float conversion (the whole frame costs ~0.3 ms)
    h, w = gray.shape
    x0, y0 = max(0, int(X.min()) - 1), max(0, int(Y.min()) - 1)
    x1, y1 = min(w, int(X.max()) + 3), min(h, int(Y.max()) + 3)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    roi = gray[y0:y1, x0:x1].astype(np.float32)
    vals = cv2.remap(roi, (X - x0).reshape(4 * k, -1).astype(np.float32),
                     (Y - y0).reshape(4 * k, -1).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(4, k, -1)
    m = len(offs)
    grad = vals[..., :m] - vals[..., m:]  # outward: dark (inside) -> bright (white border)
    wgt = np.square(np.maximum(grad, 0.0))
    W = wgt.sum(axis=2)  # (4, k)
    if (np.count_nonzero(W, axis=1) < 3).any():
        return None
    s0 = (wgt @ offs) / np.maximum(W, 1e-12)
    E = P + s0[..., None] * n[:, None, :]
    mu, nrm = _weighted_lines(E, W)
    # one outlier pass: drop edge points far from their side's line, refit
    res = np.abs(((E - mu[:, None, :]) * nrm[:, None, :]).sum(axis=2))
    sd = np.sqrt((W * res**2).sum(axis=1) / np.maximum(W.sum(axis=1), 1e-12))
    W2 = np.where(res <= 2.5 * sd[:, None] + 0.05, W, 0.0)
    if (np.count_nonzero(W2, axis=1) >= 3).all():
        mu, nrm = _weighted_lines(E, W2)
    # corner i = intersection of side i-1 and side i (Cramer's rule)
    n1, n2 = nrm[_PREV], nrm
    b1 = (n1 * mu[_PREV]).sum(axis=1)
    b2 = (n2 * mu).sum(axis=1)
    det = n1[:, 0] * n2[:, 1] - n1[:, 1] * n2[:, 0]
    if (np.abs(det) < 1e-6).any():
        return None
    out = np.stack([(b1 * n2[:, 1] - b2 * n1[:, 1]) / det, (n1[:, 0] * b2 - n2[:, 0] * b1) / det], axis=1)
    # a fit that moves a corner by more than half a cell latched onto something else
    if np.abs(out - c).max() > max(1.5, 0.5 * cell):
        return None
    return out


# -- pupil-apriltags: one C detector per process, never destroyed ---------------------------------

_PUPIL: dict[tuple[Any, ...], Any] = {}


def _pupil_detector(family: str, threads: int, decimate: float, refine_edges: bool) -> Any:
    """One pupil Detector per (settings) per process, kept until exit: its destructor frees memory
    and then uses it (intermittent crash at exit), so we never let it run."""
    key = (family, threads, decimate, refine_edges)
    if key not in _PUPIL:
        import pupil_apriltags

        _PUPIL[key] = pupil_apriltags.Detector(families=PUPIL_FAMILIES[family], nthreads=threads,
                                               quad_decimate=decimate, refine_edges=int(refine_edges))
    return _PUPIL[key]


@atexit.register
def _leak_pupil_detectors() -> None:
    # Disarm __del__ (it checks tag_detector_ptr): leaking at exit is harmless, the crash is not.
    for d in _PUPIL.values():
        d.tag_detector_ptr = None


@dataclass
class Detector:
    """AprilTag detector. ``detect(gray)`` is a pure function of the image (run OpenCV with one
    thread, ``cv2.setNumThreads(1)``, for bit-identical results).

    - ``backend="opencv"`` (default): ``cv2.aruco`` finds and decodes the quads, then ``refine``
      places the corners: ``edges`` (default) = :func:`refine_quad_edges` at full resolution
      (falls back to SUBPIX on a tag whose fit fails, counted in ``edge_fallbacks``); ``subpix``,
      ``none``, ``apriltag``, ``contour`` = OpenCV's CORNER_REFINE_* methods. Measured in
      bench/detector.py: edges ~0.02 px median corner error on the synthetic set for ~0.25 ms per
      tag, SUBPIX 0.21 px, APRILTAG ~60 ms per frame. Adaptive-threshold windows
      ``thresh_windows``: see DEFAULT_THRESH_WINDOWS.
    - ``backend="pupil"``: pupil-apriltags (optional extra), converted to our corner order and
      pixel convention; ``decimate`` is its ``quad_decimate``, ``refine_edges`` its own.

    ``decision_margin`` and ``hamming`` come from pupil only; OpenCV does not report them (0).
    Detections are sorted by id, then by centre row and column.
    """

    family: str = "36h11"
    backend: Backend = "opencv"
    refine: Refine = "edges"
    threads: int = 1
    decimate: float = 2.0
    refine_edges: bool = True
    thresh_windows: tuple[int, int, int] = DEFAULT_THRESH_WINDOWS
    # >1: find quads on a box-filtered 1/n image, refine at full size. Meant with refine='edges'
    # (with 'subpix' some corners stay 2-4 px off on the ViSP photo); loses small tags.
    opencv_decimate: int = 1

    def __post_init__(self) -> None:
        self.edge_fallbacks = 0  # tags whose edge fit failed (SUBPIX used instead)
        if self.family not in TAG_FAMILIES:
            raise ValueError(f"family {self.family!r}: one of {', '.join(TAG_FAMILIES)}")
        if self.backend == "opencv":
            dic = cv2.aruco.getPredefinedDictionary(OPENCV_DICTS[self.family])
            # Decimated search: SUBPIX on the small image (cheap) gets the corners within a pixel
            # or so of full size; the edge fit cannot start from polygon-approximation corners
            # that are 2-4 px off (measured on the ViSP photo).
            self._aruco_refine: Refine = "subpix" if self.opencv_decimate > 1 else self.refine
            self._params = opencv_params(self._aruco_refine, thresh_windows=self.thresh_windows)
            self._aruco = cv2.aruco.ArucoDetector(dic, self._params)
            self._aruco_roi = cv2.aruco.ArucoDetector(dic, self._params)  # window searches
            self._roi_side = 0  # larger side of the window its parameters are scaled for
            self._cells = dic.markerSize + 2  # black-square width in cells
        elif self.backend == "pupil":
            if self.family not in PUPIL_FAMILIES:
                raise ValueError(f"family {self.family!r} is not in pupil-apriltags "
                                 f"({', '.join(PUPIL_FAMILIES)})")
            if not pupil_available():
                raise ValueError("backend 'pupil' needs pupil-apriltags: pip install 'aerial-ibvs[pupil]'")
            self._pupil = _pupil_detector(self.family, self.threads, self.decimate, self.refine_edges)
        else:
            raise ValueError(f"backend {self.backend!r}: one of {', '.join(BACKENDS)}")

    def detect(self, image: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        """Tags in ``image``; with ``roi`` = (x0, y0, x1, y1) (pixels, end exclusive) quads are
        searched in that window only (opencv backend without decimation; the others search the
        whole frame). Corners are always refined and reported on the full image."""
        gray = as_gray(image)
        dets = self._detect_opencv(gray, roi) if self.backend == "opencv" else self._detect_pupil(gray)
        # Deterministic order regardless of the backend's internal order.
        dets.sort(key=lambda d: (d.id, d.center.v, d.center.u))
        return dets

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

    def _detect_opencv(self, gray: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        n = self.opencv_decimate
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

    def _detect_pupil(self, gray: np.ndarray) -> list[TagDetection]:
        h, w = gray.shape
        if h < _PUPIL_MIN_SIDE or w < _PUPIL_MIN_SIDE:
            # Pad right/bottom (coordinates unchanged): small images overflow pupil's heap.
            gray = cv2.copyMakeBorder(gray, 0, max(0, _PUPIL_MIN_SIDE - h), 0,
                                      max(0, _PUPIL_MIN_SIDE - w), cv2.BORDER_REPLICATE)
        out = []
        for r in self._pupil.detect(gray):
            c = np.asarray(r.corners, dtype=np.float64)[APRILTAG_TO_OURS] - APRILTAG_PIXEL_OFFSET
            out.append(make_detection(int(r.tag_id), c, self.family,
                                      decision_margin=float(r.decision_margin), hamming=int(r.hamming)))
        return out


# -- tag images -----------------------------------------------------------------------------------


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


# -- drawing (the ``ibvs tags --snapshot`` picture) ------------------------------------------------


def draw_detections(gray: np.ndarray, detections: Sequence[TagDetection]) -> np.ndarray:
    """BGR copy of ``gray`` with each tag outlined (green), its top edge marked (red), its
    top-left corner dotted and its id written at the centre."""
    img = cv2.cvtColor(as_gray(gray), cv2.COLOR_GRAY2BGR)
    scale = max(1.0, min(img.shape[:2]) / 480.0)
    thick = max(1, round(2 * scale))
    for d in detections:
        c = corners_array(d)
        pts = np.round(c).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], True, (0, 200, 0), thick, cv2.LINE_AA)
        cv2.line(img, tuple(pts[0, 0]), tuple(pts[1, 0]), (0, 0, 255), thick, cv2.LINE_AA)
        cv2.circle(img, tuple(pts[0, 0]), thick + 2, (0, 0, 255), -1, cv2.LINE_AA)
        label = str(d.id)
        fs = 0.6 * scale
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, fs, thick)
        org = (int(round(d.center.u - tw / 2)), int(round(d.center.v + th / 2)))
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), thick + 2, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 0, 0), thick, cv2.LINE_AA)
    return img
