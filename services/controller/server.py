"""``ibvs controller``: the thesis' ``vs_action_server`` on zenoh. Thin: the control is in
:class:`services.controller.servo.Servo`.

Bus:
- subscribes ``tags`` (FIFO: every frame is answered), ``imu`` (buffered, looked up at each
  frame's stamp), ``camera/info`` (and queries its queryable at start, for late joining);
- publishes ``cmd_vel`` for EVERY ``tags`` message with that frame's stamp and seq (zero when
  idle, holding, acquiring or just finished);
- serves the goal protocol (:mod:`services.common.protocol`) and ``servo/params``.

Clocks: control, PID dt and the goal/acquire/lost timeouts run on the frames' SIM time (see
:mod:`servo`); only the stale-input watchdog is WALL time: no ``tags`` for ``stale_zero_s``
(0.3 s) -> zero ``cmd_vel`` every 0.1 s while a goal runs or the last command was not zero
(stamped with the last frame's stamp and seq); no ``tags`` for ``stale_timeout`` while a goal
runs -> ABORTED, naming the input that went stale and the service that feeds it.

One commander: the vehicle grants command (``command/lease``, services/robot/commander.py) to the
first controller that asks while none holds it, and obeys that one's MAC'd ``cmd_vel`` only. A
controller that is refused (another holds the lease) or displaced (``command/takeover``) never
exits: it rejects goals with the reason, aborts the one in flight, keeps asking, and declares its
``servo/*`` queryables incomplete, so that a client's goal reaches the controller that commands
the robot whenever there is one (zenoh's BEST_MATCHING: complete queryables first; docs/protocol.md,
"Two controllers"). Speed parameters are capped by the robot's description (``robot/info``,
:class:`RobotInfo`), and a parameter change during a goal is logged with who asked.
"""

from __future__ import annotations

import logging
import math
import threading
import time

from schemas import (
    CameraInfo,
    Feedback,
    Header,
    Imu,
    ParamsRequest,
    ParamsResponse,
    Point2,
    Result,
    RobotInfo,
    RobotInfoRequest,
    TagDetections,
    Twist,
    clip,
)
from services.common.bus import CallError, Node, RateLimitedLog, ServeError
from services.common.protocol import ActionServer, GoalHandle
from services.robot.commander import Commander

from .camera import ControllerCamera
from .imu_buffer import ImuBuffer
from .params import ParamError, Params
from .servo import Servo, StepOutput
from .stale import stale_reason, vehicle_reason
from .validation import GoalInvalid, validate_goal

log = logging.getLogger("ibvs.controller")

STALE_REPEAT_S = 0.1
NEEDED_PARTS = ("robot", "camera", "vehicle", "detector")  # tokens whose loss ends a goal (abort_on_loss)
LOSS_CONFIRM_S = 0.3  # a token's loss is decided this long after it (the link watched meanwhile)
LINK_GRACE_S = 3.0  # a loss this soon after our own router link was down is the router's, not the part's


# A lockstep sim publishes an imu sample at every frame's exact stamp, just before the frame. The
# tags of that frame can still come first (another process, another path), and imu_wait_s (20 ms
# of wall time) is what a realtime loop can afford: on a starved box the sample came later, the
# step took an older one and the flight was no longer the same bit for bit (a clean-clone CI run:
# tests/validation/test_faults.py's three flights parted at 2.7 s, by 5e-11 m). In lockstep the
# clock waits for this step anyway: wait up to this long (wall s) for the frame's own sample.
LOCKSTEP_IMU_WAIT_S = 1.0


def feedback_of(goal_id: str, msg: TagDetections, out: StepOutput, desired: list[Point2]) -> Feedback:
    """The goal's feature set's rows (names, units, s, s*, e) as the servo measured them."""
    names = out.feature_names
    return Feedback(goal_id=goal_id, stamp=msg.header.stamp, seq=msg.header.seq, phase=out.phase,  # type: ignore[arg-type]
                    tag_visible=out.tag_visible, feature_set=out.feature_set,
                    error=dict(zip(names, out.e, strict=True)), error_norm=out.error_norm,
                    error_rotation=out.error_rotation, s=dict(zip(names, out.s, strict=True)),
                    s_star=dict(zip(names, out.s_star, strict=True)),
                    feature_units=dict(zip(names, out.feature_units, strict=True)), command=out.twist,
                    s_star_corners=desired)


class ControllerService:
    """``dry_run``: goals servo open loop without a vehicle (a camera alone, a replay); otherwise a
    goal whose vehicle sends no imu while tags arrive is ABORTED after ``stale_timeout``, naming it.
    ``ignore_distortion``: the camera is taken for a pinhole whatever its lens (comparisons)."""

    def __init__(self, node: Node, params: Params, *, dry_run: bool = False,
                 ignore_distortion: bool = False, takeover: bool = False) -> None:
        self.node = node
        self.params = params
        self.dry_run = dry_run
        self.ignore_distortion = ignore_distortion
        self.takeover = takeover
        self.servo = Servo(params)
        self.imu = ImuBuffer()
        self._lock = threading.Lock()
        self._pending_camera: CameraInfo | None = None
        self._pending_params: Params | None = None
        self._pending_robot: RobotInfo | None = None
        self.robot: RobotInfo | None = None
        self.last_imu_wall: float | None = None
        self.roles_seen: set[str] = set()  # services whose alive/<name> token was ever up
        self.commander: Commander | None = None  # declared by run(): asks the vehicle for command
        self.commanding: bool | None = None  # what servo/* were last declared as (complete); None: not yet
        self.handle: GoalHandle | None = None
        self.hold_id: str | None = None  # Goal.hold: the SUCCEEDED goal still servoed at
        self.last_header: Header | None = None
        self.last_tags_wall = time.monotonic()
        self.last_stale_pub = 0.0
        self.last_out: StepOutput | None = None
        self.last_cmd_nonzero = False
        # the last cmd_vel, when it went out before this controller held the lease (the vehicle
        # refused it): sent again once the lease is won (_authority), since a lockstep sim waits for
        # each frame's answer and would otherwise wait out its whole timeout (a miss)
        self.refused: Twist | None = None
        self.goal_wall = 0.0
        self.lost_part: str | None = None  # a needed part's token went away during the goal
        self.lost_t = 0.0  # when (monotonic s)
        self.link_down_t = -math.inf  # when this controller last saw itself without a router
        self.errors = 0
        self.bad_camera_info = 0
        self._warn = RateLimitedLog(log)
        k = node.keys
        self.cmd_pub = node.publisher(k.cmd_vel, Twist)
        self.tags_sub = node.subscriber(k.tags, TagDetections, depth=256)
        self.imu_sub = node.subscriber(k.imu, Imu, on_message=self._on_imu)
        self.info_sub = node.subscriber(k.camera_info, CameraInfo, on_message=self._on_camera_info)
        self.robot_sub = node.subscriber(k.robot_info, RobotInfo, on_message=self._on_robot_info)
        # (goal id, last served frame, its stamp, iterations): figures of a canceled/preempted goal
        self._reported: tuple[str, StepOutput, float, int] | None = None
        # a goal wakes the loop at once (a paused lockstep sim waits for its acceptance)
        self.action = ActionServer(node, stream_feedback_period_s=self._feedback_period(params),
                                   on_goal=self.tags_sub.wake, end_result=self._end_result,
                                   stale_timeout_s=params["stale_timeout"])
        node.serve(k.servo_params, ParamsRequest, self._on_params)
        self._info_thread = threading.Thread(target=self._fetch_camera_info, name="camera-info", daemon=True)
        self._info_thread.start()

    @staticmethod
    def _feedback_period(p: Params) -> float:
        return 1.0 / p["feedback_rate"] if p["feedback_rate"] > 0 else 0.0

    # -- callbacks and workers (never touch the servo: hand over under the lock) ----------------
    def _authority(self) -> str | None:
        """None when this controller may fly goals (it holds the lease, or a dry run); else why not.
        Follows the lease: the servo/* queryables are complete while it is held; a goal in flight
        when it is lost ends ABORTED with the reason."""
        c = self.commander
        if c is None:
            return "controller starting"
        if c.held and self.refused is not None:
            tw, self.refused = self.refused, None
            # only the answer to the newest frame (the one a lockstep sim waits on). It is never an
            # old goal's velocity: a goal aborts when its lease goes, and without frames the
            # stale-input watchdog's zero (published, so refused, too) takes its place after stale_zero_s
            last = self.last_header
            if last is not None and tw.header.seq == last.seq:
                log.info("lease won: the answer to frame %d, refused before, sent again", tw.header.seq)
                self._publish(tw)
        held = c.held or self.dry_run
        if held != self.commanding:
            self.commanding = held
            self.action.set_complete(held)
            log.log(logging.INFO if held else logging.WARNING, "%s", "this controller commands the robot"
                    if held else f"this controller does not command the robot: {c.why}")
        if held or c.vehicle_absent:  # no vehicle answers at all: nobody refused (_vehicle_watch)
            return None
        why = f"this controller ({c.id}) does not command the robot: {c.why}"
        h = self.handle
        if h is not None:
            log.warning("goal %s ABORTED: %s", h.goal_id, why)
            h.finish(self._result(h, "ABORTED", why, self.last_out,
                                  self.last_header.stamp if self.last_header else 0.0))
            self.handle = None
            self.servo.stop()
        return why

    def _on_part_token(self, key: str, alive: bool) -> None:
        """A part the goal needs went away (zenoh's thread: only flag it, the loop aborts)."""
        part = key.rsplit("/", 1)[-1]
        if alive:  # the robot's role tokens ever seen: a camera driver gone leaves none to tell it from a sim
            self.roles_seen.add(part)
        needed = NEEDED_PARTS if not self.dry_run else tuple(p for p in NEEDED_PARTS if p != "vehicle")
        if not alive and part in needed and self.handle is not None and self.params["abort_on_loss"]:
            self.lost_part, self.lost_t = part, time.monotonic()
            self.tags_sub.wake()

    def _link_lost(self) -> bool:
        """True when this controller's own session has no router now."""
        try:
            return not list(self.node.session.info.routers_zid())
        except Exception:
            return True

    def _watch_link(self, now: float) -> None:
        """Sampled every loop pass (<= 50 ms apart): when the link was last seen down."""
        if self._link_lost():
            self.link_down_t = now

    def _part_loss(self) -> None:
        """ABORTED, naming the part whose token went away (crash-only: a restarted part starts
        afresh, the goal does not ride on it; ``abort_on_loss`` false rides it out). A token gone
        with this controller's own router link says nothing about the part: a router restart drops
        every token, and the deletions can come as the link goes or only when it is back (the new
        router does not know a part that has not reconnected yet). So a loss is decided
        LOSS_CONFIRM_S after it, and ridden out (stale_timeout decides) when the link was seen down
        from LINK_GRACE_S before it until then."""
        now = time.monotonic()
        self._watch_link(now)
        part, h = self.lost_part, self.handle
        if part is None or h is None:
            self.lost_part = None
            return
        if now - self.lost_t < LOSS_CONFIRM_S:
            return  # decided on a later pass, the link watched meanwhile
        self.lost_part = None
        if self.link_down_t >= self.lost_t - LINK_GRACE_S:
            log.warning("goal %s: %s's token went with the router link: riding it out", h.goal_id, part)
            return
        role = {"robot": "the robot (camera/image and imu)", "camera": "the robot's camera (camera/image)",
                "vehicle": "the robot's vehicle (imu, obeys cmd_vel)",
                "detector": "the detector (tags)"}[part]
        msg = (f"{part} went away during the goal: {role}; its token {self.node.keys.alive(part)} was "
               f"undeclared (the process exited or lost its link); the robot stops on its watchdog")
        log.warning("goal %s ABORTED: %s", h.goal_id, msg)
        h.finish(self._result(h, "ABORTED", msg, self.last_out,
                              self.last_header.stamp if self.last_header else 0.0))
        self.handle = None
        self.servo.stop()
        self._publish(Twist(header=Header(stamp=self.last_header.stamp if self.last_header else 0.0,
                                          seq=self.last_header.seq if self.last_header else 0,
                                          frame_id="body")))

    def _on_camera_info(self, info: CameraInfo) -> None:
        with self._lock:
            self._pending_camera = info

    def _on_imu(self, msg: Imu) -> None:
        self.last_imu_wall = time.monotonic()
        self.imu.add(msg)

    def _on_robot_info(self, info: RobotInfo) -> None:
        with self._lock:
            if info != self.robot:
                self._pending_robot = info

    def _fetch_camera_info(self) -> None:
        """Late joining: ask the ``camera/info`` and ``robot/info`` queryables until both are known."""
        k = self.node.keys
        while not self.node.stopped:
            need_cam = self.servo.camera is None and self._pending_camera is None
            need_robot = self.robot is None and self._pending_robot is None
            if not need_cam and not need_robot:
                return
            try:
                if need_cam:
                    self._on_camera_info(self.node.call(k.camera_info, None, CameraInfo, timeout=1.0))
                if need_robot:
                    self._on_robot_info(self.node.call(k.robot_info, RobotInfoRequest(), RobotInfo,
                                                       timeout=1.0))
            except CallError:
                self.node.wait(0.5)
            except Exception:
                log.exception("camera/info or robot/info query failed")
                self.node.wait(1.0)

    def _on_params(self, req: ParamsRequest) -> ParamsResponse:
        with self._lock:
            base = self._pending_params or self.params
        if not req.set:
            return ParamsResponse(ok=True, params=base.as_wire(), message="current parameters",
                                  descriptors=base.descriptors() if req.describe else {})
        new = Params(base.values, ceilings=base.ceilings)
        who = req.requester or "an unnamed client"
        try:
            changed = new.update(req.set)
        except ParamError as exc:
            self._warn.warning("parameters from %s rejected: %s", who, clip(str(exc), 300))
            raise ServeError(f"rejected: {exc}") from None
        with self._lock:
            self._pending_params = new
        diff = {k: f"{base.values.get(k)!r} -> {v!r}" for k, v in changed.items()}
        h = self.handle
        if h is not None and not h.done:
            log.warning("parameters changed DURING goal %s by %s: %s", h.goal_id, who, diff)
        else:
            log.info("parameters set by %s: %s", who, diff)
        return ParamsResponse(ok=True, params=new.as_wire(),
                              message=clip(f"set {', '.join(sorted(changed))}; applied from the next frame"))

    # -- loop ----------------------------------------------------------------------------------
    def _apply_pending(self) -> None:
        with self._lock:
            info, self._pending_camera = self._pending_camera, None
            params, self._pending_params = self._pending_params, None
            robot, self._pending_robot = self._pending_robot, None
        if robot is not None:
            self._apply_robot(robot, params)
        if info is not None and (why := ControllerCamera.check(info)) is not None:
            self.bad_camera_info += 1
            self._warn.warning("ignoring camera/info (#%d): %s", self.bad_camera_info, why)
            info = None
        if info is not None:
            cam = ControllerCamera.from_info(info, ignore_distortion=self.ignore_distortion)
            if cam != self.servo.camera:
                lens = (f"{cam.distortion_model} {list(cam.distortion)}" if cam.distorted else
                        "pinhole" + (f" (IGNORING {info.distortion_model} {list(info.distortion)})"
                                     if self.ignore_distortion and any(info.distortion) else ""))
                log.info("camera: %dx%d fx=%.2f fy=%.2f cx=%.2f cy=%.2f lens %s mount t=%s", cam.width,
                         cam.height, cam.fx, cam.fy, cam.cx, cam.cy, lens, cam.t_body_cam)
                self.servo.set_camera(cam)
        if params is not None:
            if self.robot is not None:  # a set made before the description came: capped too
                params.apply_ceilings(self.robot.model_dump())
            self.params = params
            self.servo.apply_params(params)
            self.action.stream_feedback_period_s = self._feedback_period(params)
            self.action.stale_timeout_s = params["stale_timeout"]

    def _apply_robot(self, robot: RobotInfo, pending: Params | None) -> None:
        """The robot's description: cap the speed parameters by its limits (clamp what is above)."""
        self.robot = robot
        limits = robot.model_dump()
        clamped = self.params.apply_ceilings(limits)
        if pending is not None:
            pending.apply_ceilings(limits)
        log.info("robot %r: max speed %g m/s, max yaw rate %g rad/s: ceilings of %s", robot.name,
                 robot.max_speed, robot.max_yaw_rate, ", ".join(sorted(self.params.ceilings)))
        if robot.command_latency_s != self.servo.command_latency_s:
            log.info("robot %r: commands act %.1f ms after their frame's capture: the stop test looks "
                     "that much farther", robot.name, 1e3 * robot.command_latency_s)
            self.servo.set_command_latency(robot.command_latency_s)
        if clamped:
            log.warning("parameters above the robot's limits clamped: %s",
                        {k: f"{a:g} -> {b:g}" for k, (a, b) in clamped.items()})
            self.servo.apply_params(self.params)

    def _poll_goals(self) -> None:
        h = self.handle
        if h is not None and h.done:  # canceled or preempted by the protocol
            log.info("goal %s ended (%s): stopping", h.goal_id, h.result.status if h.result else "?")
            self.handle = None
            self.servo.stop()
        if self.hold_id is not None and self.action.holding_id != self.hold_id:  # canceled, preempted
            log.info("hold of goal %s ended: stopping", self.hold_id)
            self.hold_id = None
            self.servo.stop()
        while True:
            new = self.action.poll()
            if new is None:
                return
            if self._authority() is not None and self.commander is not None:
                self.commander.refresh()  # a vehicle that came up since the last ask: ask now
            why = self._authority()
            if why is not None:
                log.info("goal %s rejected: %s", new.goal_id, why)
                new.reject(why)
                continue
            try:
                if self.robot is not None and self.robot.not_ready and not self.dry_run:
                    raise GoalInvalid(f"vehicle not ready: {self.robot.not_ready}")
                task = validate_goal(new.goal, self.params, self.servo.camera)
            except GoalInvalid as exc:
                log.info("goal %s rejected: %s", new.goal_id, exc)
                new.reject(str(exc))
                continue
            stamp = self.last_header.stamp if self.last_header is not None else 0.0
            new.accept(stamp)  # preempts the active goal (its stream ends PREEMPTED)
            if not new.active:
                continue
            log.info("goal %s accepted: tag %s:%d at %s", new.goal_id, task.tag_family, task.tag_id,
                     task.t_cam_tag)
            self.handle, self.hold_id = new, None  # accepting it ended any hold
            self.servo.start(task)
            self.goal_wall = time.monotonic()

    def _result(self, h: GoalHandle, status: str, message: str, out: StepOutput | None,
                stamp: float) -> Result:
        return Result(goal_id=h.goal_id, status=status,  # type: ignore[arg-type]
                      final_error=out.error_norm if out is not None else 0.0,
                      final_error_rotation=out.error_rotation if out is not None else 0.0,
                      feature_set=out.feature_set if out is not None else "", message=message,
                      duration_s=max(0.0, stamp - h.accepted_stamp) if out is not None else 0.0,
                      iterations=self.servo.iterations)

    def _end_result(self, h: GoalHandle, status: str, message: str) -> Result:
        """CANCELED / PREEMPTED (ended by the protocol between frames, on another thread): the
        figures of the goal's last served frame, as a SUCCEEDED result would carry them."""
        rep = self._reported  # one tuple, swapped whole by the loop: a consistent snapshot
        if rep is None or rep[0] != h.goal_id:
            res = self._result(h, status, message, None, h.accepted_stamp)
            return res.model_copy(update={"iterations": 0})
        _gid, out, stamp, iterations = rep
        return self._result(h, status, message, out, stamp).model_copy(update={"iterations": iterations})

    def _publish(self, tw: Twist) -> None:
        if self.commander is not None:
            self.refused = None if self.commander.held or self.dry_run else tw
            tw = self.commander.stamp(tw)
        try:
            self.cmd_pub.put(tw)
        except Exception:
            self.errors += 1
            log.exception("could not publish cmd_vel")
        lin, ang = tw.linear, tw.angular
        self.last_cmd_nonzero = bool(lin.x or lin.y or lin.z or ang.z)

    def handle_tags(self, msg: TagDetections) -> None:
        """One frame: command, feedback, maybe the result."""
        self.last_header = msg.header
        self.last_tags_wall = time.monotonic()
        P = self.params
        imu = None
        if P["attitude_compensation"] and self.servo.active:  # a goal, or a hold after one
            wait = P["imu_wait_s"]
            if self.robot is not None and "lockstep" in self.robot.provides:
                wait = max(wait, LOCKSTEP_IMU_WAIT_S)
            imu = self.imu.at(msg.header.stamp, P["imu_max_age"], wait if len(self.imu) else 0.0)
        h = self.handle
        desired = self._desired_corners()  # before the step: a finishing step ends the task
        try:
            out = self.servo.step(msg, imu)
        except Exception:  # never fly on a failed computation
            self.errors += 1
            log.exception("control step failed on frame %d: zero command", msg.header.seq)
            self._publish(Twist(header=Header(stamp=msg.header.stamp, seq=msg.header.seq, frame_id="body")))
            return
        self._publish(out.twist)
        self.last_out = out
        if self.hold_id is not None and h is None:
            self._report_hold(msg, out, desired)
            return
        if h is None or h.done:
            return
        try:
            self._report(h, msg, out, desired)
        except Exception:  # the goal stream may be gone (router restart): keep controlling
            self.errors += 1
            log.exception("could not report on goal %s", h.goal_id)
        if out.outcome is not None:
            self.handle = None
            if self.servo.active:  # Goal.hold: SUCCEEDED, and servoing on at the goal
                self.hold_id = h.goal_id
                self.action.hold(h)
                log.info("goal %s: holding at the goal until canceled or preempted", h.goal_id)
            else:
                self.servo.stop()

    def _report_hold(self, msg: TagDetections, out: StepOutput, desired: list[Point2]) -> None:
        """Station keeping after SUCCEEDED: feedback (phase HOLD) on servo/feedback; a hold that
        loses the tag for lost_timeout ends (the goal has its result: nothing more to send)."""
        gid = self.hold_id
        assert gid is not None
        try:
            self.action.hold_feedback(feedback_of(gid, msg, out, desired))
        except Exception:
            self.errors += 1
            log.exception("could not publish the hold feedback of goal %s", gid)
        if out.outcome is not None:
            log.warning("hold of goal %s ended: %s", gid, out.outcome.message)
            self.action.end_hold(out.outcome.message)
            self.hold_id = None
            self.servo.stop()

    def _report(self, h: GoalHandle, msg: TagDetections, out: StepOutput, desired: list[Point2]) -> None:
        """F5: Feedback for this frame; the Result when the servo finished the goal."""
        self._reported = (h.goal_id, out, msg.header.stamp, self.servo.iterations)
        h.feedback(feedback_of(h.goal_id, msg, out, desired))
        if out.outcome is not None:
            res = self._result(h, out.outcome.status, out.outcome.message, out, msg.header.stamp)
            log.info("goal %s %s: %s", h.goal_id, res.status, res.message)
            h.finish(res)

    def _desired_corners(self) -> list[Point2]:
        """The goal's projected corners (pixels), for the clients' desired-outline overlays."""
        task = self.servo.task
        if task is None:
            return []
        return [Point2(u=u, v=v) for u, v in task.desired.corners_px]

    def _watchdog(self) -> None:
        now = time.monotonic()
        since = now - max(self.last_tags_wall, self.goal_wall if self.handle is not None else 0.0)
        if since < self.params["stale_zero_s"]:
            return
        if (self.handle is not None or self.last_cmd_nonzero) and now - self.last_stale_pub >= STALE_REPEAT_S:
            hd = self.last_header or Header(stamp=0.0, seq=0)
            self._publish(Twist(header=Header(stamp=hd.stamp, seq=hd.seq, frame_id="body")))
            self.last_stale_pub = now
        if self.hold_id is not None and since > self.params["stale_timeout"]:
            log.warning("hold of goal %s ended: no tags for %.1f s", self.hold_id, since)
            self.action.end_hold("inputs stale")
            self.hold_id = None
            self.servo.stop()
        h = self.handle
        if h is not None and since > self.params["stale_timeout"]:
            msg = self._stale_message(now, since)
            log.warning("goal %s ABORTED: %s", h.goal_id, msg)
            stamp = self.last_header.stamp if self.last_header else 0.0
            h.finish(self._result(h, "ABORTED", msg, self.last_out, stamp))
            self.handle = None
            self.servo.stop()

    def _stale_message(self, now: float, since: float) -> str:
        """Which input went stale and which service feeds it (tokens asked once, at the abort)."""
        imu_age = None if self.last_imu_wall is None else now - self.last_imu_wall
        tokens: dict[str, bool | None] = {}
        for svc in ("robot", "camera", "vehicle", "detector"):
            try:
                tokens[svc] = any(r.ok is not None for r in self.node.session.liveliness().get(
                    self.node.keys.alive(svc), timeout=0.3))
            except Exception:  # no answer: unknown
                tokens[svc] = None
        robot = tokens["robot"]
        alive = {p: (None if tokens[p] is None and robot is None else bool(tokens[p] or robot))
                 for p in ("camera", "vehicle")}
        alive["detector"] = tokens["detector"]
        # one process when alive/robot is up, or when neither role has or had its own token (a sim gone)
        separate = tokens["camera"] or tokens["vehicle"] or bool(self.roles_seen & {"camera", "vehicle"})
        one_process = None if robot is None else (robot or not separate)
        return stale_reason(since, imu_age, self.params["stale_timeout"], alive=alive,
                            one_process=one_process)

    def _vehicle_watch(self) -> None:
        """Tags arrive but the vehicle is silent (no imu for stale_timeout since the goal began or
        the last imu): nothing would move the robot, so the goal ends ABORTED naming the vehicle.
        Tags stale too is :meth:`_watchdog`'s case (the robot or the detector stopped)."""
        h = self.handle
        if h is None or self.dry_run:
            return
        now = time.monotonic()
        timeout = self.params["stale_timeout"]
        if now - max(self.goal_wall, self.last_imu_wall or 0.0) <= timeout:
            return
        if now - self.last_tags_wall >= self.params["stale_zero_s"]:
            return
        vehicle: bool | None = None
        try:
            vehicle = any(r.ok is not None for svc in ("vehicle", "robot")
                          for r in self.node.session.liveliness().get(self.node.keys.alive(svc), timeout=0.3))
        except Exception:  # no answer: unknown
            pass
        age = None if self.last_imu_wall is None else now - self.last_imu_wall
        msg = vehicle_reason(age, timeout, vehicle_alive=vehicle)
        log.warning("goal %s ABORTED: %s", h.goal_id, msg)
        h.finish(self._result(h, "ABORTED", msg, self.last_out,
                              self.last_header.stamp if self.last_header else 0.0))
        self.handle = None
        self.servo.stop()

    def _vehicle_ready(self) -> None:
        """The vehicle says it cannot fly a goal (RobotInfo.not_ready: an autopilot left offboard,
        disarmed, lost its link): the active goal ends ABORTED with that reason and the robot is
        left to the vehicle (its autopilot)."""
        h = self.handle
        if h is None or self.dry_run or self.robot is None or not self.robot.not_ready:
            return
        msg = f"vehicle not ready: {self.robot.not_ready}"
        log.warning("goal %s ABORTED: %s", h.goal_id, msg)
        h.finish(self._result(h, "ABORTED", msg, self.last_out,
                              self.last_header.stamp if self.last_header else 0.0))
        self.handle = None
        self.servo.stop()

    def _iterate(self) -> None:
        self._authority()
        self._part_loss()
        self._vehicle_watch()
        self._apply_pending()
        self._vehicle_ready()
        self._poll_goals()
        msg = self.tags_sub.recv(timeout=0.05)
        if msg is not None:
            self._apply_pending()
            self._poll_goals()
            self.handle_tags(msg)
        else:
            self._watchdog()

    def run(self) -> None:
        log.info("controller ready (rate cap %g Hz, v_max %g m/s, w_max %g rad/s, attitude compensation %s)",
                 self.params["rate"], self.params["v_max"], self.params["w_max"],
                 self.params["attitude_compensation"])
        assert self.node.session is not None
        self.commander = Commander(self.node.session, self.node.keys, takeover=self.takeover,
                                   on_change=lambda _held, _why: self.tags_sub.wake())
        log.info("commander id %s: %s", self.commander.id,
                 "holds the robot's lease" if self.commander.held else self.commander.why)
        self._authority()
        self.node.liveliness_subscriber(self.node.keys.alive("*"), self._on_part_token)
        self.node.ready()
        while not self.node.stopped:
            try:
                self._iterate()
            except Exception:  # never die: log, count, go on (the next frame is answered)
                self.errors += 1
                log.exception("controller loop error")
                self.node.wait(0.01)
        h = self.handle
        if h is not None:
            h.finish(self._result(h, "ABORTED", "controller shutting down", self.last_out,
                                  self.last_header.stamp if self.last_header else 0.0))
        self.commander.undeclare()  # the lease released: the next controller need not wait
