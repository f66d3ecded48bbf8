"""One measured flight on a running stack: reset, send a goal, follow it, score it on ground truth.

Used by ``ibvs demo``, the flight tests and ``bench/flight.py``. Scoring uses the simulator's
``state`` (ground truth), which no service steers by; it is read here only to measure.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

from schemas import (
    Feedback,
    Goal,
    Pose,
    Quaternion,
    ResetRequest,
    ResetResponse,
    ResumeRequest,
    State,
    WorldInfo,
    WorldRequest,
)
from services.common.bus import Node
from services.common.protocol import ActionClient, GoalEvent
from services.task_cli import metrics


@dataclass(frozen=True)
class Scenario:
    """Start pose of the body in the world and the goal (tag id + cdMo)."""

    name: str
    start: tuple[float, float, float, float]  # x, y, z (m), yaw (deg)
    tag_id: int = 0
    depth: float = 1.0
    x: float = 0.0
    y: float = 0.0
    yaw_deg: float = 0.0

    def goal(self, **overrides: object) -> Goal:
        h = math.radians(self.yaw_deg) / 2
        pose = Pose(position={"x": self.x, "y": self.y, "z": self.depth},  # type: ignore[arg-type]
                    orientation=Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)))
        return Goal(tag_id=self.tag_id, pose=pose, **overrides)  # type: ignore[arg-type]


# The thesis' chapter-6 cases: camera 1 m above tag 0, yaw 0.
THESIS_SCENARIOS = {
    "large": Scenario("large", (-0.9, -0.5, 2.0, 18.0)),
    "small": Scenario("small", (-0.2, 0.2, 1.4, 10.0)),
}


@dataclass
class FlightReport:
    scenario: str
    status: str
    message: str = ""
    duration_s: float = 0.0  # sim s from acceptance to the result
    iterations: int = 0
    settling_time_s: float | None = None  # ground truth within 1 cm and 0.5 deg for good
    final_position_error_mm: float | None = None  # at the result
    final_yaw_error_deg: float | None = None
    final_angle_error_deg: float | None = None
    max_tilt_deg: float = 0.0
    max_speed_m_s: float = 0.0
    overshoot_m: float = 0.0
    wall_s: float = 0.0
    feedback_count: int = 0
    reset_stamp: float = 0.0  # sim time of the episode's start
    realtime_factor: float | None = None  # sim seconds flown per wall second (lockstep: pipeline speed)
    errors: list[metrics.PoseError] = field(default_factory=list, repr=False)
    states: list[State] = field(default_factory=list, repr=False)  # ground truth since the reset

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("errors")
        d.pop("states")
        return d


def _tilt_deg(q: Quaternion) -> float:
    r, p, _ = metrics.rpy_deg(q)
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(math.radians(r)) * math.cos(math.radians(p))))))


def fly(node: Node, scenario: Scenario, *, goal: Goal | None = None, hold_s: float = 1.0,
        wall_timeout: float | None = None, server_timeout: float = 30.0,
        on_event: Callable[[GoalEvent], None] | None = None,
        during: Callable[[float], None] | None = None) -> FlightReport:
    """Reset to ``scenario.start``, send its goal, wait for the result plus ``hold_s`` sim
    seconds, and score the flight. ``during(t_since_accept_s)`` is called on every feedback
    (fault injection in tests)."""
    assert node.session is not None
    keys = node.keys
    goal = goal or scenario.goal()
    t_wall0 = time.monotonic()
    world = node.call(keys.sim_world, WorldRequest(), WorldInfo, timeout=10)
    tag = next((t for t in world.tags if t.id == goal.tag_id), None)
    x, y, z, yaw_deg = scenario.start
    # Lockstep: hold the clock after the reset until the goal is accepted, so that the flight is
    # the same bit for bit (the goal meets the same frame). Realtime sims refuse a paused reset.
    r = node.call(keys.sim_reset, ResetRequest(x=x, y=y, z=z, yaw=math.radians(yaw_deg), paused=True),
                  ResetResponse, timeout=30)
    paused = r.ok
    if not r.ok and "lockstep" in r.message:
        r = node.call(keys.sim_reset, ResetRequest(x=x, y=y, z=z, yaw=math.radians(yaw_deg)), ResetResponse,
                      timeout=30)
    if not r.ok:
        raise RuntimeError(f"reset refused: {r.message}")
    states: list[State] = []
    lock = threading.Lock()
    got_state = threading.Condition(lock)

    def on_state(st: State) -> None:
        if st.header.stamp >= r.stamp:
            with got_state:
                states.append(st)
                got_state.notify_all()

    sub = node.subscriber(keys.state, State, on_message=on_state)
    client = ActionClient(node.session, keys)
    t_accept: float | None = None
    accept_stamp = 0.0
    result = None
    last_event: GoalEvent | None = None
    feedbacks: list[Feedback] = []
    try:
        stream = client.send(goal, server_timeout=server_timeout, wall_timeout=wall_timeout)
        for ev in stream:
            last_event = ev
            if on_event is not None:
                on_event(ev)
            if ev.kind == "accepted" and ev.accepted is not None:
                accept_stamp = ev.accepted.stamp  # the controller's clock for duration_s
                t_accept = max(accept_stamp, r.stamp)  # the flight starts at the reset at the earliest
                if paused:
                    paused = False
                    rr = node.call(keys.sim_resume, ResumeRequest(), ResetResponse, timeout=30)
                    if not rr.ok:
                        raise RuntimeError(f"resume refused: {rr.message}")
            elif ev.kind == "feedback" and ev.feedback is not None:
                feedbacks.append(ev.feedback)
                if during is not None and t_accept is not None:
                    during(ev.feedback.stamp - t_accept)
            elif ev.kind == "result":
                result = ev.result
        if result is not None and t_accept is not None:
            t_end = accept_stamp + result.duration_s
            deadline = time.monotonic() + max(10.0, 10 * hold_s)
            with got_state:
                got_state.wait_for(lambda: bool(states) and states[-1].header.stamp >= t_end + hold_s,
                                   timeout=max(0.0, deadline - time.monotonic()))
    finally:
        sub.undeclare()
        if paused:  # rejected or lost before acceptance: do not leave the sim frozen
            node.call(keys.sim_resume, ResumeRequest(), ResetResponse, timeout=30)
    rep = FlightReport(scenario=scenario.name, status=result.status if result else
                       (last_event.kind.upper() if last_event else "NO_REPLY"),
                       message=result.message if result else (last_event.text if last_event else ""),
                       wall_s=time.monotonic() - t_wall0, feedback_count=len(feedbacks),
                       reset_stamp=r.stamp)
    with lock:
        rep.states = list(states)
    if len(rep.states) > 1 and rep.wall_s > 0:
        rep.realtime_factor = (rep.states[-1].header.stamp - rep.states[0].header.stamp) / rep.wall_s
    if result is not None:
        rep.duration_s, rep.iterations = result.duration_s, result.iterations
    if tag is None or t_accept is None:
        return rep
    desired = metrics.desired_camera_pose_world(tag, goal.pose)
    with lock:
        flown = [s for s in states if s.header.stamp >= t_accept]
    errors = [metrics.camera_error(s, desired) for s in flown]
    rep.errors = errors
    if not errors:
        return rep
    rep.settling_time_s = metrics.settling_time(errors, t_accept)
    t_end = accept_stamp + rep.duration_s
    at_end = min(errors, key=lambda e: abs(e.stamp - t_end))
    rep.final_position_error_mm = at_end.position_m * 1000.0
    rep.final_yaw_error_deg = abs(at_end.yaw_deg)
    rep.final_angle_error_deg = at_end.angle_deg
    rep.max_tilt_deg = max(_tilt_deg(s.body.orientation) for s in flown)
    rep.max_speed_m_s = max(math.sqrt(sum(v * v for v in s.linear_velocity.as_list())) for s in flown)
    rep.overshoot_m = metrics.overshoot_m(errors, t_accept, errors[0].offset_world)
    return rep


def record_path_for(plot: Path | None) -> Path | None:
    return plot.with_suffix(".mcap") if plot is not None else None
