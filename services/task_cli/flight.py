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
    CameraInfo,
    CameraInfoRequest,
    Feedback,
    Goal,
    Quaternion,
    ResetResponse,
    Result,
    ResumeRequest,
    State,
    TagInfo,
    WorldInfo,
    WorldRequest,
)
from services.common import frames
from services.common.bus import Node
from services.common.operator import Operator, build_goal, reset_request
from services.common.protocol import ActionClient, GoalEvent
from services.task_cli import metrics

# Where the robot stays: the at-rest figures are the ground truth this long (sim s) after the
# result. At success the camera may still move (it coasted ~5 mm after a "crossing" success at
# 13-15 mm/s, issue 24); 2 s is several time constants of the sim's velocity loop, and a goal
# with ``hold`` is still servoing then.
REST_S = 2.0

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
        """The operator facade's goal (yaw in degrees), with any Goal field overridden."""
        g = build_goal(self.tag_id, depth=self.depth, x=self.x, y=self.y, yaw_deg=self.yaw_deg)
        return Goal(**{**g.model_dump(), **overrides}) if overrides else g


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
    # where it stays: ground truth REST_S sim s after the result (None: not flown that long)
    rest_position_error_mm: float | None = None
    rest_yaw_error_deg: float | None = None
    rest_angle_error_deg: float | None = None
    speed_at_result_m_s: float | None = None  # body speed at the result (ground truth)
    max_tilt_deg: float = 0.0
    max_speed_m_s: float = 0.0
    overshoot_m: float = 0.0
    wall_s: float = 0.0
    feedback_count: int = 0
    reset_stamp: float = 0.0  # sim time of the episode's start
    result_stamp: float | None = None  # sim time of the result (acceptance + duration_s)
    realtime_factor: float | None = None  # sim seconds flown per wall second (lockstep: pipeline speed)
    features: str = "moments"  # the goal's feature set
    path_length_m: float | None = None  # camera path (ground truth), acceptance to the result
    straight_line_m: float | None = None  # camera distance to its goal at acceptance
    path_ratio: float | None = None  # path_length_m / straight_line_m (1 = straight)
    min_border_margin_px: float | None = None  # closest any tag corner came to the image border
    errors: list[metrics.PoseError] = field(default_factory=list, repr=False)
    states: list[State] = field(default_factory=list, repr=False)  # ground truth since the reset

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("errors")
        d.pop("states")
        return d


def _tilt_deg(q: Quaternion) -> float:
    r, p, _ = frames.rpy_deg(q)
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(math.radians(r)) * math.cos(math.radians(p))))))


@dataclass
class _Episode:
    """What one goal's stream said: the stamps of acceptance, the result, the feedback."""

    t_accept: float | None = None  # sim s, the flight's start (>= the reset)
    accept_stamp: float = 0.0  # the controller's clock for duration_s
    result: Result | None = None
    last_event: GoalEvent | None = None
    feedbacks: list[Feedback] = field(default_factory=list)


class _GroundTruth:
    """The sim's ``state`` since the reset, collected on the subscriber's thread."""

    def __init__(self, node: Node, since: float) -> None:
        self.since = since
        self.states: list[State] = []
        self._cond = threading.Condition(threading.Lock())
        self._sub = node.subscriber(node.keys.state, State, on_message=self._on_state)

    def _on_state(self, st: State) -> None:
        if st.header.stamp >= self.since:
            with self._cond:
                self.states.append(st)
                self._cond.notify_all()

    def wait_until(self, stamp: float, timeout: float) -> None:
        with self._cond:
            self._cond.wait_for(lambda: bool(self.states) and self.states[-1].header.stamp >= stamp,
                                timeout=max(0.0, timeout))

    def snapshot(self) -> list[State]:
        with self._cond:
            return list(self.states)

    def close(self) -> None:
        self._sub.undeclare()


def _reset(node: Node, scenario: Scenario) -> tuple[ResetResponse, bool]:
    """Reset to the scenario's start. Lockstep: hold the clock after the reset until the goal is
    accepted, so that the flight is the same bit for bit (the goal meets the same frame).
    Realtime sims refuse a paused reset: then a plain one. Returns (reply, paused)."""
    op = Operator(node.session, node.keys)  # type: ignore[arg-type]
    x, y, z, yaw_deg = scenario.start
    r = op.reset(reset_request(x, y, z, yaw_deg, paused=True), timeout=30)
    paused = r.ok
    if not r.ok and "lockstep" in r.message:
        r = op.reset(reset_request(x, y, z, yaw_deg), timeout=30)
    if not r.ok:
        raise RuntimeError(f"reset refused: {r.message}")
    return r, paused


def _resume(node: Node) -> None:
    rr = node.call(node.keys.sim_resume, ResumeRequest(), ResetResponse, timeout=30)
    if not rr.ok:
        raise RuntimeError(f"resume refused: {rr.message}")


def _follow(node: Node, goal: Goal, reset: ResetResponse, paused: bool, *, server_timeout: float,
            wall_timeout: float | None, on_event: Callable[[GoalEvent], None] | None,
            during: Callable[[float], None] | None) -> _Episode:
    """Send the goal and follow its stream to the end; resume a paused sim once it is accepted
    (and, whatever happens, never leave it frozen)."""
    assert node.session is not None
    ep = _Episode()
    try:
        for ev in ActionClient(node.session, node.keys).send(goal, server_timeout=server_timeout,
                                                             wall_timeout=wall_timeout):
            ep.last_event = ev
            if on_event is not None:
                on_event(ev)
            if ev.kind == "accepted" and ev.accepted is not None:
                ep.accept_stamp = ev.accepted.stamp
                ep.t_accept = max(ep.accept_stamp, reset.stamp)  # the flight starts at the reset or later
                if paused:
                    paused = False
                    _resume(node)
            elif ev.kind == "feedback" and ev.feedback is not None:
                ep.feedbacks.append(ev.feedback)
                if during is not None and ep.t_accept is not None:
                    during(ev.feedback.stamp - ep.t_accept)
            elif ev.kind == "result":
                ep.result = ev.result
    finally:
        if paused:  # rejected or lost before acceptance: do not leave the sim frozen
            _resume(node)
    return ep


def _score(rep: FlightReport, flown: list[State], tag: TagInfo, goal: Goal, ep: _Episode,
           info: CameraInfo | None) -> None:
    """The ground-truth figures of the flight since acceptance (``flown``)."""
    assert ep.t_accept is not None
    desired = frames.desired_camera_pose_world(tag, goal.pose)
    errors = [metrics.camera_error(s, desired) for s in flown]
    rep.errors = errors
    if not errors:
        return
    rep.settling_time_s = metrics.settling_time(errors, ep.t_accept)
    t_end = ep.accept_stamp + rep.duration_s
    rep.result_stamp = t_end if ep.result is not None else None
    # the first sample at or after the result (as rest_error): the nearest one would tie between the
    # two state samples around a frame between them, and the tie fell by the stamps' last float digit
    i_end = _first_at_or_after(errors, t_end)
    if i_end is None:
        i_end = len(errors) - 1
    at_end = errors[i_end]
    rep.final_position_error_mm = at_end.position_m * 1000.0
    rep.final_yaw_error_deg = abs(at_end.yaw_deg)
    rep.final_angle_error_deg = at_end.angle_deg
    if ep.result is not None:
        rest = rest_error(errors, t_end)
        if rest is not None:
            rep.rest_position_error_mm = rest.position_m * 1000.0
            rep.rest_yaw_error_deg = abs(rest.yaw_deg)
            rep.rest_angle_error_deg = rest.angle_deg
        st = flown[i_end]  # errors[i] is flown[i]'s
        rep.speed_at_result_m_s = math.sqrt(sum(v * v for v in st.linear_velocity.as_list()))
    rep.max_tilt_deg = max(_tilt_deg(s.body.orientation) for s in flown)
    rep.max_speed_m_s = max(math.sqrt(sum(v * v for v in s.linear_velocity.as_list())) for s in flown)
    rep.overshoot_m = metrics.overshoot_m(errors, ep.t_accept, errors[0].offset_world)
    until_end = [s for s in flown if s.header.stamp <= t_end + 1e-9] if ep.result is not None else flown
    rep.path_length_m = metrics.path_length_m(until_end)
    rep.straight_line_m = errors[0].position_m
    if rep.straight_line_m > 1e-6:
        rep.path_ratio = rep.path_length_m / rep.straight_line_m
    if info is not None:
        rep.min_border_margin_px = min(metrics.border_margin_px(metrics.tag_corners_px(s, tag, info), info)
                                       for s in until_end) if until_end else None


def _first_at_or_after(errors: list[metrics.PoseError], t: float) -> int | None:
    """Index of the first sample stamped at or after ``t`` (1 ns of slack), None if none is."""
    return next((i for i, e in enumerate(errors) if e.stamp >= t - 1e-9), None)


def rest_error(errors: list[metrics.PoseError], t_result: float,
               rest_s: float = REST_S) -> metrics.PoseError | None:
    """The ground-truth error ``rest_s`` sim s after the result (the first sample at or after
    it), or None when the flight's states end before."""
    i = _first_at_or_after(errors, t_result + rest_s)
    return None if i is None else errors[i]


def fly(node: Node, scenario: Scenario, *, goal: Goal | None = None, hold_s: float = REST_S + 0.1,
        wall_timeout: float | None = None, server_timeout: float = 30.0,
        on_event: Callable[[GoalEvent], None] | None = None,
        during: Callable[[float], None] | None = None) -> FlightReport:
    """Reset to ``scenario.start``, send its goal, wait for the result plus ``hold_s`` sim
    seconds (>= REST_S for the at-rest figures), and score the flight. ``during(t_since_accept_s)``
    is called on every feedback (fault injection in tests)."""
    assert node.session is not None
    keys = node.keys
    goal = goal or scenario.goal()
    t_wall0 = time.monotonic()
    world = node.call(keys.sim_world, WorldRequest(), WorldInfo, timeout=10)
    tag = next((t for t in world.tags if t.id == goal.tag_id), None)
    info = _camera_info(node)
    reset, paused = _reset(node, scenario)
    truth = _GroundTruth(node, reset.stamp)
    try:
        ep = _follow(node, goal, reset, paused, server_timeout=server_timeout, wall_timeout=wall_timeout,
                     on_event=on_event, during=during)
        if ep.result is not None and ep.t_accept is not None:  # the hold after the result
            truth.wait_until(ep.accept_stamp + ep.result.duration_s + hold_s, max(10.0, 10 * hold_s))
    finally:
        truth.close()
    result, last = ep.result, ep.last_event
    rep = FlightReport(scenario=scenario.name, status=result.status if result else
                       (last.kind.upper() if last else "NO_REPLY"),
                       message=result.message if result else (last.text if last else ""),
                       wall_s=time.monotonic() - t_wall0, feedback_count=len(ep.feedbacks),
                       reset_stamp=reset.stamp, features=goal.features)
    rep.states = truth.snapshot()
    if len(rep.states) > 1 and rep.wall_s > 0:
        rep.realtime_factor = (rep.states[-1].header.stamp - rep.states[0].header.stamp) / rep.wall_s
    if result is not None:
        rep.duration_s, rep.iterations = result.duration_s, result.iterations
    if tag is None or ep.t_accept is None:
        return rep
    _score(rep, [s for s in rep.states if s.header.stamp >= ep.t_accept], tag, goal, ep, info)
    return rep


def _camera_info(node: Node) -> CameraInfo | None:
    """The intrinsics, for the tag's image-border margin (None when the sim does not answer)."""
    try:
        return node.call(node.keys.camera_info, CameraInfoRequest(), CameraInfo, timeout=5)
    except Exception:
        return None


def record_path_for(plot: Path | None) -> Path | None:
    return plot.with_suffix(".mcap") if plot is not None else None
