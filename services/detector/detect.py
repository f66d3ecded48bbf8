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
  by 180 degrees (for every id: ``official == np.rot90(generated, 2)``).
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
Refine = Literal["subpix", "none", "apriltag", "contour"]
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
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "none": cv2.aruco.CORNER_REFINE_NONE,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
}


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
# real tags of the Swarmathon photos (pupil-apriltags default: 29). Window 3 alone is not enough:
# a single 7 or 9 px window drops to 23 of 47.
DEFAULT_THRESH_WINDOWS = (3, 13, 10)
OPENCV_THRESH_WINDOWS = (3, 23, 10)


def opencv_params(refine: Refine = "subpix", *, thresh_windows: tuple[int, int, int] = DEFAULT_THRESH_WINDOWS
                  ) -> cv2.aruco.DetectorParameters:
    """The detector parameters we use. ``minDistanceToBorder = 0``: OpenCV 4.12+/5.x otherwise
    miss ~3.7 % of clearly visible tags (shared/notes/apriltag.md)."""
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = _REFINE_METHODS[refine]
    p.minDistanceToBorder = 0
    p.adaptiveThreshWinSizeMin, p.adaptiveThreshWinSizeMax, p.adaptiveThreshWinSizeStep = thresh_windows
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

    - ``backend="opencv"`` (default): ``cv2.aruco`` with ``refine`` corner refinement
      (``subpix`` = CORNER_REFINE_SUBPIX, the speed/accuracy choice measured in bench/detector.py)
      and adaptive-threshold windows ``thresh_windows`` (see DEFAULT_THRESH_WINDOWS).
    - ``backend="pupil"``: pupil-apriltags (optional extra), converted to our corner order and
      pixel convention; ``decimate`` is its ``quad_decimate``.
    """

    family: str = "36h11"
    backend: Backend = "opencv"
    refine: Refine = "subpix"
    threads: int = 1
    decimate: float = 2.0
    refine_edges: bool = True
    thresh_windows: tuple[int, int, int] = DEFAULT_THRESH_WINDOWS

    def __post_init__(self) -> None:
        if self.family not in TAG_FAMILIES:
            raise ValueError(f"family {self.family!r}: one of {', '.join(TAG_FAMILIES)}")
        if self.backend == "opencv":
            dic = cv2.aruco.getPredefinedDictionary(OPENCV_DICTS[self.family])
            params = opencv_params(self.refine, thresh_windows=self.thresh_windows)
            self._aruco = cv2.aruco.ArucoDetector(dic, params)
        elif self.backend == "pupil":
            if self.family not in PUPIL_FAMILIES:
                raise ValueError(f"family {self.family!r} is not in pupil-apriltags "
                                 f"({', '.join(PUPIL_FAMILIES)})")
            if not pupil_available():
                raise ValueError("backend 'pupil' needs pupil-apriltags: pip install 'aerial-ibvs[pupil]'")
            self._pupil = _pupil_detector(self.family, self.threads, self.decimate, self.refine_edges)
        else:
            raise ValueError(f"backend {self.backend!r}: one of {', '.join(BACKENDS)}")

    def detect(self, image: np.ndarray) -> list[TagDetection]:
        gray = as_gray(image)
        dets = self._detect_opencv(gray) if self.backend == "opencv" else self._detect_pupil(gray)
        # Deterministic order regardless of the backend's internal order.
        dets.sort(key=lambda d: (d.id, d.center.v, d.center.u))
        return dets

    def _detect_opencv(self, gray: np.ndarray) -> list[TagDetection]:
        corners, ids, _rejected = self._aruco.detectMarkers(gray)
        # OpenCV 5: no tags -> ids is an EMPTY array (not None), shape (N,) (4.x: (N, 1)).
        if ids is None or len(ids) == 0:
            return []
        ids = np.asarray(ids).reshape(-1)
        return [make_detection(int(i), np.asarray(c).reshape(4, 2)[OPENCV_TO_OURS], self.family)
                for i, c in zip(ids, corners, strict=True)]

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
