"""Who commands the robot: the one source whose ``cmd_vel`` the robot obeys.

A controller declares the liveliness token ``commander/<id>`` and stamps every Twist with that id
(:class:`services.common.bus.Commander`); an id starts with the controller's start time, so ids
sort by age. The robot obeys the live commander with the SMALLEST id (the controller that started
first: the order every party can compute, unlike the order in which tokens reach each of them)
and rejects every Twist from anyone else (another id, or none): two sources are never mixed. When
that controller goes away, the next smallest live token (if any) takes over; with no commander at
all every command is rejected and the sim's watchdog makes the robot hover. A controller that
sees a smaller id than its own steps down. A real robot's driver does the same with the same keys.
Pure logic; the bus part is a liveliness subscriber that calls :meth:`CommanderLock.on_token`.
"""

from __future__ import annotations

import logging
import threading

from schemas import Twist

log = logging.getLogger("ibvs.sim")


class CommanderLock:
    def __init__(self) -> None:
        self._live: set[str] = set()  # live commander ids
        self._lock = threading.Lock()

    def on_token(self, key: str, alive: bool) -> None:
        """A ``commander/<id>`` token appeared (``alive``) or went away (zenoh's thread: quick)."""
        cid = key.rsplit("/", 1)[-1]
        with self._lock:
            before = min(self._live, default=None)
            if alive:
                self._live.add(cid)
            else:
                self._live.discard(cid)
            after = min(self._live, default=None)
            others = len(self._live) - 1
        if after != before:
            log.info("commander: %s%s", after or "none (every cmd_vel is rejected)",
                     f" ({others} other commander token(s) ignored)" if others > 0 else "")
        elif alive and after != cid:
            log.warning("a second commander %s appeared: ignored, the robot obeys %s", cid, after)

    @property
    def current(self) -> str | None:
        with self._lock:
            return min(self._live, default=None)

    def allows(self, cmd: Twist) -> bool:
        c = self.current
        return c is not None and cmd.commander == c
