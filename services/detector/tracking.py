"""Search where the tags were: detection on a window around the previous frame's tags.

In a stream of consecutive frames a tag moves a few pixels from one frame to the next, so the
detector's service searches for quads only in a window around the previous frame's tags (their
bounding box, grown by a margin) instead of the whole frame. The corners are refined on the full
frame as always, so a tag found in the window has exactly the corners a full-frame search gives
(tests/detector/test_detector_tracking.py checks this on a simulated flight).

The whole frame is searched:

- when the stream is not continuous: the first frame, a frame of another size than the previous
  one, a frame whose seq does not follow the previous one, or whose stamp step differs from the
  previous step (a reset jumps the sim clock; a skipped or dropped frame changes the step);
- when the window lost a tag of the previous frame, or a tag it found comes within
  ``EDGE_GUARD_PX`` of a side of the window inside the frame (the same frame is searched again,
  whole): there the window cuts into the tag or into the neighbourhood adaptive thresholding
  looks at, and the quad is not the full frame's (a tag that moved more than the margin, as at a
  reset that the stamps did not show, was found with a corner on the window's side, 6 px off);
- every ``refresh`` frames (tags coming into view): with the default 2, a tag that enters the
  view outside the window is found on the frame it enters or the next one (it waited up to 15
  frames with refresh 15). Cost measured in bench/detector.py (``tracking``);
- when the window would cover most of the frame anyway.

Deterministic: the output is a function of the frames since the last discontinuity, and every
episode of a simulated flight starts with one (the sim stamps its first frame two camera periods
after the last one of the previous episode).

``defer_refresh=True`` (the detector service in a lockstep stack): a refresh is taken off the
frame's critical path. The frame is searched in the window, its tags go out, and the whole-frame
search follows (:meth:`TagTracker.finish_refresh`, after the service published) while the
controller and the sim work on that frame: in lockstep this overlaps with them on the other core
instead of adding ~1-2 ms to every other frame's loop, for one more window search per refresh.
The tags reported are the same, with the same corners; only a tag coming into view outside the
window is reported one frame later (at most ``refresh`` + 1 frames after it appears). The deferred
search only says where the next window goes, so it skips the corner refinement
(:meth:`Detector.locate`: the edge fit was ~30 % of the detector's CPU in a lockstep flight); the
window is grown by at least ``margin_px`` around those corners, which are within a pixel or two.
Discontinuities and lost tags are still searched whole at once.

``background=True`` (with ``defer_refresh``; the detector service in a lockstep stack): the deferred
search runs on a thread of its own, at the lowest scheduling priority (nice 19), with a detector of
its own (OpenCV's search releases the GIL), and its tags join the window one frame later: the
refresh of frame k places the window of frame k + 2, beside frame k + 1's tags. Frame k + 1 does
not wait for it, so on 2 cores the search takes the CPU the loop leaves idle instead of delaying
the controller and the next frame. Deterministic all the same: frame k + 2 always waits for that
search, whenever it ends. A tag coming into view outside the window is reported one frame later
again (at most ``refresh`` + 2 frames after it appears); the tracked tags keep their corners (the
window moves by a pixel or so, far inside its margin).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from schemas import Header, TagDetection
from services.common.lens import Lens
from services.detector.detect import Detector, Roi, corners_array

STAMP_TOL_S = 1e-6  # two stamp steps within this are the same step (sim stamps are exact multiples)
# A window search's tag must keep this far from the window's sides inside the frame: OpenCV's
# adaptive threshold looks at up to half its largest window around a pixel (13 px -> 6; 5 px on the
# 1/2 image -> 5), and the quad's contour must not touch the cut.
EDGE_GUARD_PX = 8
REFRESH_NICE = 19  # the background refresh's thread (Linux: per thread): only the CPU nobody else wants

log = logging.getLogger(__name__)


def _lower_priority(nice: int) -> None:
    try:
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (OSError, AttributeError):  # not Linux, or not allowed: the same tags at normal priority
        pass


@dataclass
class TrackerStats:
    full: int = 0  # frames searched whole (first, discontinuity, refresh, wide window)
    window: int = 0  # frames searched in a window only
    lost: int = 0  # window searches that lost a tag and searched the whole frame again
    edge: int = 0  # window searches with a tag at the window's side: searched whole again
    deferred: int = 0  # refreshes done after the frame's tags went out (defer_refresh), in `full` too
    refresh_failed: int = 0  # background refreshes that raised (logged; the next frame searched whole)


class TagTracker:
    """``detect(header, image)``: :meth:`Detector.detect` for a stream of frames, searching a
    window around the previous frame's tags when it can (see the module docstring).

    ``margin_px`` / ``margin_rate``: the window is the tags' bounding box grown by the larger of
    ``margin_px`` and ``margin_rate`` times the largest tag side; ``max_area``: above this part
    of the frame the window is not worth it.
    """

    def __init__(self, detector: Detector, *, refresh: int = 2, margin_px: int = 32,
                 margin_rate: float = 0.5, max_area: float = 0.5, defer_refresh: bool = False,
                 background: bool = False) -> None:
        if refresh < 1:
            raise ValueError(f"refresh {refresh}: must be >= 1")
        if background and not defer_refresh:
            raise ValueError("background: a deferred refresh only (defer_refresh=True)")
        self.detector = detector
        self.defer_refresh = defer_refresh
        self._pending: np.ndarray | None = None  # a frame whose refresh is still to be done
        # background: the refresh's own detector and thread, the search in flight and its age (frames)
        self._locator = dataclasses.replace(detector) if background else None
        if self._locator is not None:
            self._locator.set_lens(detector.lens)
        self._pool = (ThreadPoolExecutor(max_workers=1, thread_name_prefix="refresh",
                                         initializer=_lower_priority, initargs=(REFRESH_NICE,))
                      if background else None)
        self._job: Future | None = None
        self._job_age = 0
        self.refresh, self.margin_px = refresh, margin_px
        self.margin_rate, self.max_area = margin_rate, max_area
        self.stats = TrackerStats()
        self._seq: int | None = None
        self._stamp = 0.0
        self._step: float | None = None  # stamp step between the last two frames
        self._prev: list[TagDetection] = []
        self._since_full = 0
        self._shape: tuple[int, ...] | None = None

    def close(self) -> None:
        """Stop the background refresh's thread (after the search in flight, if any)."""
        self._take_job()
        if self._pool is not None:
            self._pool.shutdown(wait=True)

    def set_lens(self, lens: Lens | None) -> None:
        """:meth:`Detector.set_lens` on the detector and the background refresh's, between searches."""
        self._take_job()
        self.detector.set_lens(lens)
        if self._locator is not None:
            self._locator.set_lens(lens)

    def reset(self) -> None:
        """Forget the previous frames: the next one is searched whole."""
        self._take_job()
        self._seq, self._step, self._prev, self._since_full, self._shape = None, None, [], 0, None
        self._pending = None

    def _take_job(self) -> list[TagDetection] | None:
        """Wait for the background search in flight: its tags, or None (none, or it failed). The
        callers that only need it done (a reset, a new lens, the end) drop what it returns."""
        job, self._job = self._job, None
        if job is None:
            return None
        try:
            return job.result()
        except Exception:  # a detector bug must not stop the stream: the next frame is searched whole
            self.stats.refresh_failed += 1
            log.exception("background refresh search failed (%d so far)", self.stats.refresh_failed)
            self._seq = None
            return None

    def _continuous(self, header: Header, shape: tuple[int, ...]) -> bool:
        step = header.stamp - self._stamp
        ok = (self._seq is not None and header.seq == self._seq + 1 and self._step is not None
              and abs(step - self._step) <= STAMP_TOL_S and shape == self._shape)
        self._shape = shape
        self._step = step if self._seq is not None and header.seq == self._seq + 1 else None
        self._seq, self._stamp = header.seq, header.stamp
        return ok

    def window(self, width: int, height: int) -> Roi | None:
        """The search window around the previous frame's tags, or None (search the whole frame)."""
        if not self._prev:
            return None
        pts = np.concatenate([corners_array(d) for d in self._prev])
        sides = [float(np.max(np.ptp(corners_array(d), axis=0))) for d in self._prev]
        m = max(self.margin_px, self.margin_rate * max(sides))
        x0, y0 = np.floor(pts.min(axis=0) - m)
        x1, y1 = np.ceil(pts.max(axis=0) + m) + 1
        roi = (max(0, int(x0)), max(0, int(y0)), min(width, int(x1)), min(height, int(y1)))
        if roi[2] <= roi[0] or roi[3] <= roi[1]:
            return None
        if (roi[2] - roi[0]) * (roi[3] - roi[1]) > self.max_area * width * height:
            return None
        return roi

    @property
    def refresh_pending(self) -> bool:
        """A deferred whole-frame search waits for :meth:`finish_refresh`."""
        return self._pending is not None

    def finish_refresh(self) -> None:
        """Do the deferred whole-frame search of the last frame (no-op when none is pending): its
        tags, new ones included, are the next frame's window. :meth:`detect` does it first when the
        caller did not, so the output never depends on whether (or when) this was called."""
        image, self._pending = self._pending, None
        if image is None:
            return
        self.stats.full += 1
        self.stats.deferred += 1
        self._since_full = 1
        if self._pool is not None:  # the search on the refresh thread; its tags join frame k + 2's window
            self._take_job()
            self._job, self._job_age = self._pool.submit(self._locator.locate, image), 0
            return
        self._prev = self.detector.locate(image)  # only the next window: no corner refinement

    def detect(self, header: Header, image: np.ndarray) -> list[TagDetection]:
        self.finish_refresh()
        h, w = image.shape[:2]
        roi = None
        if self._job is not None:
            if self._job_age >= 1:  # the refresh of two frames ago: its new tags join the window
                found = self._take_job()
                if found is not None:
                    known = {d.id for d in self._prev}
                    self._prev = self._prev + [d for d in found if d.id not in known]
            else:
                self._job_age += 1
        continuous = self._continuous(header, image.shape)
        if not continuous:
            self._take_job()
        due = self._since_full >= self.refresh
        if continuous and (not due or self.defer_refresh):
            roi = self.window(w, h)
        dets: list[TagDetection] | None = None
        if roi is not None:
            dets = self.detector.detect(image, roi)
            if {d.id for d in self._prev} - {d.id for d in dets}:
                self.stats.lost += 1
                dets = None
            elif at_window_side(dets, roi, w, h):
                self.stats.edge += 1
                dets = None
            else:
                self.stats.window += 1
                self._since_full += 1
                if due:  # defer_refresh: the whole frame once this frame's tags are out
                    self._pending = image
        if dets is None:
            dets = self.detector.detect(image)
            self.stats.full += 1
            self._since_full = 1
        self._prev = dets
        return dets


def at_window_side(dets: list[TagDetection], roi: Roi, width: int, height: int,
                   guard: float = EDGE_GUARD_PX) -> bool:
    """Whether a tag's corner lies within ``guard`` px of a side of ``roi`` that is inside the
    frame (a side on the frame's own border cuts nothing the full frame has)."""
    x0, y0, x1, y1 = roi
    for d in dets:
        c = corners_array(d)
        (u0, v0), (u1, v1) = c.min(axis=0), c.max(axis=0)
        if ((x0 > 0 and u0 < x0 + guard) or (y0 > 0 and v0 < y0 + guard)
                or (x1 < width and u1 > x1 - 1 - guard) or (y1 < height and v1 > y1 - 1 - guard)):
            return True
    return False
