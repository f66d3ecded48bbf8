"""pupil-apriltags (the AprilTag 3 C library) as a backend, with its two memory bugs worked around.

- Deleting a ``pupil_apriltags.Detector`` frees memory and then uses it (intermittent crash at
  exit): one C detector per settings per process, kept until exit, its destructor disarmed.
- Images under ~72x72 px after decimation overflow its heap: small images are padded.
Corners come back in AprilTag's order and +0.5 px convention and are converted to ours.
"""

from __future__ import annotations

import atexit
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from schemas import TagDetection
from services.detector.conventions import APRILTAG_PIXEL_OFFSET, APRILTAG_TO_OURS, Roi, make_detection

if TYPE_CHECKING:
    from services.detector.detect import Detector

PUPIL_FAMILIES: dict[str, str] = {"16h5": "tag16h5", "25h9": "tag25h9", "36h11": "tag36h11"}

# pupil-apriltags overflows its heap on images under ~72x72 px after decimation: pad up to this.
_PUPIL_MIN_SIDE = 160

_PUPIL: dict[tuple[Any, ...], Any] = {}


def pupil_available() -> bool:
    try:
        import pupil_apriltags  # noqa: F401
    except Exception:
        return False
    return True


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


class PupilBackend:
    supports_roi = False

    def __init__(self, family: str, threads: int, decimate: float, refine_edges: bool) -> None:
        if family not in PUPIL_FAMILIES:
            raise ValueError(f"family {family!r} is not in pupil-apriltags ({', '.join(PUPIL_FAMILIES)})")
        if not pupil_available():
            raise ValueError("backend 'pupil' needs pupil-apriltags: pip install 'aerial-ibvs[pupil]'")
        self.family = family
        self._pupil = _pupil_detector(family, threads, decimate, refine_edges)

    def detect(self, gray: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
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


def make(settings: Detector) -> PupilBackend:
    return PupilBackend(settings.family, settings.threads, settings.decimate, settings.refine_edges)
