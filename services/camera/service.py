"""The camera on the bus: a :class:`~.capture.Capture` published through the robot contract's
:class:`~services.robot.contract.CameraContract` (docs/robot.md, docs/camera.md).

Node ``camera``: ``camera/image`` (DROP congestion control: a frame the network cannot take now is
dropped, the newest matters), ``camera/info`` at start, every second and on request, ``diag/camera``
with the capture's counters. ``alive/camera`` is declared while frames flow and undeclared while
the source is gone, so the controller's stale-input abort names the camera.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from schemas import CameraInfo, Header, Image
from services.common.bus import Node
from services.robot.contract import CameraContract

from .capture import Capture, Captured

log = logging.getLogger("ibvs.camera")


@dataclass(frozen=True)
class ServiceConfig:
    publish_rate_hz: float | None = None  # live sources: at most this many frames a second
    stats_period_s: float = 10.0  # wall s between stats log lines
    info_period_s: float = 1.0


def image_of(frame: Captured) -> Image:
    """The wire frame (mono8, stamped with the capture's CLOCK_MONOTONIC read time)."""
    h, w = frame.image.shape
    return Image(header=Header(stamp=frame.stamp, seq=frame.seq, frame_id="camera_optical"), width=w,
                 height=h, data=frame.image.tobytes())


class CameraService:
    """``run()`` until the node stops or the capture is done; returns the exit code (0: stopped or
    a file ended; 1: the capture failed, :attr:`Capture.error` says why)."""

    def __init__(self, node: Node, capture: Capture, info: Callable[[], CameraInfo],
                 cfg: ServiceConfig = ServiceConfig()) -> None:
        self.node, self.capture, self.cfg = node, capture, cfg
        self.contract = CameraContract(node, info, info_period_s=cfg.info_period_s)
        self.published = 0
        c = capture.counters
        for name in ("frames_read", "frames_dropped", "read_errors", "reopens", "open_failures", "loops",
                     "losses"):
            node.counters[name] = (lambda n=name: getattr(c, n))
        node.counters["frames_published"] = lambda: self.published
        node.counters["streaming"] = lambda: float(capture.state == "streaming")

    def run(self) -> int:
        cap = self.capture
        period = 1.0 / self.cfg.publish_rate_hz if self.cfg.publish_rate_hz and cap.source.live else 0.0
        next_pub = 0.0
        next_stats = time.monotonic() + self.cfg.stats_period_s
        while not self.node.stopped:
            now = time.monotonic()
            if period and now < next_pub:  # a live source faster than --rate: the newest at the rate
                self.node.wait(min(next_pub - now, 0.1))
            frame = cap.take(timeout=0.1)
            if cap.state == "streaming" or frame is not None:
                self.contract.periodic()
                self.node.ready()
            elif cap.state == "lost":
                self.node.unready()
            if frame is not None:
                self.contract.publish(image_of(frame))
                self.published += 1
                next_pub = max(next_pub + period, time.monotonic() - period) if period else 0.0
            if time.monotonic() >= next_stats:
                next_stats = time.monotonic() + self.cfg.stats_period_s
                self.log_stats()
            if cap.done and frame is None:
                break
        self.log_stats()
        if cap.state == "failed":
            return 1
        return 0

    def log_stats(self) -> None:
        c = self.capture.counters
        log.info("stats: %s, frames read=%d published=%d dropped=%d read_errors=%d reopens=%d loops=%d",
                 self.capture.state, c.frames_read, self.published, c.frames_dropped, c.read_errors,
                 c.reopens, c.loops)
