"""An action on zenoh (goal / feedback / result, ROS's action model), and the one this project
serves: ``servo``, the thesis' ``AprilTagIBVS.action``. The server half is
:mod:`services.common.action_server`, the client half :mod:`services.common.action_client`;
both are generic over an :class:`ActionType` (like rclpy's ``ActionServer(node, ActionType,
name)``): another action is a new schema and a new :class:`ActionType`, not a new protocol.

Wire (keys relative to ``ibvs/<robot>``; ``servo`` is the action's name, :attr:`ActionType.name`):

- ``servo/goal``: the client sends a :class:`Goal` as a ``get`` (consolidation NONE). The server
  replies, in order, with :class:`GoalReply` messages: ``accepted`` (or ONE error reply carrying
  :class:`ErrorReply` with the rejection reason, then the end), ``feedback`` replies while the goal
  runs (rate-limited), exactly one ``result`` as the last reply; then the query is finished.
- A stream that ends without a result, or the server's liveliness token (``alive/controller``)
  going away while the client's own link to the router is up, means the server was lost: reported
  at once. A BUS OUTAGE (the client's link to the router dropped: router restart) is ridden out
  for the goal's stale timeout (``GoalAccepted.stale_timeout_s``, the time the server itself keeps
  the goal without input): the client follows the goal on ``servo/feedback`` / ``servo/result``,
  re-attaches to it by id through ``servo/status`` once the bus is back, and reports the server
  lost only when the outage outlasts that timeout.
- ``servo/cancel`` (:class:`CancelRequest` -> :class:`CancelResponse`) ends the active goal with
  CANCELED. A new goal accepted while one is active preempts it: the old stream ends PREEMPTED.
- Every Feedback and Result is also published on ``servo/feedback`` and ``servo/result``;
  ``servo/status`` (:class:`StatusRequest` -> :class:`ServoStatus`) answers the current status,
  and with ``StatusRequest.goal_id`` the result of that goal after the fact (recent ones kept).
- Every query is answered: a full inbox answers ``busy`` at once (counted in diagnostics).

The server half (:class:`~services.common.action_server.ActionServer`) does no control: the
controller polls it for new goals (``poll()``), validates, then ``accept()``s or ``reject()``s,
sends ``feedback()`` and ends with ``finish()``. Cancel and preemption are completed by the
protocol itself (so they work even when no camera frames arrive); the controller sees
``handle.done`` and stops the robot.
"""
from __future__ import annotations

import uuid
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from pydantic import BaseModel

from schemas import Feedback, Goal, GoalReply, Keys, Result, ServoStatus, StatusRequest

SERVER_SERVICE = "controller"
TERMINAL = ("SUCCEEDED", "ABORTED", "PREEMPTED", "CANCELED", "REJECTED")
MAX_WALL_TIMEOUT_S = 1e6  # s (11.6 days): the longest wait a client accepts (zenoh/threading limits)

G = TypeVar("G", bound=BaseModel)  # the goal
F = TypeVar("F", bound=BaseModel)  # one feedback (has ``goal_id``)
R = TypeVar("R", bound=BaseModel)  # the result (has ``goal_id``, ``status``, ``message``)


def new_goal_id() -> str:
    return uuid.uuid4().hex[:12]


@dataclass(frozen=True)
class ActionType(Generic[G, F, R]):
    """One action's wire: its name (the keys ``<name>/goal|cancel|status|feedback|result``), its
    message types and the two things only the action knows: what its status reply says
    (``status_of(server, request)``) and the figures of a goal the protocol itself ends
    (``end_result(handle, status, message)``: CANCELED or PREEMPTED, when the server gave none).

    ``reply`` is the goal stream's envelope: ``reply(type="accepted"|"feedback"|"result",
    accepted=GoalAccepted, feedback=F, result=R)``. Cancel, status requests and GoalAccepted
    are shared by every action (schemas)."""

    name: str
    goal: type[G]
    feedback: type[F]
    result: type[R]
    reply: type[BaseModel]
    status: type[BaseModel]
    status_of: Callable[[Any, StatusRequest | None], BaseModel]
    end_result: Callable[[Any, str, str], R]

    def key(self, keys: Keys, part: str) -> str:
        """``ibvs/<robot>/<name>/<part>``, e.g. ``key(keys, "goal")``."""
        return keys.ns + f"/{self.name}/{part}"


def _servo_end_result(h: Any, status: str, message: str) -> Result:
    """A servo goal ended by the protocol: the figures of its last feedback (duration, frames,
    errors); the controller gives its own through ``ActionServer.end_result``."""
    fb: Feedback | None = h.last_feedback
    if fb is None:
        return Result(goal_id=h.goal_id, status=status, message=message)  # type: ignore[arg-type]
    rot = next((abs(e) for _n, unit, _s, _ss, e in fb.feature_rows() if unit == "rad"), 0.0)
    return Result(goal_id=h.goal_id, status=status, message=message,  # type: ignore[arg-type]
                  final_error=fb.error_norm, final_error_rotation=rot,
                  duration_s=max(0.0, fb.stamp - h.accepted_stamp), iterations=h.frames)


def _servo_status(server: Any, req: StatusRequest | None) -> ServoStatus:
    """``servo/status``: the active goal and its phase, the last feedback and result, and with
    ``req.goal_id`` that goal's result after the fact."""
    h = server.active
    fb = server.last_feedback
    asked = server.result_of(req.goal_id) if req is not None and req.goal_id else None
    if h is not None:
        mine = fb if fb is not None and fb.goal_id == h.goal_id else None
        return ServoStatus(active=True, goal_id=h.goal_id, goal=h.goal,
                           phase=mine.phase if mine else "ACQUIRING", last_feedback=mine,
                           last_result=server.last_result, goal_result=asked)
    held = getattr(server, "holding", None)
    if held is not None:  # Goal.hold: SUCCEEDED, still servoing at its goal
        return ServoStatus(active=False, goal_id=held.goal_id, goal=held.goal, phase="HOLD",
                           last_feedback=fb, last_result=server.last_result, goal_result=asked)
    return ServoStatus(active=False, phase="IDLE", last_feedback=fb, last_result=server.last_result,
                       goal_result=asked)


SERVO: ActionType[Goal, Feedback, Result] = ActionType(
    "servo", Goal, Feedback, Result, GoalReply, ServoStatus, _servo_status, _servo_end_result)
"""The visual-servoing action (schemas: Goal, Feedback, Result, GoalReply, ServoStatus)."""
