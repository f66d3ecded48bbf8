"""Key expressions of the bus, in one place. Everything lives under ``ibvs/<robot>``."""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_ROBOT = "uav"
_ROBOT_RE = re.compile(r"^[A-Za-z0-9_\-]+$")

# The parts of a stack, by role (docs/robot.md). A robot is a camera (camera/image, camera/info)
# and a vehicle (imu, robot/info; obeys cmd_vel): two processes (a camera driver and an autopilot
# driver) declare alive/camera and alive/vehicle, one process doing both (the sim) alive/robot.
ROBOT = "robot"
ROBOT_ROLES = ("camera", "vehicle")
PIPELINE = ("detector", "controller")
PARTS = (*ROBOT_ROLES, *PIPELINE)  # what a whole stack has, each by one token or another
# Every service name that declares alive/<name> and serves diag/<name>; tools, the view and
# Foxglove add their own tokens (alive/view, alive/foxglove) but serve no diag.
SERVICES = (ROBOT, *ROBOT_ROLES, *PIPELINE)


def role_tokens(part: str) -> tuple[str, ...]:
    """The services whose liveliness token means ``part`` is up: ``('camera', 'robot')`` for a
    robot role, ``(part,)`` for the pipeline's services."""
    if part in ROBOT_ROLES:
        return (part, ROBOT)
    if part in PIPELINE or part == ROBOT:
        return (part,)
    raise ValueError(f"unknown part {part!r}: expected one of {', '.join(PARTS)}")


def parts_alive(alive: set[str] | frozenset[str]) -> dict[str, bool]:
    """``{part: up}`` for every part of :data:`PARTS`, from the set of live service tokens."""
    return {p: any(t in alive for t in role_tokens(p)) for p in PARTS}


@dataclass(frozen=True)
class Keys:
    """``Keys("uav").cmd_vel == "ibvs/uav/cmd_vel"``."""

    robot: str = DEFAULT_ROBOT

    def __post_init__(self) -> None:
        if not _ROBOT_RE.match(self.robot):
            raise ValueError(f"robot name {self.robot!r}: only letters, digits, '_' and '-' allowed")

    @property
    def ns(self) -> str:
        return f"ibvs/{self.robot}"

    def _k(self, suffix: str) -> str:
        return f"{self.ns}/{suffix}"

    # sensors and commands
    camera_image = property(lambda self: self._k("camera/image"))
    camera_info = property(lambda self: self._k("camera/info"))
    imu = property(lambda self: self._k("imu"))
    state = property(lambda self: self._k("state"))
    tags = property(lambda self: self._k("tags"))
    cmd_vel = property(lambda self: self._k("cmd_vel"))
    robot_info = property(lambda self: self._k("robot/info"))  # RobotInfo: the platform's limits
    # command authority, served by the vehicle (docs/protocol.md, "Who commands the robot")
    command_lease = property(lambda self: self._k("command/lease"))  # LeaseRequest -> LeaseGrant
    command_takeover = property(lambda self: self._k("command/takeover"))  # authorised by the ACL
    # an autopilot driver's operator commands (VehicleCommandRequest -> VehicleCommandReply)
    vehicle_command = property(lambda self: self._k("vehicle/command"))
    # action
    servo_goal = property(lambda self: self._k("servo/goal"))
    servo_cancel = property(lambda self: self._k("servo/cancel"))
    servo_status = property(lambda self: self._k("servo/status"))
    servo_feedback = property(lambda self: self._k("servo/feedback"))
    servo_result = property(lambda self: self._k("servo/result"))
    servo_params = property(lambda self: self._k("servo/params"))
    # simulator services
    sim_reset = property(lambda self: self._k("sim/reset"))
    sim_world = property(lambda self: self._k("sim/world"))
    sim_resume = property(lambda self: self._k("sim/resume"))

    def diag(self, service: str) -> str:
        """Diagnostics queryable of a service (``Diagnostics``: counters of every channel)."""
        return self._k(f"diag/{service}")

    def alive(self, service: str) -> str:
        """Liveliness token of a service or role (``alive/robot``, ``alive/camera``, ``alive/detector``)."""
        return self._k(f"alive/{service}")

    def commander(self, commander_id: str = "*") -> str:
        """Liveliness token of a commander (``commander/<id>``): says who holds or asks for the
        vehicle's lease (``ibvs keys``); its going away releases the lease at once. It grants
        nothing: command is granted by ``command/lease``."""
        return self._k(f"commander/{commander_id}")

    @property
    def all(self) -> str:
        """Wildcard for everything of this robot (recorders)."""
        return self._k("**")


def topic_models() -> dict[str, type]:
    """Published (pub/sub) key suffix -> message model, for recorders and tools.

    Queried keys (``servo/goal``, ``servo/cancel``, ``servo/params``, ``sim/reset``, ...) are not
    here: they carry request/reply pairs, not a stream."""
    from schemas import messages as m

    return {
        "camera/image": m.Image,
        "camera/info": m.CameraInfo,
        "imu": m.Imu,
        "state": m.State,
        "tags": m.TagDetections,
        "cmd_vel": m.Twist,
        "servo/feedback": m.Feedback,
        "servo/result": m.Result,
        "robot/info": m.RobotInfo,
        # written by `ibvs record` itself from queries, so that a recording is self-contained
        "servo/status": m.ServoStatus,
        "sim/world": m.WorldInfo,
    }
