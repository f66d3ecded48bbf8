"""The autopilot's clock -> the companion's CLOCK_MONOTONIC (docs/robot.md, "Time").

MAVLink telemetry is stamped with ``time_boot_ms`` (ms since the autopilot booted). The driver
stamps ``imu`` in the companion's CLOCK_MONOTONIC, like the camera's frames, by a running offset:
for every message, ``receipt - device`` is the true offset plus the link's delay, and a delay only
ever adds, so the offset is the MINIMUM of ``receipt - device`` over a sliding window (``window_s``
of receipt time: long enough to contain a fast delivery, short enough to follow the two clocks'
drift, ~1e-5 on crystals: 0.1 ms over 10 s). A device time that goes back (a reboot, the 32-bit
ms counter's wrap after 49.7 days) starts the estimate afresh.
"""

from __future__ import annotations

import collections


class BootClock:
    """``stamp(device_s, receipt_s)`` -> the device time in the receiver's clock, s."""

    def __init__(self, window_s: float = 10.0, reboot_s: float = 1.0) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.window_s = window_s
        self.reboot_s = reboot_s  # a device time this far behind the last one is a reboot
        self.resets = 0
        # (receipt, offset) with strictly increasing offsets: the front is the window's minimum
        self._mins: collections.deque[tuple[float, float]] = collections.deque()
        self._last_device: float | None = None

    @property
    def offset(self) -> float | None:
        """The current estimate (receiver clock minus device clock), s; None before any sample."""
        return self._mins[0][1] if self._mins else None

    def update(self, device_s: float, receipt_s: float) -> float:
        """Add one sample; returns the offset."""
        if self._last_device is not None and device_s < self._last_device - self.reboot_s:
            self._mins.clear()
            self.resets += 1
        self._last_device = device_s
        off = receipt_s - device_s
        q = self._mins
        while q and q[-1][1] >= off:  # never the minimum again while this one is in the window
            q.pop()
        q.append((receipt_s, off))
        while q[0][0] < receipt_s - self.window_s and len(q) > 1:
            q.popleft()
        return q[0][1]

    def stamp(self, device_s: float, receipt_s: float) -> float:
        """``device_s`` (autopilot time, s) in the receiver's clock, updating the estimate."""
        return device_s + self.update(device_s, receipt_s)
