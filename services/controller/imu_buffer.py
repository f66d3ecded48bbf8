"""A short, thread-safe buffer of IMU samples, looked up by a camera frame's stamp."""

from __future__ import annotations

import collections
import threading

from schemas import Imu


class ImuBuffer:
    """The sim publishes one IMU sample at every camera frame's exact stamp (plus more in
    between); :meth:`at` finds the sample nearest to a stamp, optionally waiting a little (wall
    time) for the exact one when the newest sample is older than the frame."""

    def __init__(self, maxlen: int = 512) -> None:
        self._buf: collections.deque[Imu] = collections.deque(maxlen=maxlen)
        self._cv = threading.Condition()

    def add(self, imu: Imu) -> None:
        with self._cv:
            if self._buf and imu.header.stamp < self._buf[-1].header.stamp:
                self._buf.clear()  # the sim clock went back (reset): start over
            self._buf.append(imu)
            self._cv.notify_all()

    def __len__(self) -> int:
        return len(self._buf)

    def _nearest(self, stamp: float, max_age: float) -> Imu | None:
        best, best_d = None, max_age
        for imu in reversed(self._buf):
            d = abs(imu.header.stamp - stamp)
            if d <= best_d:
                best, best_d = imu, d
                if d == 0.0:
                    break
            elif imu.header.stamp < stamp - max_age:
                break
        return best

    def at(self, stamp: float, max_age: float = 0.05, wait_s: float = 0.0) -> Imu | None:
        """The sample nearest to ``stamp`` within ``max_age`` (sim s), or None. With ``wait_s``
        > 0 and no sample at or after ``stamp`` yet, waits up to that long (wall) for one."""
        with self._cv:
            if wait_s > 0.0 and self._buf:
                self._cv.wait_for(lambda: self._buf[-1].header.stamp >= stamp - 1e-9 if self._buf
                                  else False, wait_s)
            return self._nearest(stamp, max_age)
