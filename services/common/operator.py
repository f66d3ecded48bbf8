"""The operator's verbs on one robot, for every front end (``ibvs task``/``reset``/``params``,
``ibvs view``, ``ibvs foxglove``): build a goal, send and follow it, cancel, reset the
simulator, get and set the controller's parameters.

Units: DEGREES at the human edge (every argument named ``*_deg``: a goal's yaw about the optical
axis, a reset's yaw about world z), RADIANS on the wire (:mod:`schemas`); metres everywhere.
A goal is the desired pose of the tag in the camera optical frame {C} (ViSP's cdMo): ``depth``
along the optical axis, ``x`` image right, ``y`` image down, ``yaw_deg`` about the optical axis.

Building never touches the bus (pure, for the tests); :class:`Operator` wraps one zenoh session.
Bad input raises :class:`OperatorInputError` naming the argument, before anything is sent.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from typing import Any

import zenoh
from pydantic import ValidationError

from schemas import (
    TAG_FAMILIES,
    CancelResponse,
    Goal,
    ParamsRequest,
    ParamsResponse,
    Pose,
    Quaternion,
    ResetRequest,
    ResetResponse,
    ServoStatus,
    Vector3,
    clip,
    tag_id_range,
)
from schemas.keys import Keys
from services.common.bus import call
from services.common.protocol import ActionClient, GoalEvent

DEFAULT_FEATURES = "moments"


class OperatorInputError(ValueError):
    """A goal or reset argument was refused: ``arg`` names it (``"family"``, ``"tag_id"``, or
    the wire field's dotted path), ``text`` says why; ``str(err)`` is ``"goal: <arg>: <text>"``."""

    def __init__(self, arg: str, text: str, what: str = "goal") -> None:
        super().__init__(f"{what}: {arg}: {text}")
        self.arg, self.text = arg, text


def yaw_quaternion(yaw_rad: float) -> Quaternion:
    """Rotation by ``yaw_rad`` about the optical axis z (the goal's orientation)."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw_rad / 2), w=math.cos(yaw_rad / 2))


def goal_pose(depth: float, x: float = 0.0, y: float = 0.0, yaw_deg: float = 0.0) -> Pose:
    """cdMo from the operator's numbers: the tag at (x, y, depth) m in {C}, turned ``yaw_deg``."""
    return Pose(position=Vector3(x=x, y=y, z=depth), orientation=yaw_quaternion(math.radians(yaw_deg)))


def check_tag(tag_id: int, family: str) -> None:
    """The family is known and has ``tag_id``; :class:`OperatorInputError` otherwise."""
    if family not in TAG_FAMILIES:
        raise OperatorInputError("family", f"unknown tag family {clip(family, 40)!r} "
                                           f"(known: {', '.join(TAG_FAMILIES)})")
    lo, hi = tag_id_range(family)
    if not lo <= tag_id <= hi:
        raise OperatorInputError("tag_id", f"the {family} family has ids {lo}-{hi}")


def build_goal(tag_id: int, *, depth: float = 1.0, x: float = 0.0, y: float = 0.0, yaw_deg: float = 0.0,
               family: str = "36h11", features: str = DEFAULT_FEATURES, pose: Pose | None = None,
               tag_size: float | None = None, timeout_s: float | None = None,
               tolerance_translation: float | None = None,
               tolerance_rotation: float | None = None, hold: bool = False) -> Goal:
    """The :class:`schemas.Goal` for hovering over ``tag_id`` at (x, y, depth) m turned
    ``yaw_deg`` (or at ``pose``, which overrides them), servoing on the feature set ``features``
    (the controller checks that it knows the set and that its law can drive it). Tolerances:
    m and rad (the wire's, as the controller's parameters). ``hold``: station keeping after
    SUCCEEDED (docs/protocol.md)."""
    check_tag(tag_id, family)
    try:
        return Goal(tag_id=tag_id, tag_family=family, pose=pose or goal_pose(depth, x, y, yaw_deg),
                    tag_size=tag_size, timeout_s=timeout_s, tolerance_translation=tolerance_translation,
                    tolerance_rotation=tolerance_rotation, features=features, hold=hold)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise OperatorInputError(".".join(map(str, e["loc"])), e["msg"]) from None


def reset_request(x: float, y: float, z: float, yaw_deg: float = 0.0, *,
                  paused: bool = False) -> ResetRequest:
    """``sim/reset`` to the body pose (x, y, z) m in the world, turned ``yaw_deg`` about world z."""
    try:
        return ResetRequest(x=x, y=y, z=z, yaw=math.radians(yaw_deg), paused=paused)
    except ValidationError as exc:
        e = exc.errors()[0]
        raise OperatorInputError(".".join(map(str, e["loc"])), e["msg"], "reset") from None


def depth_range(params: Mapping[str, object]) -> tuple[float, float] | None:
    """[min_depth, max_depth] (m) from the controller's parameters, when it has them."""
    lo, hi = params.get("min_depth"), params.get("max_depth")
    if isinstance(lo, int | float) and isinstance(hi, int | float) and not isinstance(lo, bool):
        return float(lo), float(hi)
    return None


class Operator:
    """The verbs on one robot's namespace over an open session. Queries raise
    :class:`~services.common.bus.CallError` (``no_server`` when nothing answered); the goal
    stream yields :class:`~services.common.protocol.GoalEvent` s (see :class:`ActionClient`)."""

    def __init__(self, session: zenoh.Session, keys: Keys, requester: str = "") -> None:
        self.session = session
        self.keys = keys
        self.requester = requester  # who sets parameters (the controller logs it)
        self.client = ActionClient(session, keys)

    def send(self, goal: Goal, *, server_timeout: float = 10.0,
             wall_timeout: float | None = None) -> Iterator[GoalEvent]:
        """Send ``goal`` and follow it to its end (accepted, feedback..., a terminal event)."""
        return self.client.send(goal, server_timeout=server_timeout, wall_timeout=wall_timeout)

    def wait_for_server(self, timeout: float) -> bool:
        return self.client.wait_for_server(timeout)

    def cancel(self, goal_id: str | None = None, timeout: float = 5.0) -> CancelResponse:
        """Cancel ``goal_id`` (default: the active goal)."""
        return self.client.cancel(goal_id, timeout=timeout)

    def status(self, goal_id: str | None = None, timeout: float = 5.0) -> ServoStatus:
        return self.client.status(goal_id=goal_id, timeout=timeout)

    def reset(self, request: ResetRequest, timeout: float = 12.0) -> ResetResponse:
        """``sim/reset`` (build ``request`` with :func:`reset_request`: yaw in degrees there)."""
        return call(self.session, self.keys.sim_reset, request, ResetResponse, timeout=timeout)

    def params(self, timeout: float = 5.0) -> ParamsResponse:
        """The controller's parameters (values and descriptors)."""
        return call(self.session, self.keys.servo_params, ParamsRequest(), ParamsResponse, timeout=timeout)

    def set_params(self, changes: Mapping[str, Any], timeout: float = 5.0) -> ParamsResponse:
        """Set ``changes`` (all or none: the controller validates the whole set; a refusal is
        ``ok=False`` with the reason and the unchanged values)."""
        return call(self.session, self.keys.servo_params,
                    ParamsRequest(set=dict(changes), requester=self.requester), ParamsResponse,
                    timeout=timeout)

    def request_params(self, request: ParamsRequest, timeout: float = 5.0) -> ParamsResponse:
        """Any ``servo/params`` request (get of some names, set, ...), as built by the caller."""
        return call(self.session, self.keys.servo_params, request, ParamsResponse, timeout=timeout)
