"""The simulator without any bus: MuJoCo physics + low-level controller + rendered camera.

Drive it in-process (tests, benchmarks, flight experiments)::

    sim = Simulator(camera=CameraConfig(width=640, height=480), seed=0)
    sim.reset(-0.9, -0.5, 2.0, math.radians(18))
    frame = sim.frame()                       # frame at the reset state (Image, Imu, State)
    for _ in range(300):
        cmd = my_controller(frame.image)      # a schemas.Twist, body FLU; or None = keep the last
        frame = sim.step_to_next_frame(cmd)   # physics to the next camera time, then render
    sim.close()

Time: ``sim.time`` is the sim clock (s), used in every header; it never goes backwards (a reset
jumps it forward by one camera period) and frame seqs never restart. The physics timestep divides
the camera period exactly (``sim.dt``, ``sim.steps_per_frame``), frames fall on physics steps.
The Renderer's EGL context is bound to the creating thread: use a Simulator from one thread.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from schemas import (
    CameraInfo,
    Header,
    Image,
    Imu,
    Pose,
    Quaternion,
    RobotInfo,
    State,
    Twist,
    Vector3,
    WorldInfo,
)
from services.common.tag_images import official_tag_image
from services.robot.contract import CommandWatchdog
from services.robot.contract import check_command as contract_check
from services.sim.camera import CameraConfig, SimCamera, mat_to_quat_xyzw
from services.sim.control import GRAVITY, Controller, ControllerGains
from services.sim.distortion import LensMaps
from services.sim.disturbances import Disturbances, Gusts, add_noise
from services.sim.model import (
    BODY_NAME,
    ROBOT_GEOM_GROUP,
    TAG_GEOM_PREFIX,
    QuadParams,
    build_model,
    physics_timestep,
)
from services.sim.render import GrayRenderer
from services.sim.tag_drawing import TagDrawer, TagFace, lit_level
from services.sim.world import World, load_world

log = logging.getLogger("ibvs.sim")

# The robot's description: what the platform can do safely, stated once. Served on robot/info
# (RobotInfo) for the controller, which caps its speed parameters by it; commands beyond it are
# rejected here. 2 m/s is twice the fastest profile (1 m/s); 3.14 rad/s is hector's yaw-rate limit.
WATCHDOG_S = 0.5  # sim seconds without a valid command -> hover
IMU_RATE_HZ = 100.0  # imu samples per sim s between frames (plus one at each frame's stamp)
POLL_RATE_HZ = 100.0  # realtime loop: command intakes per sim s between frames (imu off)
ROBOT_INFO = RobotInfo(name="sim-quadrotor (hector-like, 1.5 kg)", max_speed=2.0, max_yaw_rate=3.14,
                       kind="sim", clock="sim", provides=["state", "reset", "world", "lockstep"],
                       watchdog_s=WATCHDOG_S)
MAX_SPEED = ROBOT_INFO.max_speed  # m/s, norm of the linear command
MAX_YAW_RATE = ROBOT_INFO.max_yaw_rate  # rad/s
# Reset bounds: the body must be above ground and over the 120 m ground plane.
RESET_Z_MIN = 0.05
RESET_Z_MAX = 50.0
RESET_XY_MAX = 50.0


@dataclass
class SimStats:
    frames: int = 0
    physics_steps: int = 0
    commands_accepted: int = 0
    commands_rejected: int = 0
    watchdog_trips: int = 0
    resets: int = 0
    drawn_frames: int = 0  # frames whose tags were drawn without GL (CameraConfig.draw_tags)


@dataclass
class Frame:
    """One camera frame and the samples published since the previous one."""

    image: Image
    imu: Imu  # at the frame's exact stamp
    state: State  # at the frame's exact stamp
    pixels: np.ndarray  # the same image as a (H, W) uint8 array
    imu_samples: list[Imu] = field(default_factory=list)  # between the frames, stamps < frame
    state_samples: list[State] = field(default_factory=list)

    @property
    def seq(self) -> int:
        return self.image.header.seq

    @property
    def stamp(self) -> float:
        return self.image.header.stamp


def check_command(cmd: Twist) -> str | None:
    """Why a (decoded, hence finite) command is beyond the sim's ceiling, or None (the contract's
    one check, :func:`services.robot.contract.check_command`, with :data:`ROBOT_INFO`)."""
    return contract_check(cmd, ROBOT_INFO)


def check_pose(x: float, y: float, z: float, yaw: float) -> str | None:
    """Why a reset pose is invalid, or None."""
    for name, val in (("x", x), ("y", y), ("z", z), ("yaw", yaw)):
        if not isinstance(val, (int, float)) or not math.isfinite(val):
            return f"{name} must be a finite number, got {val!r}"
    if z < RESET_Z_MIN:
        return f"z = {z} m is below ground (minimum {RESET_Z_MIN} m)"
    if z > RESET_Z_MAX:
        return f"z = {z} m is above the {RESET_Z_MAX} m ceiling"
    if abs(x) > RESET_XY_MAX or abs(y) > RESET_XY_MAX:
        return f"(x, y) = ({x}, {y}) m is off the ground plane (|x|, |y| <= {RESET_XY_MAX} m)"
    return None


def _tag_drawer(world: World) -> TagDrawer:
    """The tag drawer for ``world``'s prints and lighting (services.sim.tag_drawing): the ground's
    lit colour converted to gray as the renderer converts GL's RGBA (OpenCV's weights)."""
    amb, dif = world.light.ambient, world.light.diffuse
    rgb = np.array([[[lit_level(c, amb, dif) for c in world.ground.rgb]]], np.uint8)
    ground = int(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)[0, 0])
    prints = {t.id: official_tag_image(t.id, t.family) for t in world.tags}
    return TagDrawer(prints, white=lit_level(1.0, amb, dif), black=0, ground=ground)


class Simulator:
    """Physics, controller and camera. See the module docstring for a usage example.

    ``render=False`` skips the Renderer (controller tests, physics benchmarks): ``frame()`` then
    returns a black image. ``skip_ground_pass=False``: a windowed camera renders its point-sampled
    pass even when the view is ground and tags only (the same pixels, slower; for bench/render.py).
    ``imu_rate_hz``: imu samples between frames (one is always made at each frame's stamp, the one
    the controller uses); 0: none between frames. A small message costs ~0.3 ms of CPU on this
    bus in a flight (publisher, router, subscriber: docs/speed.md), and a 100 Hz imu adds 3-4 of
    them to each 30 Hz frame that no service of the loop uses.
    """

    def __init__(self, world: World | None = None, camera: CameraConfig | None = None,
                 disturbances: Disturbances | None = None, gains: ControllerGains | None = None,
                 quad: QuadParams | None = None, seed: int = 0, dt_max: float = 0.002,
                 imu_rate_hz: float = IMU_RATE_HZ, state_rate_hz: float = 50.0,
                 start: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 0.0),
                 render: bool = True, skip_ground_pass: bool = True) -> None:
        self.world = world if world is not None else load_world()
        self.camera = camera or CameraConfig()
        self.disturbances = disturbances or Disturbances()
        self.quad = quad or QuadParams()
        self.seed = int(seed)
        tag_ids = {t.id for t in self.world.tags}
        for h in self.disturbances.hide:
            if h.tag_id not in tag_ids:
                raise ValueError(f"hide-tag: no tag {h.tag_id} in the world (tags {sorted(tag_ids)})")
        self.dt, self.steps_per_frame = physics_timestep(self.camera.rate_hz, dt_max)
        # imu >= imu_rate_hz and state >= state_rate_hz, on whole physics steps; imu_rate_hz 0: the
        # imu only at the frames' stamps (imu_every 0), the one sample a frame the controller uses
        if not math.isfinite(imu_rate_hz) or imu_rate_hz < 0:
            raise ValueError(f"imu rate {imu_rate_hz} Hz: must be >= 0 (0: at the frames only)")
        self.imu_every = 0 if imu_rate_hz == 0 else max(1, math.floor(1.0 / (imu_rate_hz * self.dt) + 1e-9))
        # the realtime loop takes commands in between every this many steps (the imu's, or 100 Hz)
        self.poll_every = self.imu_every or max(1, math.floor(1.0 / (POLL_RATE_HZ * self.dt) + 1e-9))
        self.state_every = max(1, math.floor(1.0 / (state_rate_hz * self.dt) + 1e-9))
        self.model, self.xml = build_model(self.world, self.camera, self.quad, self.dt)
        self.data = mujoco.MjData(self.model)
        self.cam = SimCamera.from_model(self.model, self.camera)
        self.controller = Controller(quad=self.quad, gains=gains or ControllerGains())
        self.stats = SimStats()
        self._body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, BODY_NAME)
        self._cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, "downward")
        self._tag_geom = {t.id: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM,
                                                  f"{TAG_GEOM_PREFIX}{t.id}") for t in self.world.tags}
        self._t_body_cam = np.array(self.cam.t_body_cam)
        self._r_body_opt = self.cam.R_body_opt
        self._renderer: GrayRenderer | None = None
        # the windowed renderer's ground-only frames (_view_on_ground): the plane's half extent,
        # GL's depth range, and whether the camera can see anything but the ground and the tags
        g = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        self._ground_half = float(min(self.model.geom_size[g][:2]))
        ext = float(self.model.stat.extent)
        self._znear, self._zfar = self.model.vis.map.znear * ext, self.model.vis.map.zfar * ext
        tag_geoms = set(self._tag_geom.values())
        self._plain_world = all(i == g or i in tag_geoms or self.model.geom_group[i] == ROBOT_GEOM_GROUP
                                for i in range(self.model.ngeom))
        self._scene_opt = mujoco.MjvOption()
        self._scene_opt.geomgroup[ROBOT_GEOM_GROUP] = 0  # the camera does not see the airframe
        self._scene_opt.sitegroup[:] = 0  # nor the sites (markers; ~0.1 ms per frame to draw)
        if render:
            rw, rh = self.camera.render_size
            maps = None
            if self.cam.distortion:  # the lens: remap the wider pinhole render (services.sim.distortion)
                maps = LensMaps(self.cam.lens, (self.camera.width, self.camera.height), (rw, rh),
                                self.camera.supersample)
            self._renderer = GrayRenderer(self.model, rh, rw, supersample=self.camera.supersample,
                                         lens_maps=maps, windowed=self.camera.supersample_tags,
                                         skip_ground_pass=skip_ground_pass)
        self._drawer: TagDrawer | None = None
        if render and self.camera.draw_tags and self._plain_world:
            self._drawer = _tag_drawer(self.world)
        self._wind_on = self.disturbances.wind.enabled
        # episode state
        self.episode = -1
        self.frame_seq = -1  # seq of the last frame; monotonic over the whole process
        self._imu_seq = 0
        self._state_seq = 0
        self._t0 = 0.0
        self._n = 0
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._watchdog = CommandWatchdog(WATCHDOG_S)  # in sim time: lockstep stays bit-reproducible
        self.reset(*start, _first=True)

    # -- clock ------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Sim time, s (monotonic over the process)."""
        return self._t0 + self._n * self.dt

    @property
    def episode_time(self) -> float:
        return self._n * self.dt

    @property
    def step_index(self) -> int:
        """Physics steps since the episode began."""
        return self._n

    @property
    def frame_period(self) -> float:
        return self.steps_per_frame * self.dt

    @property
    def watchdog_active(self) -> bool:
        return self._watchdog.tripped

    # -- episode ----------------------------------------------------------------------------------
    def reset(self, x: float, y: float, z: float, yaw: float = 0.0, *, _first: bool = False) -> float:
        """Put the body at (x, y, z) m, world, with ``yaw`` rad, at rest; reset the controller,
        the watchdog and the disturbances' random generators; start a new episode. Raises
        ValueError for an invalid pose. Deterministic (mj_resetData, then the pose). Returns the
        new sim time."""
        why = check_pose(x, y, z, yaw)
        if why is not None:
            raise ValueError(why)
        if not _first:
            # the clock never goes backwards, and the new episode's first frame comes two camera
            # periods after the last frame: a discontinuity that a consumer of the stamps sees
            # (one period, as before, made the step regular when the reset came between frames)
            self._t0 = self.time + 2 * self.frame_period
            self.stats.resets += 1
        self._n = 0
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[0:3] = (x, y, z)
        d.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        self.controller.reset()
        self._cmd = (0.0, 0.0, 0.0, 0.0)
        self._watchdog.reset(self.time)
        self._watchdog_logged = False
        self._gusts = Gusts(self.disturbances.wind, self.seed)
        self._noise_rng = np.random.default_rng(self.seed)
        self.episode += 1
        return self.time

    # -- commands ---------------------------------------------------------------------------------
    def command(self, cmd: Twist) -> bool:
        """Apply a velocity command (body FLU) from now on. Returns False (and counts it) when
        it is beyond the limits: it then never reaches the physics."""
        why = check_command(cmd)
        if why is not None:
            self.stats.commands_rejected += 1
            log.debug("command rejected: %s", why)
            return False
        self._cmd = (cmd.linear.x, cmd.linear.y, cmd.linear.z, cmd.angular.z)
        if self._watchdog.feed(self.time):
            log.info("command received: watchdog released at t=%.3f", self.time)
        self.stats.commands_accepted += 1
        return True

    @property
    def current_command(self) -> tuple[float, float, float, float]:
        """(vx, vy, vz, wz) body FLU actually tracked (zero while the watchdog holds)."""
        return (0.0, 0.0, 0.0, 0.0) if self._watchdog.tripped else self._cmd

    # -- physics ----------------------------------------------------------------------------------
    def _physics_step(self) -> None:
        m, d = self.model, self.data
        was = self._watchdog.tripped
        if self._watchdog.expired(self.time) and not was:
            self.stats.watchdog_trips += 1
            if not self._watchdog_logged:
                self._watchdog_logged = True
                log.warning("watchdog: no valid cmd_vel for %.1f s (t=%.3f, episode %d): hovering",
                            WATCHDOG_S, self.time, self.episode)
        vx, vy, vz, wz = (0.0, 0.0, 0.0, 0.0) if self._watchdog.tripped else self._cmd
        qp = d.qpos.tolist()
        qv = d.qvel.tolist()
        f = self.controller.update((vx, vy, vz), wz, (qp[3], qp[4], qp[5], qp[6]),
                                   (qv[0], qv[1], qv[2]), (qv[3], qv[4], qv[5]), self.dt)
        d.ctrl[:] = f
        if self._wind_on:
            w = self._gusts.step(self.dt)
            c = self.disturbances.wind.drag_coef
            d.xfrc_applied[self._body, 0:3] = (c * (w[0] - qv[0]), c * (w[1] - qv[1]), c * (w[2] - qv[2]))
        mujoco.mj_step(m, d)
        self._n += 1
        self.stats.physics_steps += 1

    def next_frame_step(self) -> int:
        """Episode step index of the next camera frame."""
        return (self._n // self.steps_per_frame + 1) * self.steps_per_frame

    def is_frame_step(self) -> bool:
        return self._n % self.steps_per_frame == 0

    def advance(self, target_step: int, emit: Callable[[Imu | State], None] | None = None) -> None:
        """Step the physics up to episode step ``target_step``, calling ``emit`` with every imu
        and state sample due on the way (not with those at a frame step: :meth:`frame` makes
        them)."""
        spf, ie, se = self.steps_per_frame, self.imu_every, self.state_every
        while self._n < target_step:
            self._physics_step()
            n = self._n
            if emit is not None and n % spf != 0:
                if ie and n % ie == 0:
                    emit(self.imu())
                if n % se == 0:
                    emit(self.state())

    def step_to_next_frame(self, cmd: Twist | None = None) -> Frame:
        """Apply ``cmd`` (None: keep the last), step to the next camera time, render."""
        if cmd is not None:
            self.command(cmd)
        imus: list[Imu] = []
        states: list[State] = []

        def emit(msg: Imu | State) -> None:
            (imus if isinstance(msg, Imu) else states).append(msg)

        self.advance(self.next_frame_step(), emit)
        fr = self.frame()
        fr.imu_samples, fr.state_samples = imus, states
        return fr

    # -- sensors ----------------------------------------------------------------------------------
    def imu(self) -> Imu:
        """Attitude, body rates and specific force at the current step (sim-time stamp)."""
        d = self.data
        qw, qx, qy, qz = d.qpos[3:7].tolist()
        wx, wy, wz = d.qvel[3:6].tolist()
        # specific force = R^T (a - g), with a the last step's acceleration (world)
        ax, ay, az = d.qacc[0:3].tolist()
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, d.qpos[3:7])
        f_world = np.array([ax, ay, az + GRAVITY])
        f_body = r.reshape(3, 3).T @ f_world
        self._imu_seq += 1
        return Imu(header=Header(stamp=self.time, seq=self._imu_seq, frame_id="body"),
                   orientation=Quaternion(x=qx, y=qy, z=qz, w=qw),
                   angular_velocity=Vector3(x=wx, y=wy, z=wz),
                   linear_acceleration=Vector3(x=float(f_body[0]), y=float(f_body[1]), z=float(f_body[2])))

    def body_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_world_body (3,), R_world_body (3, 3)) at the current step."""
        d = self.data
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, d.qpos[3:7])
        return d.qpos[0:3].copy(), r.reshape(3, 3)

    def camera_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(p_world_cam, R_world_opt): optical-frame pose in the world, from the body pose and
        the mount (exact at the current step)."""
        _, _, p_cam, r_world_opt = self._poses()
        return p_cam, r_world_opt

    def _poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_world_body, R_world_body, p_world_cam, R_world_opt) from one read of the body pose."""
        p, r = self.body_pose()
        return p, r, p + r @ self._t_body_cam, r @ self._r_body_opt

    def state(self) -> State:
        """Ground truth at the current step. For tests, recorders and plots only."""
        d = self.data
        x, y, z, qw, qx, qy, qz = d.qpos[0:7].tolist()
        vx, vy, vz, wx, wy, wz = d.qvel[0:6].tolist()
        p_cam, r_cam = self.camera_pose()
        self._state_seq += 1
        return State(header=Header(stamp=self.time, seq=self._state_seq, frame_id="world"),
                     body=Pose(position=Vector3(x=x, y=y, z=z),
                               orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                     linear_velocity=Vector3(x=vx, y=vy, z=vz),
                     angular_velocity=Vector3(x=wx, y=wy, z=wz),
                     camera=Pose(position=Vector3(x=float(p_cam[0]), y=float(p_cam[1]), z=float(p_cam[2])),
                                 orientation=mat_to_quat_xyzw(r_cam)))

    def hidden_tags(self) -> list[int]:
        t = self.episode_time
        return [h.tag_id for h in self.disturbances.hide if h.active(t)]

    def _tag_windows(self, hidden: list[int], poses: tuple[np.ndarray, ...] | None = None
                     ) -> list[tuple[int, int, int, int]]:
        """Pixel windows (x0, y0, x1, y1, end exclusive) around the printed face of every visible
        tag in front of the camera, 4 px wider on each side (the edge fit's profiles and the
        decoder's margin ring stay inside): what ``CameraConfig.supersample_tags`` integrates."""
        return [f.window for f in self._tag_faces(hidden, poses)]

    def _tag_faces(self, hidden: list[int], poses: tuple[np.ndarray, ...] | None = None) -> list[TagFace]:
        """The printed face of every visible tag in front of the camera, in pixels, with its
        window (:meth:`_tag_windows`)."""
        p_body, r_body, p_cam, r_world_opt = poses if poses is not None else self._poses()
        cam = self.cam
        out = []
        for t in self.world.tags:
            if t.id in hidden:
                continue
            k = t.face_size / t.size  # corners of the printed face: the black square's scaled
            ctr = np.array([t.x, t.y, 0.0])
            sq = np.array(t.corners_world())
            face = ctr + (sq - ctr) * np.array([k, k, 0.0])
            face[:, 2] = sq[:, 2]
            if (((face - p_cam) @ r_world_opt[:, 2]) <= cam.fx * 1e-6).any():  # optical z: behind
                continue
            uv = cam.project(face, r_body, p_body)  # pinhole (windowed: no lens)
            u, v = uv.T
            x0, y0 = math.floor(u.min()) - 4, math.floor(v.min()) - 4
            x1, y1 = math.ceil(u.max()) + 5, math.ceil(v.max()) + 5
            if x1 <= 0 or y1 <= 0 or x0 >= cam.width or y0 >= cam.height:
                continue
            out.append(TagFace(t.id, uv, (x0, y0, x1, y1)))
        return out

    def _view_on_ground(self, poses: tuple[np.ndarray, ...] | None = None) -> bool:
        """Whether every pixel's ray meets the ground plane within its extent and the GL depth
        range: then the view is ground and tags only (the world has nothing else; the airframe is
        hidden), which lets a windowed renderer skip its point-sampled pass. The plane's part seen
        is convex, so the image's four corner rays decide (pinhole: windowed has no lens)."""
        if not self._plain_world:
            return False
        _, _, p, r = poses if poses is not None else self._poses()
        cam = self.cam
        u = np.array([-0.5, cam.width - 0.5, -0.5, cam.width - 0.5])
        v = np.array([-0.5, -0.5, cam.height - 0.5, cam.height - 0.5])
        d = r @ np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones(4)])  # (3, 4) world
        if (d[2] >= -1e-9).any():
            return False  # a corner ray at or above the horizon
        t = -p[2] / d[2]  # depth (optical z) of the corner rays' ground points: GL clips by it
        hit = p[:2, None] + t * d[:2]
        return bool((np.abs(hit) <= self._ground_half - 1.0).all()
                    and (t > 2 * self._znear).all() and (t < 0.9 * self._zfar).all())

    def render(self) -> np.ndarray:
        """The camera image at the current step: (H, W) uint8, row 0 = top. Camera noise is
        applied when configured. No side effect on the physics."""
        if self._renderer is None:
            return np.zeros((self.camera.height, self.camera.width), np.uint8)
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)  # kinematics of the CURRENT state (mj_step leaves them one step old)
        r = self._renderer
        hidden = self.hidden_tags()
        poses = self._poses() if r.windowed else None  # once a frame, for the faces and the view
        on_ground = r.windowed and self._view_on_ground(poses)
        if self._drawer is not None and on_ground:
            gray = np.full((self.camera.height, self.camera.width), self._drawer.ground, np.uint8)
            self._drawer.draw(gray, self._tag_faces(hidden, poses))
            self.stats.drawn_frames += 1
        else:
            gray = self._render_gl(hidden, poses, on_ground)
        sigma = self.disturbances.camera_noise_sigma
        if sigma > 0.0:
            return add_noise(gray, sigma, self._noise_rng)
        return gray

    def _render_gl(self, hidden: list[int], poses: tuple[np.ndarray, ...] | None,
                   on_ground: bool) -> np.ndarray:
        r = self._renderer
        assert r is not None
        r.update(self.data, self._cam_id, self._scene_opt)
        if hidden:
            gids = {self._tag_geom[i] for i in hidden}
            scn = r.scene
            for i in range(scn.ngeom):
                g = scn.geoms[i]
                if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and g.objid in gids:
                    g.rgba[3] = 0.0
        if r.windowed:
            return r.render(self._tag_windows(hidden, poses), ground_only=on_ground)
        return r.render()

    def frame(self) -> Frame:
        """Render a camera frame at the current step, with the imu and state at its exact stamp.
        Takes the next frame seq."""
        pixels = self.render()
        self.frame_seq += 1
        self.stats.frames += 1
        hdr = Header(stamp=self.time, seq=self.frame_seq, frame_id="camera_optical")
        img = Image(header=hdr, width=self.camera.width, height=self.camera.height, data=pixels.tobytes())
        return Frame(image=img, imu=self.imu(), state=self.state(), pixels=pixels)

    def discard(self, fr: Frame) -> None:
        """Take back the seqs of ``fr``, the last frame made, which will never be published (the
        pipelined lockstep loop's frame ahead when a reset comes first): frame seqs stay gap-free,
        so a gap is a dropped frame."""
        if fr.seq != self.frame_seq:
            raise ValueError(f"frame {fr.seq} is not the last one made ({self.frame_seq})")
        self.frame_seq -= 1
        self.stats.frames -= 1
        if fr.imu.header.seq == self._imu_seq:
            self._imu_seq -= 1
        if fr.state.header.seq == self._state_seq:
            self._state_seq -= 1

    # -- descriptions -----------------------------------------------------------------------------
    def camera_info(self) -> CameraInfo:
        return self.cam.camera_info(stamp=self.time)

    def world_info(self) -> WorldInfo:
        return self.world.info()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> Simulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
