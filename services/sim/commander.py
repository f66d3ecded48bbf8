"""Who commands the robot: the one source whose ``cmd_vel`` the robot obeys.

A controller declares the liveliness token ``commander/<its zenoh session id>`` and stamps every
Twist with that id (:class:`services.common.bus.Commander`). The robot obeys the OLDEST live
commander token (the controller that was there first) and rejects every Twist from anyone else
(another id, or none): two sources are never mixed. When that controller goes away, the next
oldest live token (if any) takes over; with no commander at all every command is rejected and the
sim's watchdog makes the robot hover. A real robot's driver does the same with the same keys.
Pure logic; the bus part is a liveliness subscriber that calls :meth:`CommanderLock.on_token`.
"""

from __future__ import annotations

import logging
import threading

from schemas import Twist

log = logging.getLogger("ibvs.sim")


class CommanderLock:
    def __init__(self) -> None:
        self._live: list[str] = []  # ids in the order their tokens appeared
        self._lock = threading.Lock()

    def on_token(self, key: str, alive: bool) -> None:
        """A ``commander/<id>`` token appeared (``alive``) or went away (zenoh's thread: quick)."""
        cid = key.rsplit("/", 1)[-1]
        with self._lock:
            before = self._live[0] if self._live else None
            if alive and cid not in self._live:
                self._live.append(cid)
            elif not alive and cid in self._live:
                self._live.remove(cid)
            after = self._live[0] if self._live else None
            others = len(self._live) - 1
        if after != before:
            log.info("commander: %s%s", after or "none (every cmd_vel is rejected)",
                     f" ({others} other commander token(s) ignored)" if others > 0 else "")
        elif alive and after != cid:
            log.warning("a second commander %s appeared: ignored, the robot obeys %s", cid, after)

    @property
    def current(self) -> str | None:
        with self._lock:
            return self._live[0] if self._live else None

    def allows(self, cmd: Twist) -> bool:
        c = self.current
        return c is not None and cmd.commander == c
