"""OpenCV's ``cv2.aruco`` as a backend: it finds and decodes the quads, then ``refine`` places the
corners: ``edges`` (default) = :func:`services.detector.edges.refine_quad_edges` at full
resolution (falls back to SUBPIX on a tag whose fit fails, counted in ``edge_fallbacks``);
``subpix``, ``none``, ``apriltag``, ``contour`` = OpenCV's CORNER_REFINE_* methods.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

from schemas import TagDetection
from services.common.lens import Lens
from services.common.tag_images import OPENCV_DICTS
from services.detector.conventions import OPENCV_TO_OURS, Roi, clip_roi, make_detection
from services.detector.decode import decode_quad, looks_like_a_tag
from services.detector.edges import refine_quad_edges, refine_quads_edges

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
# Two-scale search (``coarse_windows``, off by default): the 3 px window finds the small tags at
# full size; the 13 px window, whose contours cost ~2/3 of detectMarkers at 640x480 (window 3 alone:
# ~0.7 ms, 13 alone ~2.8 ms, both ~4.2 ms; 2,300 and 4,400 contours a synthetic frame), is replaced
# by a 5 px window on the 1/2 image (~10 px at full size, a quarter of the pixels: ~0.8 ms). The
# quads it adds are refined at full size (SUBPIX on the small image first, then the edge fit).
# Measured (bench/detector.py, config opencv-fast, same run, load 19): 5.08 vs 7.18 ms (x1.41; pupil
# decimate 2: 7.29), the same synthetic
# recall and corner error, but 54 instead of 56 real tags matched (Swarmathon 42 vs 44 of 47: a
# 12 px tag and a 40x27 px oblique one only the full-size 13 px window finds). Passing the coarse
# search's rejected candidates to the second-chance decoding recovers neither.
COARSE_WINDOWS: tuple[int, int, int] | None = None
FAST_THRESH_WINDOWS = (3, 3, 10)  # with FAST_COARSE_WINDOWS: Detector.fast()
FAST_COARSE_WINDOWS = (5, 5, 10)
# Quads whose contour is shorter than this are not tags: an 8 px square is 1 px per cell of the
# 8-cell black square, below what any decoding reads (the smallest real tag we decode, on the
# Swarmathon photos, is 12 px). OpenCV's limit is a rate of the image's larger side (0.03: 19 px
# at 640 px, quads from 5 px up), and the many small contours that adaptive thresholding makes of
# texture and noise each cost a polygon fit and checks: at 640x480 this limit (a rate of 0.05)
# made detection ~1.13x faster with the same recall and corners (bench/detector.py: synthetic set,
# the Swarmathon, ViSP and pupil-labs photos). A larger image keeps OpenCV's rate (a longer limit).
MIN_QUAD_PERIMETER_PX = 32.0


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


# Camera noise: with sigma 0.1 (25 gray levels) the 3 px threshold window turns the noise into
# thousands of contours and detectMarkers takes ~17 ms instead of ~1.6. Above NOISE_BLUR_ABOVE
# (gray levels, estimated per frame) the quads are searched on a Gaussian-blurred copy
# (DENOISE_SIGMA px); the edges are fitted on the original (fitting on a blurred copy gave larger
# errors on small tags), a quad the blur put 2-3 px off gets a two-step fit (OpenCVBackend._fit),
# and candidates the blur made unreadable are decoded again from the original (decode.py).
# Measured on noisy renders (thread CPU time, box loaded 8x): 19 ms -> ~6 ms a frame; 40 frames of
# one pose at 2.0 m: 0 missed, tag-size sigma 0.045 px. Sigma 1.3: ~5 ms but 5 of 40 missed at 2 m.
NOISE_BLUR_ABOVE = 6.0
DENOISE_SIGMA = 1.0


_SECOND_DIFF = np.array([[1.0, -2.0, 1.0]], np.float32)


def noise_sigma(gray: np.ndarray, row_step: int = 16) -> float:
    """Robust estimate of the pixel noise (gray levels) from every ``row_step``-th row: the median
    absolute second difference along the row (MAD, scaled for Gaussian noise; edges are rare
    enough not to move the median). The lower median is read off OpenCV's histogram of the
    values (exact integer counts), against ``np.partition``'s 0.16 ms. The differences are taken
    by OpenCV's filter (exact: integer taps on 8-bit pixels) and saturated at 255 for the
    histogram: that moves no median below 255, and one at 255 or above (sigma > 150 levels) is
    noise to both tests that read it. 0.043 ms a 640x480 frame, against 0.056 ms for the same
    value from numpy's int16 differences (bench/detector.py's synthetic frames)."""
    rows = gray[::row_step]
    if rows.shape[1] < 3:
        return 0.0
    d2 = cv2.filter2D(rows, cv2.CV_16S, _SECOND_DIFF, anchor=(1, 0), borderType=cv2.BORDER_CONSTANT)
    d2 = cv2.convertScaleAbs(d2[:, 1:-1])  # |x[i - 1] - 2 x[i] + x[i + 1]|, saturated at 255
    k = (d2.size + 1) // 2 - 1  # the lower median: the (k + 1)-th smallest value
    hist = cv2.calcHist([d2], [0], None, [256], [0, 256]).ravel()
    med = float(np.searchsorted(np.cumsum(hist), k + 1))
    return med * 1.4826 / math.sqrt(6.0)


# Dim frames: the adaptive threshold marks a pixel when it is ``adaptiveThreshConstant`` (7) levels
# darker than its window's mean, an absolute step. A tag whose black and white lie 26-38 gray
# levels apart (an underexposed camera, dusk, haze) then leaves broken contours: the opencv backend
# found 83 % of the dim one-tag scenes of bench/detector.py ("low c"), AprilTag 3 at decimate 1
# (pupil-d1), which thresholds half-way between local extremes, 99.6 %. A frame whose 0.1-99.9 % gray
# levels (value_range) span less than DIM_RANGE_BELOW (and at least DIM_RANGE_MIN and DIM_RANGE_NOISE noise
# sigmas: a flat frame has nothing to find and stretching its noise only makes contours) is searched
# on a copy stretched to 0..255 by a lookup table (0.12 ms); the edges are fitted and the bits read
# on the original, as for the blurred copy. Whether the copy is then blurred is decided on the
# original's noise: the stretched noise is no more noise than before (blurring on it lost 16 px
# tags). Measured (bench/detector.py --against, same run): the dim scenes' recall 83.3 -> 98.3 %
# (opencv-fast 33.3 -> 96.2 %); the normal synthetic set, the real photos and the simulator's rendered
# frames have no stretched frame (0 of 360 frames' corners differ); the range costs ~0.03 ms a frame
# (value_range; --against the parent, 4 runs: x0.986-1.001 frames/s). A faint tag in a bright frame
# is not helped by this (the frame's range is wide): FAINT_STEP is for that.
DIM_RANGE_BELOW = 64
DIM_RANGE_MIN = 16
DIM_RANGE_NOISE = 6.0
# A faint tag in a frame of full contrast (a shadow or glare on the tag, a worn print): the frame's
# range is wide, nothing is stretched, and the 7-level step breaks its contours as in a dim frame.
# A frame where the search found nothing at all is searched once more with the same windows and a
# step of FAINT_STEP levels. Frames with a tag never pay for it, so a flight's frames and corners
# are unchanged; a faint tag beside a found one is not looked for. Measured (bench/detector.py,
# "faint": one tag of 16-100 px, 26-38 levels from black to white, in a frame of full contrast):
# 48.8 -> 68.3 % found (AprilTag 3 at decimate 1: 37.5 %), no false detection on the tag-free frames;
# a frame with no tag costs 1.8-3x (plain ground 0.65 -> 1.2 ms, textured 2.7 -> 7.9 ms). The same
# step on every frame would cost every frame (1.3x with 5 levels, measured), and a second search on
# the 1/2 image was cheaper on tag-free frames (2x) but found 59.6 %. The lockstep flights of
# bench/flight.py --random 8 --extras (noise and gusts included) are the same flights with it.
FAINT_STEP = 4.0
# A frame full of quads that are not tags (a checkerboard floor, tiles, a calibration target): every
# square is a candidate that aruco rejects. bench/detector.py's tag-free checkerboards (8-60 px
# squares) made up to 1,820 a frame, and the second chance pre-checked and fitted each (~0.3 ms:
# a checker square passes looks_like_a_tag, dark inside a bright margin): 0.3-0.8 s a frame, of
# which detectMarkers itself 12-270 ms. Past SECOND_CHANCE_MAX rejected candidates only the largest
# get the second chance, and past BUSY_CANDIDATES the faint search (which would make and check
# still more) is skipped. Neither limit is reached on the synthetic set (at most 12 rejected a
# frame), the real photos (35), the dim and faint scenes or the simulator's frames (4): their tags
# and corners are unchanged. What is left on a floor of 8-9 px squares is detectMarkers' own (up to
# ~260 ms): MIN_QUAD_PERIMETER_PX 40 instead of 32 would cut that frame to 55 ms, with the same
# synthetic corners, but loses a real 10 px tag on a Swarmathon photo (kept at 32).
SECOND_CHANCE_MAX = 64
BUSY_CANDIDATES = 64


def value_range(gray: np.ndarray, row_step: int = 16, rate: float = 0.001) -> tuple[int, int]:
    """(low, high): the ``rate`` and 1 - ``rate`` quantiles of the gray levels of every
    ``row_step``-th row (~19 pixels at 640x480: a few hot pixels do not set the range, and a tag
    of ~20 px does). The 1 % quantiles instead called 2 of 140 of the simulator's frames dim (a
    small tag on plain ground, bench/detector.py's rendered set); these call none, and every dim
    scene dim. ~30 us a 640x480 frame."""
    c = cv2.calcHist([gray[::row_step]], [0], None, [256], [0, 256]).ravel().cumsum()
    n = c[-1]
    return int(c.searchsorted(rate * n)), int(c.searchsorted((1.0 - rate) * n))


def stretched(gray: np.ndarray, sigma: float) -> np.ndarray | None:
    """``gray`` with its gray levels stretched to 0..255 when the frame is dim (DIM_RANGE_BELOW;
    ``sigma``: its noise, :func:`noise_sigma`), else None."""
    lo, hi = value_range(gray)
    span = hi - lo
    if not (DIM_RANGE_MIN <= span < DIM_RANGE_BELOW and span >= DIM_RANGE_NOISE * sigma):
        return None
    lut = np.clip((np.arange(256, dtype=np.float32) - lo) * (255.0 / span), 0, 255).astype(np.uint8)
    return cv2.LUT(gray, lut)


class OpenCVBackend:
    supports_roi = True

    def __init__(self, family: str, refine: str, thresh_windows: tuple[int, int, int],
                 decimate: int = 1, decode_rejected: bool = True, denoise: bool = True,
                 coarse_windows: tuple[int, int, int] | None = None, stretch: bool = True,
                 faint: bool = True) -> None:
        if refine not in _REFINE_METHODS:
            raise ValueError(f"refine {refine!r}: one of {', '.join(_REFINE_METHODS)}")
        self.family, self.refine, self.decimate = family, refine, decimate
        self.thresh_windows = thresh_windows
        self.decode_rejected = decode_rejected and refine == "edges"
        self.rescued = 0  # tags decoded by the second chance (services.detector.decode)
        self.denoise = denoise
        self.denoised = 0  # frames searched on the blurred copy
        self.stretch = stretch
        self.stretched = 0  # dim frames searched on the stretched copy (DIM_RANGE_BELOW)
        self.edge_fallbacks = 0  # tags whose edge fit failed (SUBPIX used instead)
        self.lens: Lens | None = None  # a distorted camera: the edge fit's sides are straight undistorted
        dic = cv2.aruco.getPredefinedDictionary(OPENCV_DICTS[family])
        self._dict = dic
        # Decimated search: SUBPIX on the small image (cheap) gets the corners within a pixel
        # or so of full size; the edge fit cannot start from polygon-approximation corners
        # that are 2-4 px off (measured on the ViSP photo).
        self._aruco_refine = "subpix" if decimate > 1 else refine
        self._params = opencv_params(self._aruco_refine, thresh_windows=thresh_windows)
        self._aruco = cv2.aruco.ArucoDetector(dic, self._params)
        self._aruco_roi = cv2.aruco.ArucoDetector(dic, self._params)  # window searches
        self._roi_side = 0  # larger side of the window its parameters are scaled for
        self._full_side = 0  # larger side of the frame self._params' perimeter limits are for
        self._default_min_rate = self._params.minMarkerPerimeterRate
        self.coarse_windows = coarse_windows
        self._aruco_coarse = None
        if coarse_windows is not None:
            q = opencv_params("subpix", thresh_windows=coarse_windows)
            self._aruco_coarse = cv2.aruco.ArucoDetector(dic, q)
        self._cells = dic.markerSize + 2  # black-square width in cells
        # the second search of a frame where nothing was found (FAINT_STEP); full size only
        self.faint = faint and decimate == 1 and coarse_windows is None
        self._aruco_faint = cv2.aruco.ArucoDetector(dic, self._params) if self.faint else None
        self.faint_searches = 0  # frames searched again
        self.busy_frames = 0  # searches with more rejected candidates than SECOND_CHANCE_MAX
        self.faint_found = 0  # ... in which that found a tag

    def _fit_limits(self, full: int) -> None:
        """The perimeter limits for a frame whose larger side is ``full`` px: at least
        ``MIN_QUAD_PERIMETER_PX`` (the window searches rescale them from these)."""
        if full == self._full_side:
            return
        self._params.minMarkerPerimeterRate = max(self._default_min_rate, MIN_QUAD_PERIMETER_PX / full)
        self._aruco.setDetectorParameters(self._params)
        if self._aruco_faint is not None:
            q = opencv_params(self._aruco_refine, thresh_windows=self.thresh_windows)
            q.minMarkerPerimeterRate = self._params.minMarkerPerimeterRate
            q.adaptiveThreshConstant = FAINT_STEP
            self._aruco_faint.setDetectorParameters(q)
        self._full_side, self._roi_side = full, 0

    def _find_quads(self, gray: np.ndarray, roi: Roi
                    ) -> tuple[list[np.ndarray], np.ndarray | None, list[np.ndarray]]:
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
        corners, ids, rejected = self._aruco_roi.detectMarkers(gray[y0:y1, x0:x1])
        offset = np.array([x0, y0], dtype=np.float64)
        return ([np.asarray(c, dtype=np.float64).reshape(4, 2) + offset for c in corners], ids,
                [np.asarray(c, dtype=np.float64).reshape(4, 2) + offset for c in rejected])

    def detect(self, image: np.ndarray, roi: Roi | None = None) -> list[TagDetection]:
        return self._detect(image, roi, refine=True)

    def locate(self, image: np.ndarray) -> list[TagDetection]:
        """Where the tags are, for a tracker's next window (:meth:`Detector.locate`): the same
        search and decoding as :meth:`detect` on the whole frame, the found quads' corners as the
        search gave them (``refine`` not run: within a pixel or two). The edge fit is most of a
        deferred refresh's cost in a flight and its corners were never published."""
        return self._detect(image, None, refine=False)

    def _detect(self, image: np.ndarray, roi: Roi | None, *, refine: bool) -> list[TagDetection]:
        n = self.decimate
        h, w = image.shape
        # a dim frame: quads searched on a stretched copy (DIM_RANGE_BELOW), a noisy one on a blurred
        # copy (NOISE_BLUR_ABOVE); the edges are fitted on the original
        search = fit = image
        sigma = noise_sigma(image) if self.denoise or self.stretch else 0.0
        if self.stretch:
            bright = stretched(image, sigma)
            if bright is not None:
                search = bright
                self.stretched += 1
        if self.denoise and sigma > NOISE_BLUR_ABOVE:
            search = cv2.GaussianBlur(search, (0, 0), DENOISE_SIGMA)
            self.denoised += 1
        if n == 1:
            self._fit_limits(max(h, w))
        windowed = roi is not None and n == 1 and (roi[0], roi[1], roi[2], roi[3]) != (0, 0, w, h)
        if windowed:
            corners, ids, rejected = self._find_quads(search, clip_roi(roi, w, h))
        elif n > 1 and min(h, w) >= 8 * n:
            small = cv2.resize(search, (w // n, h // n), interpolation=cv2.INTER_AREA)
            corners, ids, _rejected = self._aruco.detectMarkers(small)
            # pixel centre i of the 1/n image covers full-size pixels n*i .. n*i + n - 1
            corners = [np.asarray(c, dtype=np.float64) * n + (n - 1) / 2.0 for c in corners]
            rejected = []
        elif self._aruco_coarse is not None and min(h, w) >= 16:
            corners, ids, rejected = self._two_scale(search)
        else:
            corners, ids, rejected = self._aruco.detectMarkers(search)
        out = self._tags(corners, ids, rejected, fit, image, refine)
        if not out and not windowed and self._aruco_faint is not None and len(rejected) <= BUSY_CANDIDATES:
            # nothing found in the whole frame: once more with the smaller threshold step (FAINT_STEP)
            self.faint_searches += 1
            out = self._tags(*self._aruco_faint.detectMarkers(search), fit, image, refine)
            self.faint_found += bool(out)
        return out

    def _tags(self, corners: list[np.ndarray], ids: np.ndarray | None, rejected: list[np.ndarray],
              fit: np.ndarray, image: np.ndarray, refine: bool) -> list[TagDetection]:
        """Detections of one search's quads: corners placed on ``fit`` (``refine``), then the second
        chance for its rejected candidates."""
        # OpenCV 5: no tags -> ids is an EMPTY array (not None), shape (N,) (4.x: (N, 1)).
        ids = np.zeros(0, int) if ids is None else np.asarray(ids).reshape(-1)
        quads = [np.asarray(c, dtype=np.float64).reshape(4, 2)[OPENCV_TO_OURS] for c in corners]
        if refine and self.refine == "edges":
            quads = self._refine_edges(fit, quads)
        elif refine and self.decimate > 1 and self.refine == "subpix":
            quads = [self._subpix(fit, q) for q in quads]
        out = [make_detection(int(i), q, self.family) for i, q in zip(ids, quads, strict=True)]
        if self.decode_rejected and len(rejected):
            out += self._second_chance(fit, image, rejected, out)
        return out

    def _two_scale(self, gray: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, list[np.ndarray]]:
        """The fine windows on ``gray``, the coarse ones on its 1/2 box-filtered image; a coarse tag
        is kept only when no fine tag contains its centre (the fine corners start the edge fit
        closer). Corners are full-size pixels."""
        corners, ids, rejected = self._aruco.detectMarkers(gray)
        corners = [np.asarray(c, dtype=np.float64).reshape(4, 2) for c in corners]
        ids = np.zeros(0, int) if ids is None else np.asarray(ids).reshape(-1)
        h, w = gray.shape
        small = cv2.resize(gray, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        c2, ids2, _rej2 = self._aruco_coarse.detectMarkers(small)  # its rejected: no rescue (measured)
        rejected = list(rejected)
        if ids2 is None or not len(ids2):
            return corners, ids, rejected
        fine = [c.astype(np.float32) for c in corners]
        extra_c, extra_i = [], []
        for c, i in zip(c2, np.asarray(ids2).reshape(-1), strict=True):
            q = np.asarray(c, dtype=np.float64).reshape(4, 2) * 2 + 0.5  # 1/2 pixel i covers 2i, 2i + 1
            ctr = q.mean(axis=0)
            if any(cv2.pointPolygonTest(f, (float(ctr[0]), float(ctr[1])), False) >= 0 for f in fine):
                continue
            extra_c.append(q)
            extra_i.append(int(i))
        return corners + extra_c, np.concatenate([ids, np.array(extra_i, int)]), rejected

    def _second_chance(self, gray: np.ndarray, original: np.ndarray, rejected: list[np.ndarray],
                       found: list[TagDetection]) -> list[TagDetection]:
        """Rejected candidates, edge-fitted on ``gray`` and decoded again from ``original``
        (services.detector.decode)."""
        taken = [np.array([[p.u, p.v] for p in d.corners], np.float32) for d in found]
        out: list[TagDetection] = []
        if len(rejected) > SECOND_CHANCE_MAX:  # a checkerboard's squares: the largest only (BUSY_CANDIDATES)
            area = [abs(cv2.contourArea(np.asarray(c, np.float32).reshape(4, 2))) for c in rejected]
            order = sorted(range(len(rejected)), key=lambda i: -area[i])[:SECOND_CHANCE_MAX]
            rejected = [rejected[i] for i in order]
            self.busy_frames += 1
        for c in rejected:
            q = np.asarray(c, dtype=np.float64).reshape(4, 2)
            ctr = q.mean(axis=0)
            # a quad inside a found tag is one of its data-bit blobs (most of the rejected)
            pt = (float(ctr[0]), float(ctr[1]))
            if any(cv2.pointPolygonTest(t, pt, False) >= 0 for t in taken):
                continue
            nxt = np.roll(q, -1, axis=0)
            if float(np.sum(q[:, 0] * nxt[:, 1] - nxt[:, 0] * q[:, 1])) < 0:  # clockwise on screen
                q = q[::-1].copy()
            if not looks_like_a_tag(original, q, self._cells):  # ~30 us: most candidates end here
                continue
            fitted = self._fit(gray, q)
            if fitted is None:
                continue
            hit = decode_quad(original, fitted, self._dict)
            if hit is None:
                continue
            tag_id, rot = hit
            quad = np.roll(fitted, rot, axis=0)[OPENCV_TO_OURS]  # detectMarkers' order, then ours
            det = make_detection(tag_id, quad, self.family)
            taken.append(quad.astype(np.float32))
            out.append(det)
            self.rescued += 1
        return out

    def _fit(self, gray: np.ndarray, quad: np.ndarray) -> np.ndarray | None:
        """The edge fit, or :meth:`_refit` when it refuses."""
        fitted = refine_quad_edges(gray, quad, self._cells, lens=self.lens)
        return fitted if fitted is not None else self._refit(gray, quad)

    def _refit(self, gray: np.ndarray, quad: np.ndarray) -> np.ndarray | None:
        """A quad the edge fit refused (corners 2-3 px off: a small tag's polygon approximation, or
        quads found on the blurred copy of a noisy frame): a first fit may move them by up to a
        cell and a second one must confirm the square."""
        lens = self.lens
        first = refine_quad_edges(gray, quad, self._cells, max_move_cells=1.0, lens=lens)
        return None if first is None else refine_quad_edges(gray, first, self._cells, lens=lens)

    def _refine_edges(self, gray: np.ndarray, quads: list[np.ndarray]) -> list[np.ndarray]:
        """The edge fit of a frame's quads, in one pass where their layouts match
        (:func:`~services.detector.edges.refine_quads_edges`); a quad it refuses gets
        :meth:`_refit`, then SUBPIX (counted in ``edge_fallbacks``)."""
        out = []
        for quad, fitted in zip(quads, refine_quads_edges(gray, quads, self._cells, lens=self.lens),
                                strict=True):
            if fitted is None:
                fitted = self._refit(gray, quad)
            if fitted is None:
                self.edge_fallbacks += 1
                fitted = self._subpix(gray, quad)
            out.append(fitted)
        return out

    def _subpix(self, gray: np.ndarray, quad: np.ndarray) -> np.ndarray:
        # OpenCV's SUBPIX on one tag with its own window rule: half-window = 0.3 cell, 1..5 px
        # (a larger one reaches the data bits' corners and converges there)
        side = float(np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1).mean())
        win = max(1, min(5, round(0.3 * side / self._cells)))
        pts = quad.astype(np.float32).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.1)
        return cv2.cornerSubPix(gray, pts, (win, win), (-1, -1), crit).reshape(4, 2).astype(np.float64)


def make(settings: Detector) -> OpenCVBackend:
    return OpenCVBackend(settings.family, settings.refine, settings.thresh_windows, settings.opencv_decimate,
                         settings.decode_rejected, settings.denoise, settings.coarse_windows,
                         settings.stretch, settings.faint)
