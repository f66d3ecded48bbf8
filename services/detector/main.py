"""The detector service: ``camera/image`` (latest frame only) -> ``tags`` for EVERY processed frame.

Thin wiring around pure functions (:func:`frame_to_array`, :func:`process_frame`) that the tests
call without zenoh. Frames are searched through a :class:`~services.detector.tracking.TagTracker`
(a window around the previous frame's tags) unless ``track=False``; with ``defer_refresh``
(lockstep stacks) its periodic whole-frame refresh runs after the frame's tags are published.
A frame that arrives while one is being detected replaces the waiting one (never a queue behind
a slow detection); the frames replaced so far go out as ``skipped_frames``.
Bad frames are dropped, counted and logged; the service never dies of one.

``camera/info`` (subscribed, and queried once at start for late joining) gives the lens: a
distorted camera's tag sides are fitted in the undistorted image (:meth:`Detector.set_lens`);
the corners published stay raw pixels.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from schemas import CameraInfo, Image, TagDetections
from services.common.bus import BusSettings, CallError, Node, RateLimitedLog
from services.common.lens import Lens
from services.detector.detect import Backend, BadImage, Detector
from services.detector.tracking import TagTracker

log = logging.getLogger("ibvs.detector")


class BadFrame(ValueError):
    """A camera message that cannot be turned into an image."""


def frame_to_array(msg: Image) -> np.ndarray:
    """The frame as a (height, width) uint8 array (no copy). The wire model already validates the
    size, but a model built without validation (``model_construct``) must not crash us."""
    if msg.encoding != "mono8":
        raise BadFrame(f"encoding {msg.encoding!r} is not mono8")
    n = msg.width * msg.height
    if msg.width <= 0 or msg.height <= 0 or len(msg.data) != n:
        raise BadFrame(f"data length {len(msg.data)} does not match {msg.width}x{msg.height}")
    return np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width)


def process_frame(detector: Detector | TagTracker, msg: Image, *, skipped_frames: int = 0) -> TagDetections:
    """Detect on one frame (a tracker also gets its header); the result carries the frame's
    header. Raises :class:`BadFrame`."""
    img = frame_to_array(msg)
    t0 = time.perf_counter()
    try:
        if isinstance(detector, TagTracker):
            dets = detector.detect(msg.header, img)
        else:
            dets = detector.detect(img)
    except BadImage as exc:
        raise BadFrame(str(exc)) from None
    ms = (time.perf_counter() - t0) * 1e3
    return TagDetections(header=msg.header, detections=dets, processing_time_ms=ms,
                         image_width=msg.width, image_height=msg.height, skipped_frames=skipped_frames)


@dataclass
class Stats:
    processed: int = 0
    bad: int = 0
    failed: int = 0
    bad_info: int = 0


def lens_of(info: CameraInfo) -> Lens | None:
    """The lens the edge fit needs (None: a pinhole camera). Raises ValueError for a lens model
    that is not invertible over the image."""
    lens = Lens.from_info(info)
    if lens.is_pinhole:
        return None
    why = lens.problem(info.width, info.height)
    if why is not None:
        raise ValueError(why)
    return lens


class _LatestInfo:
    """The newest ``camera/info``, from the subscriber's thread or the start-up query."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._info: CameraInfo | None = None
        self.seen = threading.Event()

    def put(self, info: CameraInfo) -> None:
        with self._lock:
            self._info = info
        self.seen.set()

    def take(self) -> CameraInfo | None:
        with self._lock:
            info, self._info = self._info, None
        return info


def run(settings: BusSettings, *, family: str = "36h11", backend: Backend = "opencv", threads: int = 1,
        track: bool = True, defer_refresh: bool = False, refresh_thread: bool = True,
        stats_period_s: float = 30.0, faint: bool = True) -> Stats:
    """Run until SIGINT/SIGTERM. ``threads``: OpenCV's (and pupil's) worker threads; 1 makes the
    output a pure function of the frames (lockstep determinism). ``faint``: :class:`Detector`'s.
    ``refresh_thread`` (with ``defer_refresh``): that refresh on a thread of its own
    (:class:`TagTracker`'s ``background``)."""
    cv2.setNumThreads(threads)
    detector = Detector(family=family, backend=backend, threads=threads, faint=faint)
    # defer_refresh: the refresh search after the tags went out, off a lockstep loop's path (tracking.py)
    tracker = (TagTracker(detector, defer_refresh=defer_refresh, background=defer_refresh and refresh_thread)
               if track else None)
    stats = Stats()
    warn = RateLimitedLog(log)
    with Node("detector", settings) as node:
        frames = node.subscriber(node.keys.camera_image, Image, latest_only=True)
        tags = node.publisher(node.keys.tags, TagDetections, reliable=True)
        infos = _LatestInfo()
        node.subscriber(node.keys.camera_info, CameraInfo, on_message=infos.put)
        # diag/detector (ibvs diag): what happened to the frames, beside the channels' counters
        for name in ("processed", "bad", "failed", "bad_info"):
            node.counters[f"frames_{name}"] = lambda n=name: getattr(stats, n)
        node.counters["frames_dim"] = lambda: detector.dim_frames  # searched stretched
        node.counters["frames_noisy"] = lambda: detector.noisy_frames  # searched blurred
        node.counters["frames_faint"] = lambda: detector.faint_frames  # a tag found by the second search
        node.counters["edge_fallbacks"] = lambda: detector.edge_fallbacks

        def fetch_info() -> None:  # late joining: the sim published its first info before we came
            while not node.stopped and not infos.seen.is_set():
                try:
                    infos.put(node.call(node.keys.camera_info, None, CameraInfo, timeout=1.0))
                except CallError:
                    node.wait(0.5)
                except Exception:
                    log.exception("camera/info query failed")
                    node.wait(1.0)

        threading.Thread(target=fetch_info, name="camera-info", daemon=True).start()
        lens: Lens | None = None
        log.info("detecting %s tags (%s backend, %d thread(s)) on %s -> %s", family, backend, threads,
                 frames.key, tags.key)
        node.ready()
        last_stats = time.monotonic()
        while not node.stopped:
            info = infos.take()
            if info is not None:
                try:
                    new = lens_of(info)
                except ValueError as exc:
                    stats.bad_info += 1
                    warn.warning("ignoring camera/info (#%d): %s", stats.bad_info, exc)
                else:
                    if new != lens:
                        lens = new
                        (tracker or detector).set_lens(lens)
                        log.info("lens: %s", "pinhole" if lens is None else
                                 f"{lens.model} {list(lens.coeffs)} (sides fitted undistorted)")
            msg = frames.recv(timeout=0.2)
            if msg is not None:
                try:
                    out = process_frame(tracker or detector, msg, skipped_frames=frames.dropped)
                except BadFrame as exc:
                    stats.bad += 1
                    warn.warning("dropped bad frame seq %s (#%d): %s", msg.header.seq, stats.bad, exc)
                    continue
                except Exception:  # a detector bug must not stop the stream
                    stats.failed += 1
                    log.exception("detection failed on frame seq %s", msg.header.seq)
                    continue
                stats.processed += 1  # before the put: whoever has the tags finds the frame counted
                tags.put(out)
                if tracker is not None and tracker.refresh_pending:
                    try:
                        tracker.finish_refresh()  # while the controller and the sim work on this frame
                    except Exception:  # a detector bug must not stop the stream
                        stats.failed += 1
                        log.exception("refresh search failed after frame seq %s", msg.header.seq)
                        tracker.reset()
            if time.monotonic() - last_stats >= stats_period_s:
                last_stats = time.monotonic()
                log.info("processed %d frames (dim %d, noisy %d, faint %d), skipped %d, malformed %d, "
                         "bad %d, failed %d", stats.processed, detector.dim_frames, detector.noisy_frames,
                         detector.faint_frames, frames.dropped, frames.malformed, stats.bad, stats.failed)
        if tracker is not None:
            tracker.close()
        log.info("stopping: processed %d frames (dim %d, noisy %d, faint %d), skipped %d, malformed %d, "
                 "bad %d, failed %d%s", stats.processed, detector.dim_frames, detector.noisy_frames,
                 detector.faint_frames, frames.dropped, frames.malformed, stats.bad, stats.failed,
                 "" if tracker is None else f", tracking {tracker.stats}")
    return stats
