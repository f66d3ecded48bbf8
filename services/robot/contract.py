"""The robot contract (docs/robot.md): what every camera and vehicle does on the bus, written once.

A robot is a **camera** (publishes ``camera/image``, publishes ``camera/info`` periodically and
serves it) and a **vehicle** (publishes ``imu`` and ``robot/info``, serves ``robot/info``, obeys
``cmd_vel`` from one commander only, caps commands at its :class:`~schemas.RobotInfo` ceiling and
stops on its own watchdog). The sim is one implementation (both roles in one process, token
``alive/robot``); a camera driver and an autopilot driver are two (``alive/camera``,
``alive/vehicle``). Everything here is shared by all of them:

- :func:`check_command`: the ceiling check (a command beyond ``RobotInfo`` never reaches the
  actuators);
- :class:`CommandWatchdog`: "no valid command for ``watchdog_s`` -> stop", in the robot's own clock
  (sim time in the simulator, so a lockstep flight stays bit-reproducible; CLOCK_MONOTONIC in a
  driver);
- :class:`VehicleContract`: the commander lock (the lease it grants on ``command/lease``, MACs and
  nonces checked), ``cmd_vel`` in, ``robot/info`` out and served, counters on ``diag``;
- :class:`CameraContract`: ``camera/image`` out, ``camera/info`` out every ``info_period_s`` and
  served to late joiners.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable

from schemas import CameraInfo, CameraInfoRequest, Image, LeaseRequest, RobotInfo, RobotInfoRequest, Twist
from services.common.bus import Node, RateLimitedLog
from services.robot.commander import CommanderLock

log = logging.getLogger("ibvs.robot")


def check_command(cmd: Twist, info: RobotInfo) -> str | None:
    """Why a (decoded, hence finite) command is beyond the vehicle's ceiling, or None."""
    v = cmd.linear
    speed = math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)
    if speed > info.max_speed:
        return f"linear speed {speed:.3g} m/s exceeds {info.max_speed} m/s"
    if abs(cmd.angular.z) > info.max_yaw_rate:
        return f"yaw rate {cmd.angular.z:.3g} rad/s exceeds {info.max_yaw_rate} rad/s"
    return None


class CommandWatchdog:
    """"No valid command for ``timeout_s`` -> stop", on whatever clock the caller passes (s).

    :meth:`feed` at every accepted command, :meth:`expired` before acting on the last one. The
    comparison is the simulator's historical one (``t - last > timeout + 1e-9``), so moving the sim
    onto this class changed no flight by a bit."""

    def __init__(self, timeout_s: float, t0: float = 0.0) -> None:
        if not timeout_s > 0:
            raise ValueError(f"watchdog timeout must be > 0 s, got {timeout_s!r}")
        self.timeout_s = timeout_s
        self.last_t = t0
        self.tripped = False
        self.trips = 0  # transitions into the stopped state

    def reset(self, t: float) -> None:
        """A new episode (or a reconnection): count from ``t``, not stopped."""
        self.last_t, self.tripped = t, False

    def feed(self, t: float) -> bool:
        """An accepted command at ``t``; True when this releases a tripped watchdog."""
        released = self.tripped
        self.last_t, self.tripped = t, False
        return released

    def expired(self, t: float) -> bool:
        """True while the vehicle must stop; the first True after a command counts one trip."""
        if not self.tripped and t - self.last_t > self.timeout_s + 1e-9:
            self.tripped = True
            self.trips += 1
        return self.tripped


def _publish_when_due(pub, msg: Callable[[], object], next_due: float, period_s: float,
                      now: float | None) -> float:
    """Put ``msg()`` when ``next_due`` (monotonic s) has come (built only then: the sim stamps
    each camera/info); returns the next due time."""
    now = time.monotonic() if now is None else now
    if now < next_due:
        return next_due
    pub.put(msg())
    return now + period_s


class VehicleContract:
    """The vehicle's side of the bus: ``cmd_vel`` from the commander only, within the ceiling;
    ``robot/info`` published (at start and every ``info_period_s`` via :meth:`periodic`) and served.

    ``on_command(twist)`` runs on zenoh's thread for every decoded ``cmd_vel`` (quick, no zenoh
    calls): the sim queues them for its loop. Without it, the contract keeps the newest admitted
    command itself and :meth:`command_for` says what to send the actuators now (a driver's
    setpoint loop). Counters (``foreign``, ``rejected``, ``commands``, ``watchdog_trips``) are added
    to the node's ``diag``."""

    def __init__(self, node: Node, info: RobotInfo, *, on_command: Callable[[Twist], None] | None = None,
                 info_period_s: float = 1.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.node, self.info, self.info_period_s, self.clock = node, info, info_period_s, clock
        k = node.keys
        self.lock = CommanderLock()
        self.watchdog = CommandWatchdog(info.watchdog_s, clock())
        self.foreign = 0
        self.rejected = 0
        self.commands = 0
        self._latest: Twist | None = None
        self._mutex = threading.Lock()
        self._foreign_log = RateLimitedLog(log, 2.0)
        self._reject_log = RateLimitedLog(log, 2.0)
        self.pub_info = node.publisher(k.robot_info, RobotInfo)
        node.serve(k.robot_info, RobotInfoRequest, lambda _r: self.info)
        # command is granted here (services/robot/commander.py): the lease, a takeover (its own
        # key, for the access list), and the holder's token going away releases it
        node.serve(k.command_lease, LeaseRequest, self.lock.on_lease)
        node.serve(k.command_takeover, LeaseRequest, self.lock.on_takeover)
        node.liveliness_subscriber(k.commander(), self.lock.on_token)
        self.sub_cmd = node.subscriber(k.cmd_vel, Twist, on_message=on_command or self._keep)
        self._next_info = 0.0
        counters = getattr(node, "counters", None)
        if isinstance(counters, dict):
            for name in ("foreign", "rejected", "commands"):
                counters.setdefault(name, lambda n=name: getattr(self, n))
            counters.setdefault("watchdog_trips", lambda: self.watchdog.trips)
            for name in ("grants", "takeovers", "refusals", "bad_mac", "replays"):
                counters.setdefault(f"lease_{name}", lambda n=name: getattr(self.lock, n))

    # -- admission (any thread) -------------------------------------------------------------------
    def from_commander(self, cmd: Twist) -> bool:
        """True when ``cmd`` comes from the commander this vehicle obeys; else counted and logged."""
        why = self.lock.why_not(cmd)
        if why is None:
            return True
        self.foreign += 1
        self._foreign_log.warning("cmd_vel seq %d from %r rejected: %s (%d rejected)", cmd.header.seq,
                                  cmd.commander or "an unidentified sender", why, self.foreign)
        return False

    def within_ceiling(self, cmd: Twist) -> bool:
        """True when ``cmd`` is within ``robot/info``'s limits; else counted and logged."""
        why = check_command(cmd, self.info)
        if why is None:
            return True
        self.rejected += 1
        self._reject_log.warning("cmd_vel seq %d rejected: %s", cmd.header.seq, why)
        return False

    def admit(self, cmd: Twist) -> bool:
        """Commander and ceiling both."""
        return self.from_commander(cmd) and self.within_ceiling(cmd)

    def _keep(self, cmd: Twist) -> None:  # zenoh's thread
        if not self.admit(cmd):
            return
        with self._mutex:
            self._latest = cmd
            self.commands += 1
            if self.watchdog.feed(self.clock()):
                log.info("command received: watchdog released")

    def command_for(self, now: float | None = None) -> Twist | None:
        """The newest admitted command while it is fresh; None when the watchdog says stop (no
        command ever, or none for ``watchdog_s``): the driver then commands zero velocity (hover),
        never a stale setpoint."""
        now = self.clock() if now is None else now
        with self._mutex:
            if self._latest is None:
                return None
            if self.watchdog.expired(now):
                self._latest = None  # never resumed: only a new command moves the vehicle again
                log.warning("watchdog: no valid cmd_vel for %.1f s: stopping", self.info.watchdog_s)
                return None
            return self._latest

    # -- robot/info ---------------------------------------------------------------------------------
    def set_info(self, info: RobotInfo) -> None:
        """New limits (e.g. read from the autopilot): served and published at once."""
        self.info = info
        self.watchdog.timeout_s = info.watchdog_s
        self.pub_info.put(info)

    def periodic(self, now: float | None = None) -> None:
        """Publish ``robot/info`` when its period is due (call from the driver's loop)."""
        self._next_info = _publish_when_due(self.pub_info, lambda: self.info, self._next_info,
                                            self.info_period_s, now)


class CameraContract:
    """The camera's side of the bus: ``camera/image`` out; ``camera/info`` out at start, every
    ``info_period_s`` (:meth:`periodic`) and on request.

    ``reliable``: BLOCK instead of DROP for images (lockstep, where a lost frame would stall the
    loop); a live camera drops (the newest frame matters)."""

    def __init__(self, node: Node, info: CameraInfo | Callable[[], CameraInfo], *, reliable: bool = False,
                 info_period_s: float = 1.0) -> None:
        self.node, self.info_period_s = node, info_period_s
        self._info = info
        k = node.keys
        # frames through shared memory when the session has it (services/common/shm.py)
        self.pub_image = node.publisher(k.camera_image, Image, reliable=reliable, shm=True)
        self.pub_info = node.publisher(k.camera_info, CameraInfo)
        node.serve(k.camera_info, CameraInfoRequest, lambda _r: self.info)
        self._next_info = 0.0

    @property
    def info(self) -> CameraInfo:
        """The current intrinsics (``info`` may be a callable: the sim stamps each one)."""
        return self._info() if callable(self._info) else self._info

    def publish(self, image: Image) -> None:
        self.pub_image.put(image)

    def set_info(self, info: CameraInfo) -> None:
        """New intrinsics (a recalibration, a new stream size): published at once."""
        self._info = info
        self.pub_info.put(info)

    def periodic(self, now: float | None = None) -> None:
        """Publish ``camera/info`` when its period is due (call from the driver's loop)."""
        self._next_info = _publish_when_due(self.pub_info, lambda: self.info, self._next_info,
                                            self.info_period_s, now)
