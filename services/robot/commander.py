"""Who commands the vehicle: the one source whose ``cmd_vel`` a vehicle obeys.

Both sides of one small protocol (docs/protocol.md, "Who commands the robot"):

- the controller (:class:`Commander`) declares the liveliness token ``commander/<id>`` and stamps
  every Twist with that id (:attr:`schemas.Twist.commander`); an id starts with the controller's
  start time (:func:`commander_id`), so ids sort by age;
- the vehicle (:class:`CommanderLock`, used by :class:`services.robot.contract.VehicleContract`)
  obeys the live commander with the SMALLEST id (the controller that started first: an order every
  party can compute, unlike the order in which tokens reach each of them) and rejects every Twist
  from anyone else (another id, or none): two sources are never mixed. When that controller goes
  away the next smallest live token (if any) takes over; with no commander at all every command is
  rejected and the vehicle's watchdog stops it. A controller that sees a smaller id steps down.

Pure logic apart from the token; the vehicle's bus part is a liveliness subscriber that calls
:meth:`CommanderLock.on_token`.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import TypeVar

import zenoh

from schemas import Keys, Twist

log = logging.getLogger("ibvs.robot")

T = TypeVar("T", bound=Twist)


def commander_id(started_ns: int, zid: str) -> str:
    """``<start, ns since the epoch, 20 digits>-<zenoh session id>``: ids sort by start time (then
    session), so the vehicle and every controller agree which one is the earliest."""
    return f"{started_ns:020d}-{zid}"


class Commander:
    """This session as the vehicle's commander: declares ``commander/<id>`` and stamps Twists."""

    def __init__(self, session: zenoh.Session, keys: Keys, started_ns: int | None = None) -> None:
        self.id = commander_id(time.time_ns() if started_ns is None else started_ns, str(session.zid()))
        self.key = keys.commander(self.id)
        self._token = session.liveliness().declare_token(self.key)  # kept: undeclared when collected

    def stamp(self, twist: T) -> T:
        """``twist`` carrying this commander's id."""
        return twist.model_copy(update={"commander": self.id})

    def undeclare(self) -> None:
        try:
            self._token.undeclare()
        except Exception:
            pass


class CommanderLock:
    """The vehicle's side: which live commander it obeys (the smallest id)."""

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
