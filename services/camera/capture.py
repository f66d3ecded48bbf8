"""The capture thread: reads a :class:`~.source.Source` as fast as it delivers (or at the file's
pace) and keeps the NEWEST frame only, so a consumer slower than the camera never sees old frames.

Time stamps: CLOCK_MONOTONIC (``time.monotonic()``) taken the moment ``read()`` returns the frame,
in seconds. OpenCV's ``CAP_PROP_POS_MSEC`` is not used: for a file it is the position in the
file, for V4L2 a driver-dependent buffer time, for a stream the container's clock: none is this
computer's capture clock. The read time is later than the exposure by the device's and driver's
buffering (about one frame period at most with the buffer of 1 asked for); it is what the
companion computer knows for every kind of source, and on the same clock as the controller's.

Losses: a live source (device, stream) that fails to open or stops delivering (3 failed reads in
a row: unplugged, stream dropped) is closed and reopened with backoff (``backoff_s`` doubling to
``backoff_max_s``); a file that ends is reopened with ``loop``, else the capture ends. Counters:
``frames_read``, ``frames_dropped`` (overwritten before anyone took them), ``read_errors``,
``reopens``, ``open_failures``, ``loops``, ``losses``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from .source import Reader, Source, SourceError, open_reader, to_mono8

log = logging.getLogger("ibvs.camera")

State = Literal["opening", "streaming", "lost", "ended", "failed"]
LOST_AFTER_FAILED_READS = 3


@dataclass(frozen=True)
class Captured:
    seq: int  # index of the frame among all frames read (gaps = frames dropped)
    stamp: float  # CLOCK_MONOTONIC at read, s
    image: np.ndarray  # (height, width) uint8


@dataclass
class CaptureCounters:
    frames_read: int = 0
    frames_dropped: int = 0
    read_errors: int = 0
    reopens: int = 0
    open_failures: int = 0
    loops: int = 0
    losses: int = 0  # a live source that stopped delivering


class Capture:
    """``Capture(source, rate_hz=...).start()``; then :meth:`take` the newest frame.

    ``rate_hz``: files and folders are read at this pace (their own rate by default); live
    sources are read as they come. ``check(width, height)`` returns why a frame size is wrong (a
    calibration for another size): the capture then fails with that reason."""

    def __init__(self, source: Source, *, rate_hz: float | None = None, loop: bool = False,
                 check: Callable[[int, int], str | None] | None = None, backoff_s: float = 0.2,
                 backoff_max_s: float = 5.0, clock: Callable[[], float] = time.monotonic,
                 opener: Callable[[Source], Reader] | None = None) -> None:
        self.source, self.rate_hz, self.loop, self.check = source, rate_hz, loop, check
        self.backoff_s, self.backoff_max_s, self.clock = backoff_s, backoff_max_s, clock
        self._open = opener or (lambda s: open_reader(s, request_fps=rate_hz if s.live else None))
        self.counters = CaptureCounters()
        self.state: State = "opening"
        self.error: str | None = None  # why it failed (state "failed")
        self.fps: float | None = None  # the rate frames are read at, once known
        self.size: tuple[int, int] | None = None  # (width, height) of the last frame
        self._slot: Captured | None = None
        self._cv = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="capture", daemon=True)

    def start(self) -> Capture:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        self._thread.join(5.0)

    @property
    def done(self) -> bool:
        """Ended or failed: no frame will come any more."""
        return self.state in ("ended", "failed")

    def take(self, timeout: float) -> Captured | None:
        """The newest frame not taken yet (None after ``timeout`` s or once done)."""
        with self._cv:
            if self._slot is None and not self.done:
                self._cv.wait(timeout)
            got, self._slot = self._slot, None
            return got

    def wait_first(self, timeout: float) -> bool:
        """Until the first frame was read or the capture is done; True when streaming."""
        deadline = time.monotonic() + timeout
        with self._cv:
            while self.counters.frames_read == 0 and not self.done and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cv.wait(min(left, 0.1))
        return self.counters.frames_read > 0

    # -- the thread -------------------------------------------------------------------------------
    def _set(self, state: State, error: str | None = None) -> None:
        with self._cv:
            self.state, self.error = state, error
            self._cv.notify_all()

    def _run(self) -> None:
        try:
            self._loop()
        except SourceError as exc:
            log.error("%s", exc)
            self._set("failed", str(exc))
        except Exception as exc:  # never die silently: the service sees "failed" and says why
            log.exception("capture of %s failed", self.source.text)
            self._set("failed", f"capture failed: {exc!r}")

    def _loop(self) -> None:
        delay = self.backoff_s
        first = True
        while not self._stop.is_set():
            try:
                reader = self._open(self.source)
            except OSError as exc:  # a live source not there (yet): try again later
                self.counters.open_failures += 1
                log.warning("%s: %s: retrying in %.1f s (%d failed opens)", self.source.text, exc, delay,
                            self.counters.open_failures)
                if self._stop.wait(delay):
                    return
                delay = min(self.backoff_max_s, delay * 2)
                self.counters.reopens += 1
                continue
            if not first:
                log.info("%s: reopened", self.source.text)
            first = False
            try:
                outcome = self._read_all(reader)
            finally:
                reader.close()
            if outcome == "streamed":
                delay = self.backoff_s  # it worked for a while: start the backoff over
            if outcome in ("stopped", "failed"):
                return
            if outcome == "ended":
                if not self.loop:
                    log.info("%s: end of file after %d frames: the camera stops (--loop replays it)",
                             self.source.text, self.counters.frames_read)
                    self._set("ended")
                    return
                self.counters.loops += 1
                log.info("%s: end of file: looping (pass %d)", self.source.text, self.counters.loops + 1)
                continue
            # lost: a live source stopped delivering
            self.counters.losses += 1
            self._set("lost")
            log.warning("%s: source lost (%d failed reads in a row; %d read errors in all): reopening "
                        "in %.1f s", self.source.text, LOST_AFTER_FAILED_READS, self.counters.read_errors,
                        delay)
            if self._stop.wait(delay):
                return
            delay = min(self.backoff_max_s, delay * 2)
            self.counters.reopens += 1

    def _read_all(self, reader: Reader) -> str:
        """Read until the end / a loss / stop: "ended", "lost", "streamed" (lost after frames),
        "stopped" or "failed"."""
        live = self.source.live
        rate = self.rate_hz or reader.fps or (None if live else 30.0)
        if self.fps is None or not live:
            self.fps = rate or reader.fps
        period = 0.0 if live or not rate else 1.0 / rate
        due = time.monotonic()
        failed_reads, got_any = 0, False
        while not self._stop.is_set():
            if period:  # files and folders: at the rate, never faster
                now = time.monotonic()
                if due > now and self._stop.wait(due - now):
                    return "stopped"
                due = max(due + period, time.monotonic() - period)  # late: no burst to catch up
            frame = reader.read()
            stamp = self.clock()
            if frame is None:
                if not live:
                    if not got_any and self.counters.frames_read == 0:
                        raise SourceError(f"{self.source.text}: no frame could be decoded (corrupt file?)")
                    return "ended"
                self.counters.read_errors += 1
                failed_reads += 1
                if failed_reads >= LOST_AFTER_FAILED_READS:
                    return "streamed" if got_any else "lost"
                continue
            failed_reads = 0
            try:
                mono = to_mono8(frame)
            except ValueError as exc:
                self.counters.read_errors += 1
                log.warning("%s: frame skipped: %s", self.source.text, exc)
                continue
            h, w = mono.shape
            if self.check is not None:
                why = self.check(w, h)
                if why is not None:
                    log.error("%s", why)
                    self._set("failed", why)
                    return "failed"
            got_any = True
            with self._cv:
                if self._slot is not None:
                    self.counters.frames_dropped += 1  # nobody took it: the newest wins
                self._slot = Captured(self.counters.frames_read, stamp, mono)
                self.counters.frames_read += 1
                self.size = (w, h)
                self.state = "streaming"
                self._cv.notify_all()
        return "stopped"
