"""Keep-newest for a ROS 2 camera topic: a frame goes on only when it is newer than the last one.

A subscription of depth 1 (best effort) already keeps a flood from queuing up; what it lets
through can still be a frame seen before: a second publisher on the topic, a driver that
re-publishes its last frame, messages from two writers arriving out of order. Those frames would
make the detector and the controller work again on an old view (and, in lockstep, answer a frame
twice), so they are dropped and counted here. A stamp more than :data:`CLOCK_JUMP_S` before the
last one is a clock that started again (a restarted driver or simulator: ROS time jumps back), not
an old frame: it is taken, and the newest starts from it. Pure: no rclpy, no bus.
"""

from __future__ import annotations

from dataclasses import dataclass

# back by more than this: a restarted clock (30 frames at 30 Hz: no reordering is that late)
CLOCK_JUMP_S = 1.0


@dataclass
class NewestOnly:
    last_s: float | None = None  # header stamp (s) of the last frame let through
    stale: int = 0  # frames dropped: not newer than the last one
    clock_jumps: int = 0  # stamps that went back by more than CLOCK_JUMP_S (taken)

    def admit(self, stamp_s: float) -> bool:
        """True when a frame stamped ``stamp_s`` is news; the caller calls :meth:`took` once it
        is published (a frame it could not use leaves the newest where it was)."""
        last = self.last_s
        if last is None or stamp_s > last:
            return True
        if stamp_s < last - CLOCK_JUMP_S:
            self.clock_jumps += 1
            return True
        self.stale += 1
        return False

    def took(self, stamp_s: float) -> None:
        self.last_s = stamp_s
