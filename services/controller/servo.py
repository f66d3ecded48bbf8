"""The per-frame controller without any bus: goal state machine + features + law.

    servo = Servo(Params.load(profile="default"), ControllerCamera.from_info(info))
    servo.start(validate_goal(goal, servo.params, servo.camera))
    out = servo.step(tags, imu)     # every TagDetections message, imu at its stamp (or None)
    publish(out.twist)              # always, header = the frame's stamp and seq
    if out.outcome: ...             # SUCCEEDED / ABORTED with message, goal over

Seams: the goal's feature set (``task.features``, :mod:`featureset`) gives s, s*, e and L; the
law (parameter ``law`` at goal start, :mod:`laws`) maps them to the command. Whatever the set,
the stop test (F5), ``error_norm``/``error_rotation`` and SEARCHING use the moment error
(xn, yn, an, theta) of the same corners: metric, what the goal's tolerances are in, so every
feature set and law is judged by one criterion.

Clocks: every timeout here (goal timeout, acquire_timeout, lost_hold, lost_timeout) and the
PID's dt are SIMULATION time from ``tags.header.stamp``; the wall-clock stale watchdog lives
in the server. Same frames in, same commands out.

Rate: the law runs at most ``rate`` Hz of sim time, phase-locked (next update due one period after
the previous due time), so with a 30 Hz camera and ``rate: 20`` two frames in three update the
command (mean 20 Hz) and the others repeat the last command; every frame is still answered.
"""

from __future__ import annotations

import collections
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

from schemas import Header, Imu, TagDetection, TagDetections, Twist, Vector3
from services.common.geometry import matvec, transpose

from .attitude import NO_TILT, LevelingRotation, level_points, leveling_rotation
from .camera import ControllerCamera, Point
from .features import MOMENTS, FeatureVector, Moments, current_features, error
from .featureset import TagView, current_view
from .law_parts import ZERO_COMMAND, Command, saturate, twist_cam_to_body
from .laws import Law, make_law
from .params import Params
from .validation import ServoTask

log = logging.getLogger(__name__)

ZERO_S = FeatureVector(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class Outcome:
    status: str  # "SUCCEEDED" | "ABORTED"
    message: str


@dataclass(frozen=True, slots=True)
class StepOutput:
    twist: Twist
    phase: str
    tag_visible: bool
    s: tuple[float, ...]
    """the goal's feature set's s (names and units in ``feature_names``/``feature_units``)"""
    s_star: tuple[float, ...]
    e: tuple[float, ...]
    error_norm: float
    """|(e_xn, e_yn, e_an)| of the moment error, m (the stop test's translation part)"""
    command: Command
    outcome: Outcome | None = None
    updated: bool = False
    """True when the law ran on this frame (False: command repeated, or not servoing)."""
    error_rotation: float = 0.0
    """|e_theta| of the moment error, rad (the stop test's rotation part)"""
    feature_set: str = ""
    feature_names: tuple[str, ...] = ()
    feature_units: tuple[str, ...] = ()


def zero_twist(header: Header) -> Twist:
    return Twist(header=Header(stamp=header.stamp, seq=header.seq, frame_id="body"))


def select_detection(dets: Sequence[TagDetection], tag_id: int, family: str) -> TagDetection | None:
    """The requested tag; several with the same id: the most confident one (first on a tie)."""
    best: TagDetection | None = None
    for d in dets:
        if d.id != tag_id or d.family != family:
            continue
        if best is None or d.decision_margin > best.decision_margin:
            best = d
    return best


def measure(det: TagDetection, camera: ControllerCamera, leveling: LevelingRotation,
            a_star: float, z_star: float) -> tuple[FeatureVector, Moments, list[Point]]:
    """F2 (+ attitude compensation): raw pixel corners -> undistorted normalized (the camera's lens
    model, the one place detections enter the features), levelled -> s. ``pts`` feed every set."""
    pts = camera.normalize_points(det.corners)
    if leveling is not NO_TILT:
        pts = level_points(pts, leveling.R_v_c)
    s, m = current_features(pts, a_star, z_star)
    if not all(math.isfinite(v) for v in (s.xn, s.yn, s.an, s.theta)):
        raise ValueError("non-finite features (corners far outside the image)")
    return s, m, pts


def error_line(window: Sequence[tuple[float, Sequence[float]]]
               ) -> tuple[float, tuple[float, float, float], tuple[float, float, float]] | None:
    """The least-squares line through the translation part (e_xn, e_yn, e_an) of the moment
    error over the window's (stamp s, e) frames: (mean stamp s, mean e m, slope m/s), or None with
    fewer than two distinct stamps. A fit over the window, not two frames' difference, so the
    detector's frame-to-frame jitter averages out; xn, yn, an are metric, so the slope is the
    camera's velocity relative to the goal in the level camera frame."""
    n = len(window)
    if n < 2:
        return None
    tm = sum(t for t, _ in window) / n
    sxx = sum((t - tm) ** 2 for t, _ in window)
    if sxx <= 0.0:
        return None
    mean = tuple(sum(v[i] for _, v in window) / n for i in range(3))
    slope = tuple(sum((t - tm) * (v[i] - mean[i]) for t, v in window) / sxx for i in range(3))
    return tm, mean, slope  # type: ignore[return-value]


def predicted_error(window: Sequence[tuple[float, Sequence[float]]], coast_s: float) -> float:
    """|e| (m) where the camera stops if the commands went to zero now: the window's line
    (:func:`error_line`) extrapolated ``coast_s`` past the last frame (a velocity loop with time
    constant tau stops a camera moving at v after v * tau); inf with fewer than two frames."""
    line = error_line(window)
    if line is None:
        return math.inf
    tm, mean, slope = line
    h = window[-1][0] - tm + coast_s
    return math.sqrt(sum((mean[i] + slope[i] * h) ** 2 for i in range(3)))


class Servo:
    """One goal at a time; :meth:`step` for every ``tags`` message."""

    def __init__(self, params: Params, camera: ControllerCamera | None = None) -> None:
        self.params = params
        self.camera = camera
        self.task: ServoTask | None = None
        self.law: Law = make_law(params["law"], params)
        self.cmd_frame_id = "body"
        # the vehicle's camera-to-actuation delay (RobotInfo.command_latency_s): the last command
        # still acts this long after the frame the stop test looks at
        self.command_latency_s = 0.0
        self._reset_goal_state()

    # -- configuration -------------------------------------------------------------------------
    def set_camera(self, camera: ControllerCamera) -> None:
        self.camera = camera

    def set_command_latency(self, latency_s: float) -> None:
        self.command_latency_s = latency_s

    def apply_params(self, params: Params) -> None:
        """New parameters between frames; the running goal keeps its law (a new ``law`` applies
        from the next goal) and its state (integrals)."""
        self.params = params
        old = self.law
        self.law = make_law(self.task.law if self.task is not None else params["law"], params)
        self.law.carry_over(old)

    # -- goal lifecycle ------------------------------------------------------------------------
    def _reset_goal_state(self) -> None:
        self.t0: float | None = None
        self.last_seen: float | None = None
        self.last_s: FeatureVector | None = None  # moment features: search, feedback while lost
        self.last_e: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # moment error
        self.last_fs: tuple[float, ...] | None = None  # the goal's feature set: s and e
        self.last_fe: tuple[float, ...] | None = None
        self.last_update: float | None = None
        self.next_due: float | None = None
        self.last_cmd: Command = ZERO_COMMAND
        self.window: collections.deque = collections.deque()
        self.first_pass: float | None = None  # sim s the window test first held (at rest or not)
        self.iterations = 0
        self.resume = True
        self.search_travel = (0.0, 0.0)
        self.search_climbed = 0.0
        self.last_stamp: float | None = None
        self.phase = "IDLE"
        self.holding = False  # Goal.hold: SUCCEEDED, still servoing at the goal

    def start(self, task: ServoTask, stamp: float | None = None) -> None:
        """Begin servoing ``task``; ``stamp`` (sim s) of acceptance, else the next frame's."""
        self.task = task
        if self.law.name != task.law:
            self.law = make_law(task.law, self.params)
        self.law.reset()
        self._reset_goal_state()
        self.t0 = stamp
        self.phase = "ACQUIRING"

    def stop(self) -> None:
        """End the goal (cancel, preempt, finish): the next commands are zero."""
        self.task = None
        self._reset_goal_state()

    @property
    def active(self) -> bool:
        return self.task is not None

    def span(self, t_late: float, t_early: float) -> float:
        """``t_late - t_early`` (sim s), snapped to whole camera periods when it is one to within
        1e-6 s: frame stamps are t0 + k / rate, and the raw difference of two large stamps rounds
        differently in every episode (the sim clock never goes back), which would make the PID's
        dt, and so a lockstep flight, differ in the last bits from one episode to the next."""
        d = t_late - t_early
        hz = self.camera.rate_hz if self.camera is not None else None
        if hz:
            n = round(d * hz)
            if abs(d - n / hz) < 1e-6:
                return n / hz
        return d

    def elapsed(self, stamp: float) -> float:
        return 0.0 if self.t0 is None else max(0.0, self.span(stamp, self.t0))

    # -- the frame -----------------------------------------------------------------------------
    def _out(self, header: Header, phase: str, visible: bool, s: FeatureVector, e, cmd: Command,
             outcome: Outcome | None = None, updated: bool = False) -> StepOutput:
        """``s``, ``e``: the moment features and error (stop test); the goal's set's own s, e are
        the last measured (``last_fs``, ``last_fe``)."""
        self.phase = phase
        tw = Twist(header=Header(stamp=header.stamp, seq=header.seq, frame_id=self.cmd_frame_id),
                   linear=Vector3(x=cmd.v_body[0], y=cmd.v_body[1], z=cmd.v_body[2]),
                   angular=Vector3(z=cmd.wz_body))
        task = self.task
        if task is None:
            return StepOutput(twist=tw, phase=phase, tag_visible=visible, s=(), s_star=(), e=(),
                              error_norm=0.0, command=cmd, outcome=outcome, updated=updated)
        fs = task.features
        if fs is MOMENTS:
            fs_s, fs_e = s.as_tuple(), e
        else:
            n = len(fs)
            fs_s, fs_e = self.last_fs or (0.0,) * n, self.last_fe or (0.0,) * n
        return StepOutput(twist=tw, phase=phase, tag_visible=visible, s=fs_s, s_star=task.s_star, e=fs_e,
                          error_norm=math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]), command=cmd,
                          outcome=outcome, updated=updated, error_rotation=abs(e[3]),
                          feature_set=fs.name, feature_names=fs.names, feature_units=fs.units)

    def _finish(self, header: Header, status: str, message: str, visible: bool, s: FeatureVector,
                e) -> StepOutput:
        out = self._out(header, "CONVERGED" if status == "SUCCEEDED" else self.phase, visible, s, e,
                        ZERO_COMMAND, Outcome(status, message))
        self.task = None  # the caller reports the result; later frames are answered with zeros
        return out

    def step(self, tags: TagDetections, imu: Imu | None = None) -> StepOutput:
        h = tags.header
        t = h.stamp
        task, cam, P = self.task, self.camera, self.params
        self.cmd_frame_id = "body"
        if task is None or cam is None:
            return self._out(h, "IDLE", False, ZERO_S, (0.0, 0.0, 0.0, 0.0), ZERO_COMMAND)
        if self.t0 is None:
            self.t0 = t
        if self.last_update is not None and t < self.last_update:  # the clock went back
            self.resume, self.next_due, self.last_update = True, None, None
        dt_frame = 0.0 if self.last_stamp is None else max(0.0, self.span(t, self.last_stamp))
        self.last_stamp = t
        self.iterations += 1
        elapsed = self.span(t, self.t0)
        s, e = self.last_s or ZERO_S, self.last_e

        det = select_detection(tags.detections, task.tag_id, task.tag_family)
        leveling = NO_TILT
        if P["attitude_compensation"] and imu is not None:
            q = imu.orientation
            n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
            if abs(n - 1.0) < 0.01:  # else not an attitude: no compensation on this frame
                leveling = leveling_rotation((q.x / n, q.y / n, q.z / n, q.w / n), cam.R_body_cam)
        R_tilt = leveling.R_tilt if (leveling is not NO_TILT and P["cmd_frame"] == "body") else None
        # the frame the linear command is in: levelled and not rotated back -> the heading frame
        self.cmd_frame_id = "heading" if (leveling is not NO_TILT and R_tilt is None) else "body"

        view: TagView | None = None
        fs_s: tuple[float, ...] = ()
        pts: list[Point] = []
        if det is not None:
            try:
                s, _m, pts = measure(det, cam, leveling, task.desired.a_star, task.desired.z_star)
                if task.features is not MOMENTS:
                    view = current_view(pts, task.ref)
                    fs_s = task.features.value(view, task.ref)
                    if not all(math.isfinite(v) for v in fs_s):
                        raise ValueError(f"non-finite {task.features.name} features")
            except ValueError as exc:  # degenerate corners: treat as not seen
                log.debug("frame %d: %s", h.seq, exc)
                det = None
        if elapsed > task.timeout_s and not self.holding:  # a hold lasts until canceled
            return self._finish(h, "ABORTED", f"timeout: goal not reached within {task.timeout_s:g} s",
                                det is not None, s, e)
        if det is None:
            return self._not_seen(h, t, dt_frame, s, e, R_tilt)

        # -- servoing: F3, F4, F5 -------------------------------------------------------------
        e = error(s, task.desired.s_star)  # thesis eq. 2.1, yaw wrapped: the stop test's error
        self.last_s, self.last_e, self.last_seen = s, e, t
        fs = task.features
        if fs is MOMENTS:  # the law's e is the moment error itself
            fs_s, fs_e = s.as_tuple(), e
        else:
            fs_e = fs.error(fs_s, task.s_star)  # each feature wraps its own angles
            self.last_fs, self.last_fe = fs_s, fs_e
        self.search_travel, self.search_climbed = (0.0, 0.0), 0.0
        e_lin = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        outcome = None
        if not self.holding:
            ok, e_mean, pred = self._converged(t, e, task)
            if ok:
                moving = pred > self.tolerance_translation(task)  # success by patience (wind, gusts)
                message = (f"converged: |e| = {e_lin:.3g} m, |e_theta| = {abs(e[3]):.3g} rad (mean over "
                           f"{len(self.window)} frames: {e_mean[0]:.3g} m, {e_mean[1]:.3g} rad; where it "
                           f"stops: {pred:.3g} m{', NOT at rest after waiting ' if moving else ''}"
                           f"{f'{self.elapsed_since_pass(t):.1f} s' if moving else ''})")
                if not task.hold:
                    return self._finish(h, "SUCCEEDED", message, True, s, e)
                # station keeping: the result goes out now, the law goes on (phase HOLD)
                self.holding, outcome = True, Outcome("SUCCEEDED", message)
        period = 1.0 / P["rate"]
        updated = False
        if self.resume or self.next_due is None or t >= self.next_due - 1e-9:
            dt = 0.0 if (self.resume or self.last_update is None) else self.span(t, self.last_update)
            self.last_cmd = self.law.compute(fs_e, dt, cam.R_body_cam, cam.t_body_cam, R_tilt,
                                             L=self._interaction(pts, view, fs_s),
                                             L_star=task.L_star)
            self.last_update = t
            due = (self.next_due if self.next_due is not None else t) + period
            self.next_due = due if due > t else t + period
            self.resume = False
            updated = True
        return self._out(h, "HOLD" if self.holding else "SERVOING", True, s, e, self.last_cmd,
                         outcome=outcome, updated=updated)

    def _interaction(self, pts: list[Point], view: TagView | None, s: tuple[float, ...]):
        """L_s at this frame, computed only if the law asks for it (``thesis`` never does)."""
        task = self.task
        assert task is not None

        def L():
            v = view if view is not None else current_view(pts, task.ref)
            return task.features.interaction(v, task.ref, s)
        return L

    def tolerance_translation(self, task: ServoTask) -> float:
        """tol/error/translation, scaled by (Z* / 1 m)^success/depth_exponent when Z* > 1 m: the
        detector's resolution of an (and xn, yn) degrades with the depth."""
        k = self.params["success/depth_exponent"]
        return task.tol_translation * max(1.0, task.desired.z_star) ** k

    def elapsed_since_pass(self, t: float) -> float:
        return 0.0 if self.first_pass is None else self.span(t, self.first_pass)

    def _converged(self, t: float, e, task: ServoTask) -> tuple[bool, tuple[float, float], float]:
        """F5: the tolerances hold for the mean error over the last ``success_frames`` frames
        (consecutive, tag visible), and every frame of the window within ``success/max_factor``
        times them (so that a window sweeping through the goal does not count): with 1 frame the
        thesis' instantaneous test; more frames average the detector's sub-pixel jumps, which at
        2 m are ~1 cm in an. At rest, not crossing: with ``success/coast_s`` > 0 the error where
        the camera would stop on zero commands (:func:`predicted_error`, over ``success/coast_s``
        plus the vehicle's ``command_latency_s``) is within the tolerance
        too, unless ``success/coast_patience_s`` (sim s) have passed since the window test first
        held: in gusts the camera is never at rest, and a goal must end.
        Returns (ok, (mean |e| m, mean |e_theta| rad), predicted |e| m)."""
        w = self.window
        w.append((t, e))
        n = self.params["success_frames"]
        while len(w) > n:
            w.popleft()
        if len(w) < n:
            return False, (math.inf, math.inf), math.inf
        mx = sum(v[0] for _, v in w) / n
        my = sum(v[1] for _, v in w) / n
        mz = sum(v[2] for _, v in w) / n
        mth = sum(v[3] for _, v in w) / n
        m_lin = math.sqrt(mx * mx + my * my + mz * mz)
        tol_t, tol_r = self.tolerance_translation(task), task.tol_rotation
        ok = m_lin <= tol_t and abs(mth) <= tol_r
        k = self.params["success/max_factor"]
        if ok and k > 0.0 and n > 1:  # no frame far out: not while sweeping through the goal
            ok = all(math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) <= k * tol_t
                     and abs(v[3]) <= k * tol_r for _, v in w)
        coast = self.params["success/coast_s"]
        # the stop test's horizon: the latency (the commands already sent act on), then the coast
        pred = predicted_error(w, coast + self.command_latency_s) if coast > 0.0 and n >= 2 else m_lin
        if ok and self.first_pass is None:
            self.first_pass = t
        if ok and coast > 0.0 and n >= 2 and pred > tol_t:  # a slope needs two frames
            ok = self.elapsed_since_pass(t) >= self.params["success/coast_patience_s"]
        return ok, (m_lin, abs(mth)), pred

    def _not_seen(self, h: Header, t: float, dt: float, s: FeatureVector, e, R_tilt) -> StepOutput:
        task, P = self.task, self.params
        assert task is not None
        self.window.clear()
        self.resume = True  # the first update after reacquiring has no dt (no wind-up over the gap)
        if self.last_seen is None:
            if self.elapsed(t) > P["acquire_timeout"]:
                return self._finish(h, "ABORTED", f"target not found: tag {task.tag_family}:{task.tag_id} "
                                    f"not seen within {P['acquire_timeout']:g} s", False, s, e)
            return self._out(h, "ACQUIRING", False, s, e, ZERO_COMMAND)
        lost_for = self.span(t, self.last_seen)
        if lost_for > P["lost_timeout"]:
            return self._finish(h, "ABORTED", f"target lost: tag {task.tag_family}:{task.tag_id} not seen "
                                f"for {lost_for:.1f} s (lost_timeout {P['lost_timeout']:g} s)", False, s, e)
        if lost_for <= P["lost_hold"]:
            return self._out(h, "HOLDING", False, s, e, ZERO_COMMAND)
        return self._out(h, "SEARCHING", False, s, e, self._search(dt, R_tilt))

    def _search(self, dt: float, R_tilt) -> Command:
        """Move back toward where the tag was last seen (its metric offset xn, yn in the level
        camera frame, minus what we already travelled) and climb gently to widen the view."""
        P, cam = self.params, self.camera
        assert cam is not None and self.last_s is not None
        speed, climb = P["search/speed"], P["search/climb"]
        rx = self.last_s.xn - self.search_travel[0]
        ry = self.last_s.yn - self.search_travel[1]
        r = math.hypot(rx, ry)
        vx = vy = 0.0
        if r > 0.01 and speed > 0.0:
            k = min(speed, r / dt if dt > 0 else speed) / r
            vx, vy = rx * k, ry * k
        vz = -climb if self.search_climbed < P["search/max_climb"] else 0.0  # optical z is down
        self.search_travel = (self.search_travel[0] + vx * dt, self.search_travel[1] + vy * dt)
        self.search_climbed += -vz * dt
        v_b, w_b = twist_cam_to_body((vx, vy, vz), (0.0, 0.0, 0.0), cam.R_body_cam, cam.t_body_cam)
        if R_tilt is not None:
            v_b = matvec(transpose(R_tilt), v_b)
        v_b, wz, sv, sw = saturate(v_b, 0.0, P["v_max"], P["w_max"])
        return Command(v_cam=(vx, vy, vz), wz_cam=0.0, v_body=v_b, wz_body=wz, lambda_=0.0,
                       saturated_linear=sv, saturated_yaw=sw)
