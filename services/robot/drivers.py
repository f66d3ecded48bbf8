"""The robots ``ibvs up --driver NAME`` can start: one :class:`Driver` each, one registration.

A driver says which processes make the robot (the sim: one process, both roles; a camera on a
desk: a camera driver and no vehicle; an autopilot: a camera driver and a vehicle driver) and which
liveliness token says each is ready. The stack (``services/task_cli/stack.py``) starts them before
the detector and the controller; nothing else in the stack knows what a driver is.

A new robot is one module with its ``ibvs`` sub-command(s) plus a :func:`register` call here, or,
from another package, an entry point in the group ``aerial_ibvs.drivers`` naming a :class:`Driver`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from schemas import ROBOT
from services.common.registry import Registry

log = logging.getLogger("ibvs.robot")

@dataclass(frozen=True)
class Launch:
    """What a driver's children are started from (the stack's configuration, as far as a robot cares)."""

    robot: str  # namespace
    mode: str = "realtime"  # "realtime" | "lockstep" (lockstep only where the driver provides it)
    world: Path | None = None
    start: str | None = None  # "X,Y,Z,YAW_DEG"
    args: Sequence[str] = ()  # the user's extra arguments for the driver (`ibvs up -- ARGS`)


@dataclass(frozen=True)
class Child:
    """One process of a robot: ``argv`` is an ``ibvs`` command line; ``token`` the service whose
    liveliness token ``alive/<token>`` says it is ready (``robot``, ``camera`` or ``vehicle``)."""

    name: str
    argv: list[str]
    token: str


@dataclass(frozen=True)
class Driver:
    name: str
    summary: str
    children: Callable[[Launch], list[Child]]
    roles: tuple[str, ...] = ("camera", "vehicle")  # the roles its children fill
    modes: tuple[str, ...] = ("realtime",)  # clocks it can run
    extra: dict[str, str] = field(default_factory=dict)  # notes for `ibvs up --help`


def _sim_children(launch: Launch) -> list[Child]:
    argv = ["sim", "--mode", launch.mode]
    if launch.world is not None:
        argv += ["--world", str(launch.world)]
    if launch.start:
        argv += ["--start", launch.start]
    return [Child("sim", argv + list(launch.args), ROBOT)]


_MAVLINK_PORTS: dict[str, int] = {}  # robot namespace -> its loopback UDP port (one per stack process)


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sim_mavlink_children(launch: Launch) -> list[Child]:
    """The sim as the camera with a stand-in PX4 (docs/mavlink.md), and the MAVLink driver as the
    vehicle, on a loopback UDP port of their own (kept per namespace: a restart finds the same)."""
    port = _MAVLINK_PORTS.setdefault(launch.robot, _free_udp_port())
    sim = _sim_children(Launch(launch.robot, launch.mode, launch.world, launch.start, ()))[0]
    return [Child("sim", sim.argv + ["--mavlink", f"udpout://127.0.0.1:{port}", *launch.args], "camera"),
            Child("vehicle", ["vehicle", "mavlink", "--connect", f"udpin://127.0.0.1:{port}",
                              "--system-id", "1"], "vehicle")]


_REGISTRY = Registry("drivers", {}, "robot driver")  # built-ins below; plug-ins by entry point


def register(driver: Driver) -> Driver:
    """Add (or replace) a driver; returns it (usable as a module-level statement)."""
    return _REGISTRY.register(driver.name, driver)


register(Driver("sim", "the MuJoCo simulator: camera and vehicle in one process (ground truth, reset, "
                "lockstep)", _sim_children, modes=("realtime", "lockstep")))
register(Driver("sim-mavlink", "the simulator as a PX4 vehicle over MAVLink: the sim (camera, stand-in "
                "autopilot) and `ibvs vehicle mavlink` (vehicle); realtime; arm and offboard by "
                "`ibvs vehicle arm|offboard`", _sim_mavlink_children))


def _ros2_children(launch: Launch) -> list[Child]:  # issue 22: services/ros2/robot.py, docs/ros2.md
    return [Child("ros2-robot", ["ros2-robot", *launch.args], ROBOT)]


register(Driver("ros2", "a ROS 2 drone: sensor_msgs Image + CameraInfo + Imu in, cmd_vel out as "
                "TwistStamped/Twist (runs under .venv-ros2: make ros2)", _ros2_children))


def _camera_children(launch: Launch) -> list[Child]:
    return [Child("camera", ["camera", *launch.args], "camera")]


def _replay_children(launch: Launch) -> list[Child]:
    return [Child("replay", ["replay", *launch.args], "camera")]


register(Driver("camera", "a real camera alone, no vehicle (`ibvs camera`: --source DEVICE|FILE|URL|FOLDER "
                "--calibration FILE)", _camera_children, roles=("camera",)))
register(Driver("replay", "recorded footage as the camera, no vehicle (`ibvs replay RECORDING.mcap`, or "
                "VIDEO --calibration FILE)", _replay_children, roles=("camera",)))

def drivers() -> dict[str, Driver]:
    """Every known driver that loads (a broken or mistyped plug-in is logged and left out)."""
    return {n: d for n, d in _REGISTRY.load_all().items() if _is_driver(n, d)}


def _is_driver(name: str, obj: object) -> bool:
    if isinstance(obj, Driver):
        return True
    log.warning("driver plug-in %r is not a services.robot.drivers.Driver: %r", name, obj)
    return False


def get(name: str) -> Driver:
    try:
        drv = _REGISTRY.get(name)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
    if not _is_driver(name, drv):
        raise ValueError(f"robot driver {name!r} is not a services.robot.drivers.Driver")
    return drv
