"""The bus around :class:`~services.sim.simulator.Simulator`: realtime and lockstep loops.

The sim is one implementation of the robot contract (docs/robot.md), both roles in one process
(token ``alive/robot``): its camera and vehicle halves are :class:`CameraContract` and
:class:`VehicleContract` (services/robot/contract.py), like every driver's. Publishes
``camera/image`` (DROP), ``camera/info`` and ``robot/info`` (at start and every second, also
served), ``imu`` (100 Hz, ``ibvs sim --imu-rate``, plus one at every frame's exact stamp),
``state`` (>= 50 Hz; ground truth, which only a simulator has); subscribes ``cmd_vel`` from ONE
commander (every other source is counted as ``foreign`` and logged, never applied); serves
``sim/world`` and ``sim/reset``. For each frame the imu and state at its stamp are published
BEFORE the image, so a consumer of the image already has the attitude.

- realtime: paced to the wall clock. A frame that would be more than one period late is dropped
  (not rendered). Commands apply as they arrive; camera-to-command latency (wall time from
  publishing frame k to receiving the cmd_vel with seq k) and misses are logged every few seconds.
- lockstep: publish frame k, wait for the cmd_vel with header.seq == k (older seqs ignored) or a
  wall timeout (then go on with the last command, a miss), step to frame k+1. No wall-clock
  input reaches the physics: the same start and the same answers give the same flight bit for bit.

Only the main thread touches the Simulator (its renderer is thread-bound); zenoh callbacks and
the queryable threads hand work over through :class:`Inbox`.
"""

from __future__ import annotations

import collections
import logging
import statistics
import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from schemas import (
    Imu,
    ResetRequest,
    ResetResponse,
    ResumeRequest,
    State,
    Twist,
    WorldInfo,
    WorldRequest,
)
from services.common.bus import Node, RateLimitedLog, ServeError
from services.robot.contract import CameraContract, VehicleContract
from services.sim.simulator import ROBOT_INFO, Frame, Simulator, check_pose

if TYPE_CHECKING:  # pymavlink is imported only by a sim with a MAVLink face
    from services.sim.mavlink_face import Px4StandIn

log = logging.getLogger("ibvs.sim")

Mode = Literal["realtime", "lockstep"]


@dataclass(frozen=True)
class LoopConfig:
    mode: Mode = "realtime"
    lockstep_timeout_s: float = 2.0  # wall s to wait for the cmd_vel of a frame
    info_period_s: float = 1.0  # wall s between camera/info publications
    stats_period_s: float = 5.0  # wall s between stats log lines
    max_frames: int | None = None  # stop after this many frames (benchmarks, tests)
    # Lockstep: the command answering frame k acts this many physics steps after frame k's capture
    # (0 .. steps_per_frame; see SimService._run_lockstep)
    latency_steps: int = 0


@dataclass
class LoopStats:
    """Counters of the service loop; also logged every ``stats_period_s``."""

    frames_published: int = 0
    frames_dropped: int = 0  # realtime: not rendered because the loop was late
    misses: int = 0  # frames whose cmd_vel never came (lockstep: timeout; realtime: not within a period)
    answered: int = 0  # distinct frames that got their cmd_vel (late ones included)
    commands: int = 0  # valid commands applied
    rejected: int = 0  # decoded but beyond the limits
    stale: int = 0  # answered an older frame (or a previous episode)
    malformed: int = 0  # undecodable cmd_vel (counted by the bus layer)
    foreign: int = 0  # from a source that is not the commander: never applied
    resets: int = 0
    latency_s: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=4000))

    def latency_summary_ms(self) -> tuple[float, float, float] | None:
        """(median, p95, max) camera-to-command latency, ms, over the recent window."""
        if not self.latency_s:
            return None
        xs = sorted(self.latency_s)
        p95 = xs[min(len(xs) - 1, int(0.95 * len(xs)))]
        return statistics.median(xs) * 1e3, p95 * 1e3, xs[-1] * 1e3


@dataclass
class _PendingReset:
    request: ResetRequest
    done: threading.Event = field(default_factory=threading.Event)
    response: ResetResponse | None = None


class Inbox:
    """Commands (with their wall arrival time) and reset requests for the main loop."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self.commands: collections.deque[tuple[float, Twist]] = collections.deque(maxlen=256)
        self.resets: collections.deque[_PendingReset] = collections.deque()
        self.resumes: collections.deque[threading.Event] = collections.deque()
        self.overflow = 0

    def on_command(self, msg: Twist) -> None:  # zenoh's thread: append only
        with self._cv:
            if len(self.commands) == self.commands.maxlen:
                self.overflow += 1
            self.commands.append((time.monotonic(), msg))
            self._cv.notify_all()

    def post_reset(self, req: ResetRequest) -> _PendingReset:
        p = _PendingReset(req)
        with self._cv:
            self.resets.append(p)
            self._cv.notify_all()
        return p

    def post_resume(self) -> threading.Event:
        done = threading.Event()
        with self._cv:
            self.resumes.append(done)
            self._cv.notify_all()
        return done

    def take_resume(self) -> threading.Event | None:
        with self._cv:
            return self.resumes.popleft() if self.resumes else None

    def wake(self) -> None:
        with self._cv:
            self._cv.notify_all()

    def take_commands(self) -> list[tuple[float, Twist]]:
        with self._cv:
            out = list(self.commands)
            self.commands.clear()
            return out

    def take_reset(self) -> _PendingReset | None:
        with self._cv:
            return self.resets.popleft() if self.resets else None

    def wait(self, timeout: float) -> None:
        """Until a command or reset is queued, or ``timeout`` s."""
        with self._cv:
            if not self.commands and not self.resets and not self.resumes:
                self._cv.wait(timeout)


@dataclass
class _Wait:
    """What the lockstep loop got while waiting for the answer to frame k."""

    answer: Twist | None = None  # the commander's command for frame k
    newest: Twist | None = None  # its newest command for another frame of this episode
    restarted: bool = False  # a reset or a resume published a new first frame: wait again


class SimService:
    """Wires a Simulator to a Node. ``run()`` blocks until the node stops (or ``max_frames``)."""

    def __init__(self, sim: Simulator, node: Node, cfg: LoopConfig, face: Px4StandIn | None = None) -> None:
        self.sim, self.node, self.cfg, self.face = sim, node, cfg, face
        self.stats = LoopStats()
        self.inbox = Inbox()
        k = node.keys
        # The robot contract's two halves (services/robot/contract.py): the camera publishes frames
        # and camera/info, the vehicle takes cmd_vel from its commander within robot/info's ceiling.
        # Realtime: frames are DROP (the newest frame matters). Lockstep: BLOCK, since a frame lost
        # under load would stall the loop for the lockstep timeout and break bit-reproducibility.
        self.camera = CameraContract(node, sim.camera_info, reliable=cfg.mode == "lockstep",
                                     info_period_s=cfg.info_period_s)
        self.pub_image = self.camera.pub_image
        # imu and state are queued for zenoh's sender thread (not express): the loop does not wait
        # for a socket write per sample; they still leave before the frame that follows them. Ground
        # truth is for tests, recorders and views: not encoded nor sent while nobody subscribes.
        self.pub_state = node.publisher(k.state, State, express=False, if_matched=True)
        self._world = sim.world_info()
        node.serve(k.sim_world, WorldRequest, self._serve_world)
        node.serve(k.sim_reset, ResetRequest, self._serve_reset)
        node.serve(k.sim_resume, ResumeRequest, self._serve_resume)
        # With a MAVLink face (docs/mavlink.md) the sim is the robot's camera only: its vehicle half
        # is the stand-in autopilot, flown by the MAVLink driver (the bus' vehicle): no cmd_vel, no
        # imu, no robot/info here; stamps in CLOCK_MONOTONIC like a camera driver's. sim/reset
        # stays, a test aid (it moves the vehicle under the stand-in autopilot's feet).
        self._stamp_offset = 0.0
        if face is None:
            # the modelled latency is the vehicle's to tell (the controller's stop test reads it);
            # 'lockstep' only when this sim runs so (the controller then waits for each frame's imu)
            provides = [c for c in ROBOT_INFO.provides if c != "lockstep" or cfg.mode == "lockstep"]
            info = ROBOT_INFO.model_copy(update={"command_latency_s": cfg.latency_steps * sim.dt,
                                                 "provides": provides})
            self.vehicle: VehicleContract | None = VehicleContract(
                node, info, on_command=self.inbox.on_command, info_period_s=cfg.info_period_s)
            self.sub_cmd = self.vehicle.sub_cmd
            self.commander = self.vehicle.lock
            self.pub_imu = node.publisher(k.imu, Imu, express=False)
        else:
            self.vehicle = None
        self._held: Frame | None = None  # the first frame of a paused episode, until sim/resume
        self._ahead: Frame | None = None  # pipelined lockstep: the next frame, made before its turn
        self._published_wall: dict[int, float] = {}  # frame seq -> wall time published
        self._episode_first_seq = 0
        self._last_answered = -1  # highest frame seq that got its command
        self._seen_seq = -1  # highest published frame's seq that any sender answered (commander or not)
        self._miss_log = RateLimitedLog(log, 5.0)
        self._register_counters()
        self._next_stats = time.monotonic() + cfg.stats_period_s
        self._stats_t = time.monotonic()
        self._stats_frames = 0

    def _register_counters(self) -> None:
        """Expose the loop counters on ``diag/robot`` (when the Node offers service counters)."""
        counters = getattr(self.node, "counters", None)
        if not isinstance(counters, dict):
            return
        s = self.stats
        for name in ("frames_published", "frames_dropped", "misses", "answered", "commands", "rejected",
                     "stale", "resets", "foreign"):
            counters[name] = (lambda n=name: getattr(s, n))
        counters["sim_time_s"] = lambda: self.sim.time
        counters["episode"] = lambda: self.sim.episode
        counters["watchdog_trips"] = lambda: self.sim.stats.watchdog_trips
        counters["frames_drawn"] = lambda: self.sim.stats.drawn_frames  # tags drawn without GL

        def lat(i: int) -> float:
            v = s.latency_summary_ms()
            if v is None:
                raise ValueError("no latency yet")  # skipped by Node.diagnostics (no NaN on the wire)
            return v[i]

        counters["latency_ms_p50"] = lambda: lat(0)
        counters["latency_ms_p95"] = lambda: lat(1)
        counters["latency_ms_max"] = lambda: lat(2)

        def p99() -> float:
            xs = sorted(s.latency_s)
            if not xs:
                raise ValueError("no latency yet")
            return xs[min(len(xs) - 1, int(0.99 * len(xs)))] * 1e3

        counters["latency_ms_p99"] = p99
        counters["latency_samples"] = lambda: len(s.latency_s)
        f = self.face
        if f is not None:  # the stand-in autopilot's: the MAVLink hop included
            fs = f.stats
            counters["mavlink_latency_ms_p50"] = lambda: fs.latency_ms(0.5)
            counters["mavlink_latency_ms_p99"] = lambda: fs.latency_ms(0.99)
            counters["mavlink_latency_samples"] = lambda: len(fs.latency_s)
            for name in ("received", "setpoints", "setpoints_ignored", "commands", "denied", "bad", "other",
                         "failsafes"):
                counters[f"mavlink_{name}"] = (lambda n=name: getattr(fs, n))

    # -- queryables (worker threads) --------------------------------------------------------------
    def _serve_world(self, _req: WorldRequest) -> WorldInfo:
        return self._world

    def _serve_reset(self, req: ResetRequest) -> ResetResponse:
        why = check_pose(req.x, req.y, req.z, req.yaw)
        if why is not None:
            log.warning("reset refused: %s", why)
            return ResetResponse(ok=False, message=why, stamp=self.sim.time, episode=self.sim.episode)
        if req.paused and self.cfg.mode != "lockstep":
            return ResetResponse(ok=False, message="a paused reset needs --mode lockstep",
                                 stamp=self.sim.time, episode=self.sim.episode)
        pending = self.inbox.post_reset(req)
        if not pending.done.wait(10.0) or pending.response is None:
            raise ServeError("simulator did not apply the reset within 10 s")
        return pending.response

    def _serve_resume(self, _req: ResumeRequest) -> ResetResponse:
        if self._held is None:
            return ResetResponse(ok=False, message="not paused", stamp=self.sim.time,
                                 episode=self.sim.episode)
        if not self.inbox.post_resume().wait(10.0):
            raise ServeError("simulator did not resume within 10 s")
        return ResetResponse(ok=True, stamp=self.sim.time, episode=self.sim.episode)

    # -- publishing -------------------------------------------------------------------------------
    def _restamp(self, msg):
        """With a MAVLink face: the sim time of ``msg`` in CLOCK_MONOTONIC (a camera driver's
        capture stamp); the autopilot's time_boot_ms stays the sim's clock, which the driver maps
        to CLOCK_MONOTONIC by its own running offset (docs/robot.md, "Time")."""
        if self.face is None:
            return msg
        h = msg.header
        return msg.model_copy(update={"header": h.model_copy(update={"stamp": h.stamp + self._stamp_offset})})

    def _emit(self, msg: Imu | State) -> None:
        if isinstance(msg, Imu):
            if self.face is None:
                self.pub_imu.put(msg)
        else:
            self.pub_state.put(self._restamp(msg))

    def _publish_frame(self, fr: Frame) -> None:
        if self.face is None:
            self.pub_imu.put(fr.imu)
        self.pub_state.put(self._restamp(fr.state))
        self._published_wall[fr.seq] = time.monotonic()
        if len(self._published_wall) > 512:
            for s in sorted(self._published_wall)[:256]:
                del self._published_wall[s]
        image = self._restamp(fr.image)
        self.pub_image.put(image)
        if self.face is not None:
            self.face.note_frame(image.header.stamp, time.monotonic())
        self.stats.frames_published += 1

    def _periodic(self) -> None:
        now = time.monotonic()
        self.camera.periodic(now)
        if self.vehicle is not None:
            self.vehicle.periodic(now)
        if now >= self._next_stats:
            self._next_stats = now + self.cfg.stats_period_s
            self.log_stats(now)

    def log_stats(self, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        s = self.stats
        if self.vehicle is not None:
            s.malformed = self.sub_cmd.malformed
        fps = (s.frames_published - self._stats_frames) / max(1e-9, now - self._stats_t)
        self._stats_t, self._stats_frames = now, s.frames_published
        lat = s.latency_summary_ms()
        lat_txt = "n/a" if lat is None else f"{lat[0]:.1f}/{lat[1]:.1f}/{lat[2]:.1f} ms"
        log.info("stats: t=%.2f s frames=%d (%.1f/s wall) dropped=%d misses=%d cmds=%d rejected=%d "
                 "stale=%d malformed=%d foreign=%d resets=%d latency p50/p95/max=%s watchdog=%s",
                 self.sim.time, s.frames_published, fps, s.frames_dropped, s.misses, s.commands,
                 s.rejected, s.stale, s.malformed, s.foreign, s.resets, lat_txt,
                 "HOVER" if self.sim.watchdog_active else "ok")

    # -- commands and resets (main thread) --------------------------------------------------------
    def _take_commands(self) -> list[tuple[float, Twist]]:
        """The queued commands of the commander; every other source's are counted and dropped."""
        out = []
        for wall, cmd in self.inbox.take_commands():
            if cmd.header.seq in self._published_wall:  # (a seq of no published frame proves nothing)
                self._seen_seq = max(self._seen_seq, cmd.header.seq)
            if self.vehicle is not None and self.vehicle.from_commander(cmd):
                out.append((wall, cmd))
            else:
                self.stats.foreign += 1
        return out

    def _accept(self, cmd: Twist) -> bool:
        if self.vehicle is not None and not self.vehicle.within_ceiling(cmd):
            self.stats.rejected += 1
            return False
        return self.sim.command(cmd)

    def _note_latency(self, wall: float, seq: int) -> None:
        t_pub = self._published_wall.get(seq)
        if t_pub is not None and seq > self._last_answered:
            self.stats.latency_s.append(wall - t_pub)
            self.stats.answered += 1

    def _apply_reset(self, pending: _PendingReset) -> None:
        r = pending.request
        try:
            t = self.sim.reset(r.x, r.y, r.z, r.yaw)
        except ValueError as exc:
            log.warning("reset refused: %s", exc)
            pending.response = ResetResponse(ok=False, message=str(exc), stamp=self.sim.time,
                                             episode=self.sim.episode)
            pending.done.set()
            return
        self.stats.resets += 1
        if self._ahead is not None:  # the old episode's next frame will never go out: seqs stay gap-free
            self.sim.discard(self._ahead)
            self._ahead = None
        if self.face is not None:  # a reset jumps the sim clock (two frames): camera stamps follow
            self._stamp_offset = time.monotonic() - t
        log.info("reset to (%.3f, %.3f, %.3f) yaw %.3f rad: episode %d at t=%.3f s", r.x, r.y, r.z, r.yaw,
                 self.sim.episode, t)
        self.inbox.take_commands()  # whatever is queued answers the previous episode
        fr = self.sim.frame()
        self._episode_first_seq = fr.seq
        if r.paused:
            self._held = fr  # published by sim/resume
        else:
            self._held = None
            self._publish_frame(fr)
        pending.response = ResetResponse(ok=True, message="", stamp=t + self._stamp_offset,
                                         episode=self.sim.episode)
        pending.done.set()

    # -- loops ------------------------------------------------------------------------------------
    def run(self) -> LoopStats:
        sim = self.sim
        imu = (f"imu every {sim.imu_every} steps and at each frame" if sim.imu_every
               else "imu at each frame only")
        log.info("simulating in %s mode: camera %dx%d at %g Hz, physics dt %.6f s (%d steps/frame), "
                 "%s, world tags %s", self.cfg.mode, sim.camera.width, sim.camera.height,
                 sim.camera.rate_hz, sim.dt, sim.steps_per_frame, imu, [t.id for t in sim.world.tags])
        if self.cfg.mode == "lockstep" and self.cfg.latency_steps:
            log.info("lockstep latency: a frame's cmd_vel acts %d physics steps (%.1f ms) after its capture",
                     self.cfg.latency_steps, 1e3 * self.cfg.latency_steps * self.sim.dt)
        if self.face is not None:
            if self.cfg.mode != "realtime":
                raise ValueError("the MAVLink face runs in realtime only (as PX4 SITL would)")
            self._stamp_offset = time.monotonic() - self.sim.time
            self.face.start()
        self.camera.periodic()
        if self.vehicle is not None:
            self.vehicle.periodic()
        self.node.ready()
        fr = self.sim.frame()
        self._episode_first_seq = fr.seq
        self._publish_frame(fr)
        try:
            if self.cfg.mode == "lockstep":
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            # answer resets still waiting, so their callers do not hang
            while (p := self.inbox.take_reset()) is not None:
                p.response = ResetResponse(ok=False, message="simulator stopping", stamp=self.sim.time,
                                           episode=self.sim.episode)
                p.done.set()
            self.log_stats()
        return self.stats

    def _done(self) -> bool:
        mf = self.cfg.max_frames
        return self.node.stopped or (mf is not None and self.stats.frames_published >= mf)

    def _run_lockstep(self) -> None:
        """Frame k is out: step on with the command in force for ``latency_steps`` (the answer to
        k - 1: the camera-to-actuation latency), wait for frame k's answer, apply it (or the
        newest, a miss), step to frame k + 1 and publish it.

        With ``latency_steps == steps_per_frame`` (one camera period) frame k + 1 does not depend on
        the answer to k: it is rendered while frame k is detected and held until that answer is in,
        so one frame at a time is in the detector and controller, as with no latency, and the
        flight is as reproducible. 0 (the default) is the loop without latency."""
        sim, d = self.sim, self.cfg.latency_steps
        spf = sim.steps_per_frame
        if not 0 <= d <= spf:
            raise ValueError(f"latency_steps {d}: 0 .. {spf} (one camera period)")
        while not self._done():
            k, n_k = sim.frame_seq, sim.step_index  # the last published frame and its step
            ahead = None
            if self._held is None:  # (paused: the clock stands still until sim/resume)
                sim.advance(n_k + d, self._emit)  # with the answer to frame k - 1
                if d == spf:
                    ahead = sim.frame()  # frame k + 1, held until k's answer
            self._ahead = ahead  # a reset meanwhile discards it (_apply_reset)
            got = self._await_answer(k)
            self._ahead = None
            if self.node.stopped:
                break
            if got.restarted:
                continue  # the reset published the episode's first frame: wait for its answer
            self._apply_answer(k, got)
            if ahead is None:
                sim.advance(sim.next_frame_step(), self._emit)
                ahead = sim.frame()
            self._publish_frame(ahead)
            self._periodic()

    def _await_answer(self, k: int) -> _Wait:
        """Until the commander's cmd_vel for frame k, a reset/resume, or the lockstep timeout."""
        deadline = time.monotonic() + self.cfg.lockstep_timeout_s
        got = _Wait()
        while not self.node.stopped:
            if self._lockstep_reset(k, deadline):
                got.restarted = True
                return got
            if self._held is not None:  # paused: the clock stands still, nothing is a miss
                if self._lockstep_resume():
                    got.restarted = True
                    return got
                continue
            if self._scan_commands(k, got):
                return got
            left = deadline - time.monotonic()
            if left <= 0:
                return got
            self._periodic()
            self.inbox.wait(min(left, 0.25))
        return got

    def _lockstep_reset(self, k: int, deadline: float) -> bool:
        """Apply a queued reset; True when it started a new episode."""
        pending = self.inbox.take_reset()
        if pending is None:
            return False
        if pending.request.paused and self._held is None:
            self._drain(k, deadline)
        self._apply_reset(pending)
        return pending.response is not None and pending.response.ok

    def _lockstep_resume(self) -> bool:
        """Paused: publish the held frame on sim/resume (True), else idle a little (False)."""
        done = self.inbox.take_resume()
        if done is None:
            self.inbox.take_commands()
            self._periodic()
            self.inbox.wait(0.25)
            return False
        fr, self._held = self._held, None
        self._publish_frame(fr)
        done.set()
        return True

    def _scan_commands(self, k: int, got: _Wait) -> bool:
        """Look through the queued commands for frame k's answer (the first one counts); True
        when found. Others of this episode are kept as the newest (a miss goes on with it)."""
        for wall, cmd in self._take_commands():
            seq = cmd.header.seq
            if seq == k:
                self._note_latency(wall, seq)
                got.answer = cmd
                return True
            if seq >= self._episode_first_seq:
                got.newest = cmd  # e.g. the controller's zeros when its input went stale
            self.stats.stale += 1
        return False

    def _apply_answer(self, k: int, got: _Wait) -> None:
        if got.answer is None:
            self.stats.misses += 1
            self._miss_log.warning("lockstep: no cmd_vel for frame %d within %.1f s: going on with "
                                   "the newest command received (%d misses)", k,
                                   self.cfg.lockstep_timeout_s, self.stats.misses)
            if got.newest is not None and self._accept(got.newest):
                self.stats.commands += 1
            return
        self._last_answered = k
        if self._accept(got.answer):
            self.stats.commands += 1

    def _drain(self, k: int, deadline: float) -> None:
        """Before a paused reset: let the answer to frame k come back (or the lockstep timeout
        pass), so that no frame of the old episode is still in the detector or controller when
        the client sends its goal (the goal must meet the new episode's first frame).

        An answer to frame k that was not the commander's counts too: it left the pipeline all the
        same. On a fresh stack the controller answers frame 0 before the vehicle has granted it the
        lease; that answer is refused, and the first flight's reset waited out the whole lockstep
        timeout for an answer already given (2 s of every fresh stack's first flight)."""
        while not self.node.stopped and time.monotonic() < deadline:
            self._take_commands()  # notes every sender's answer in _seen_seq
            if self._seen_seq >= k:
                return
            self.inbox.wait(min(0.05, max(0.0, deadline - time.monotonic())))

    def _take_realtime_commands(self, answered: set[int]) -> None:
        """Apply every queued command as it came (realtime), noting which frames got answered."""
        for wall, cmd in self._take_commands():
            seq = cmd.header.seq
            if seq < self._episode_first_seq:
                self.stats.stale += 1
                continue
            if seq not in answered:
                self._note_latency(wall, seq)
                answered.add(seq)
                self._last_answered = max(self._last_answered, seq)
            if self._accept(cmd):
                self.stats.commands += 1

    def _run_realtime(self) -> None:
        sim = self.sim
        wall0, sim0 = time.monotonic(), sim.time
        answered: set[int] = set()
        while not self._done():
            pending = self.inbox.take_reset()
            if pending is not None:
                self._apply_reset(pending)
                wall0, sim0 = time.monotonic(), sim.time  # re-base the pacing on the new episode
                continue
            self._take_realtime_commands(answered)
            # advance to the next imu sample (or command poll) or frame, whichever comes first
            n, every = sim.step_index, sim.poll_every
            target = min(sim.next_frame_step(), (n // every + 1) * every)
            sim.advance(target, self._emit)
            lag = (time.monotonic() - wall0) - (sim.time - sim0)
            if lag < 0:
                if self.node.wait(-lag):
                    break
            if sim.is_frame_step():
                prev = sim.frame_seq
                if lag > sim.frame_period:
                    self.stats.frames_dropped += 1
                    self._emit(sim.imu())  # the imu stream keeps its rate
                    self._emit(sim.state())
                else:
                    self._take_realtime_commands(answered)  # answers that came in while we slept
                    self._publish_frame(sim.frame())
                    if prev >= self._episode_first_seq and prev not in answered and prev >= 0:
                        self.stats.misses += 1
                if len(answered) > 1024:
                    answered = {s for s in answered if s > sim.frame_seq - 512}
            if self.face is not None:
                self.face.tick(sim)  # the stand-in autopilot: setpoint in, telemetry out
            self._periodic()


def run_service(sim: Simulator, node: Node, cfg: LoopConfig, face: Px4StandIn | None = None) -> LoopStats:
    """Serve ``sim`` on ``node`` until it stops; returns the loop's counters."""
    return SimService(sim, node, cfg, face).run()
