"""AprilTag detection as a pure function of the image: ``Detector(...).detect(gray) -> [TagDetection]``.

No zenoh here: the service (:mod:`services.detector.main`), the ``ibvs tags`` command, the tests
and the benchmark all call this module directly. The work is split by job:

- :mod:`~services.detector.conventions`: corner order and pixel convention (read it), helpers;
- :mod:`~services.detector.backends`: the backend protocol and registry; one module per backend
  (:mod:`~services.detector.backends.opencv`, :mod:`~services.detector.backends.pupil`);
- :mod:`~services.detector.edges`: the sub-pixel edge fit of the opencv backend;
- :mod:`~services.common.tag_images` (shared with the simulator), :mod:`~services.detector.drawing`.

The names other modules import from here (``corners_array``, ``draw_detections``, ...) are
re-exported so that ``from services.detector.detect import X`` keeps working.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas import TAG_FAMILIES, TagDetection
from services.common.lens import Lens
from services.common.tag_images import OPENCV_DICTS, official_tag_image, opencv_tag_image
from services.detector import backends
from services.detector.backends.opencv import (
    COARSE_WINDOWS,
    DEFAULT_THRESH_WINDOWS,
    FAST_COARSE_WINDOWS,
    FAST_THRESH_WINDOWS,
    OPENCV_THRESH_WINDOWS,
    opencv_params,
)
from services.detector.backends.pupil import PUPIL_FAMILIES, _pupil_detector, pupil_available
from services.detector.conventions import (
    APRILTAG_PIXEL_OFFSET,
    APRILTAG_TO_OURS,
    OPENCV_TO_OURS,
    BadImage,
    Roi,
    as_gray,
    clip_roi,
    corners_array,
    make_detection,
    quad_center,
    tag_size_px,
    tag_yaw,
)
from services.detector.drawing import draw_detections
from services.detector.edges import refine_quad_edges

__all__ = [
    "APRILTAG_PIXEL_OFFSET", "APRILTAG_TO_OURS", "BACKENDS", "DEFAULT_THRESH_WINDOWS", "OPENCV_DICTS",
    "OPENCV_THRESH_WINDOWS", "OPENCV_TO_OURS", "PUPIL_FAMILIES", "Backend", "BadImage", "Detector", "Refine",
    "Roi", "_pupil_detector", "as_gray", "clip_roi", "corners_array", "draw_detections", "make_detection",
    "official_tag_image", "opencv_params", "opencv_tag_image", "pupil_available", "quad_center",
    "refine_quad_edges", "tag_size_px", "tag_yaw",
]

Backend = str  # a registered backend name: see services.detector.backends.names()
Refine = str  # opencv backend: "edges", "subpix", "none", "apriltag", "contour"
BACKENDS: tuple[str, ...] = backends.names()


@dataclass
class Detector:
    """AprilTag detector. ``detect(gray)`` is a pure function of the image (run OpenCV with one
    thread, ``cv2.setNumThreads(1)``, for bit-identical results).

    The settings are the union of the backends' (each reads its own):

    - ``backend="opencv"`` (default, :mod:`services.detector.backends.opencv`): ``refine`` places
      the corners (``edges`` = our edge fit, :mod:`services.detector.edges`), ``thresh_windows``
      the adaptive-threshold windows, ``opencv_decimate`` > 1 finds the quads on a box-filtered
      1/n image and refines at full size (loses small tags); ``coarse_windows`` runs those
      windows on the 1/2 image while ``thresh_windows`` run at full size (:meth:`fast`).
    - ``backend="pupil"`` (:mod:`services.detector.backends.pupil`, optional extra):
      pupil-apriltags; ``decimate`` is its ``quad_decimate``, ``refine_edges`` its own.

    - opencv, the frames it searches on another copy (:mod:`services.detector.backends.opencv`):
      ``denoise`` a noisy frame blurred, ``stretch`` a dim frame stretched to 0..255, ``faint`` a
      frame with no tag found searched again with a finer threshold step (counted in
      :attr:`noisy_frames`, :attr:`dim_frames`, :attr:`faint_frames`).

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
    opencv_decimate: int = 1
    coarse_windows: tuple[int, int, int] | None = COARSE_WINDOWS  # opencv: windows run on the 1/2 image
    decode_rejected: bool = True  # opencv + edges: second-chance decoding (services.detector.decode)
    denoise: bool = True  # opencv: noisy frames searched on a blurred copy (backends/opencv.py)
    stretch: bool = True  # opencv: dim frames searched on a contrast-stretched copy (backends/opencv.py)
    faint: bool = True  # opencv: a frame with no tag found searched again, smaller step (backends/opencv.py)

    @classmethod
    def fast(cls, **kw: object) -> Detector:
        """The opencv backend with the two-scale search (window 3 at full size, 5 on the 1/2 image):
        ~1.4x faster, the same synthetic accuracy, 2 fewer of the 59 real reference tags
        (services.detector.backends.opencv, COARSE_WINDOWS)."""
        return cls(thresh_windows=FAST_THRESH_WINDOWS, coarse_windows=FAST_COARSE_WINDOWS, **kw)  # type: ignore[arg-type]

    def __post_init__(self) -> None:
        if self.family not in TAG_FAMILIES:
            raise ValueError(f"family {self.family!r}: one of {', '.join(TAG_FAMILIES)}")
        self._backend = backends.create(self.backend, self)
        self.lens: Lens | None = None

    def _count(self, name: str) -> int:
        """The backend's counter ``name`` (0 for a backend that keeps none)."""
        return int(getattr(self._backend, name, 0))

    @property
    def edge_fallbacks(self) -> int:
        """Tags whose edge fit failed (opencv backend; SUBPIX used instead)."""
        return self._count("edge_fallbacks")

    @property
    def dim_frames(self) -> int:
        """Frames searched on a contrast-stretched copy (opencv backend, ``stretch``)."""
        return self._count("stretched")

    @property
    def faint_frames(self) -> int:
        """Frames in which only the second, finer search found a tag (opencv backend, ``faint``)."""
        return self._count("faint_found")

    @property
    def noisy_frames(self) -> int:
        """Frames searched on a blurred copy (opencv backend, ``denoise``)."""
        return self._count("denoised")

    def set_lens(self, lens: Lens | None) -> None:
        """The camera's lens (None or a pinhole: none). The opencv backend's edge fit then fits
        the sides where they are straight, in the undistorted image; corners stay raw pixels.
        The pupil backend fits in the raw image (its own refinement): it ignores the lens."""
        self.lens = None if lens is None or lens.is_pinhole else lens
        if hasattr(self._backend, "lens"):
            self._backend.lens = self.lens

    @property
    def supports_roi(self) -> bool:
        return bool(self._backend.supports_roi)

    def detect(self, image: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        """Tags in ``image``; with ``roi`` = (x0, y0, x1, y1) (pixels, end exclusive) quads are
        searched in that window only (backends with ``supports_roi``; the others search the whole
        frame). Corners are always refined and reported on the full image."""
        gray = as_gray(image)
        return _in_order(self._backend.detect(gray, roi if self._backend.supports_roi else None))

    def locate(self, image: np.ndarray) -> list[TagDetection]:
        """The tags of the whole frame with corners good to a pixel or two: where to search next
        (:class:`~services.detector.tracking.TagTracker`'s deferred refresh), not a measurement.
        A backend's ``locate`` when it has a cheaper one (opencv: no corner refinement), else
        :meth:`detect`."""
        locate = getattr(self._backend, "locate", None)
        if locate is None:
            return self.detect(image)
        return _in_order(locate(as_gray(image)))


def _in_order(dets: list[TagDetection]) -> list[TagDetection]:
    """Deterministic order regardless of the backend's internal order: by id, then centre row
    and column."""
    dets.sort(key=lambda d: (d.id, d.center.v, d.center.u))
    return dets
