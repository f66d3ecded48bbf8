"""Downward camera: configuration, and intrinsics/mount DERIVED FROM THE COMPILED MODEL.

The MJCF camera looks down with image-up = body +x (forward) and image-right = body -y
(``xyaxes="0 -1 0 1 0 0"``). MuJoCo's camera frame is x right, y up, looking along -z; the
optical frame (x right, y down, z forward) is ``R_body_opt = R_body_mjcam @ diag(1, -1, -1)``.
Intrinsics (OpenCV pixel-centre convention): ``fx = fy = (H/2) / tan(fovy/2)``,
``cx = W/2 - 0.5``, ``cy = H/2 - 0.5``.

A distorted lens (``CameraConfig.distortion``): GL renders a wider pinhole image with the same
focal length (``render_size``, ``render_fovy_deg``: the undistorted extent of the distorted
image's border, plus a 2 px margin, so the distorted image has no black borders), and
:mod:`services.sim.distortion` remaps it to the W x H image the lens makes. ``--fov`` stays the
pinhole field of view of the lens' focal length, f = (W/2) / tan(fov/2); a barrel lens sees more.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from schemas import CameraInfo, Header, Pose, Quaternion, Vector3
from services.common.lens import Lens

CAMERA_NAME = "downward"
# The sim camera's pixels integrate over their area (2 x 2 points), in windows around the tags: a
# sensor's pixel, for no more render time than GL's point sampling (docs/validation.md)
DEFAULT_SUPERSAMPLE = 2


@dataclass(frozen=True)
class CameraConfig:
    """What the user chooses; everything else is computed from the compiled model."""

    width: int = 640
    height: int = 480
    fov_deg: float = 100.0  # horizontal field of view (hector's downward_cam)
    rate_hz: float = 30.0
    mount_z: float = -0.035  # optical centre below the body centre, m (body frame)
    znear: float = 0.01  # m; the near clip plane
    # Pixel-area integration: render S x S points per pixel and average them (box filter), as a
    # real sensor's pixel integrates the light over its area. 1 = point-sampled (GL's default):
    # an edge's rendered profile is then aliased and axis-aligned tag edges lock to the pixel
    # grid (corner error up to +-0.06 px at yaw 0, depending on the sub-pixel position); 2 cuts
    # that to <= 0.017 px (docs/validation.md). None: the default, DEFAULT_SUPERSAMPLE on a pinhole
    # camera, 1 with ``distortion`` (the lens remaps the whole frame: 2 would cost ~4x the render).
    supersample: int | None = None
    # With supersample S > 1: integrate over the pixel area only in windows around the tags (the
    # printed face plus a 4 px margin), the rest of the frame point-sampled: the detector sees the
    # same tag pixels as with the whole frame supersampled, for one 1x render (skipped when the
    # view is ground and tags only) plus the tags' area at S^2 (services.sim.render, windowed):
    # at 640x480 no more than the point-sampled camera. False: the whole frame at S^2 (~3.5x the
    # render). A pinhole camera only (not with ``distortion``). None: the default, True when S > 1
    # on a pinhole camera.
    supersample_tags: bool | None = None
    # With supersample_tags, a frame whose whole view is ground and tags has its tag windows drawn
    # without GL (services.sim.tag_drawing: each print warped onto DRAW_POINTS x DRAW_POINTS points a
    # pixel, whatever ``supersample``): as accurate as GL's 2x2 points at yaw 0 and more at yaw 45,
    # for about half the render's CPU. False: GL renders them (``supersample`` points). None: the
    # default, True with supersample_tags.
    draw_tags: bool | None = None
    # The lens (schemas.CameraInfo.distortion_model and its coefficients); () = a pinhole camera.
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        why = self.lens().problem(self.width, self.height)  # also: a wrong model or count
        if why is not None:  # before anything is built
            raise ValueError(why)
        lens = any(self.distortion)
        if self.supersample is None:  # the defaults (frozen: set once, here)
            object.__setattr__(self, "supersample", 1 if lens else DEFAULT_SUPERSAMPLE)
        if self.supersample_tags is None:
            object.__setattr__(self, "supersample_tags", self.supersample > 1 and not lens)
        if self.draw_tags is None:
            object.__setattr__(self, "draw_tags", bool(self.supersample_tags))
        if self.draw_tags and not self.supersample_tags:
            raise ValueError("draw_tags: with supersample_tags only (the tags' windows are what it draws)")
        if not (1 <= self.supersample <= 4):
            raise ValueError(f"supersample {self.supersample}: must be 1..4")
        if self.supersample_tags and self.supersample > 1 and lens:
            raise ValueError("supersample_tags: a pinhole camera only (the lens remaps the whole frame)")
        if not (8 <= self.width <= 8192 and 8 <= self.height <= 8192):
            raise ValueError(f"camera size {self.width}x{self.height}: each side must be in 8..8192")
        if not (1.0 <= self.fov_deg <= 170.0):
            raise ValueError(f"fov {self.fov_deg} deg: must be in 1..170")
        if not (0.1 <= self.rate_hz <= 1000.0):
            raise ValueError(f"camera rate {self.rate_hz} Hz: must be in 0.1..1000")

    @property
    def fovy_deg(self) -> float:
        """Vertical fov from the horizontal one and the aspect ratio (MuJoCo takes fovy)."""
        t = math.tan(math.radians(self.fov_deg) / 2) * self.height / self.width
        return math.degrees(2 * math.atan(t))

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def focal_px(self) -> float:
        """fx = fy of the lens, pixels (the pinhole focal length of ``fov_deg``)."""
        return (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)

    def lens(self) -> Lens:
        """The published camera model (intrinsics as :class:`SimCamera` derives them)."""
        coeffs = tuple(float(c) for c in self.distortion) if any(self.distortion) else ()
        return Lens(self.focal_px, self.focal_px, self.width / 2 - 0.5, self.height / 2 - 0.5,
                    self.distortion_model, coeffs)

    @property
    def render_size(self) -> tuple[int, int]:
        """(width, height) of the pinhole image GL renders (before supersampling): the camera's
        own without distortion; with it, wide enough to cover the distorted image (even sizes, so
        the principal point stays at the centre)."""
        return _render_extent(self)[:2]

    @property
    def render_fovy_deg(self) -> float:
        return _render_extent(self)[2]


@functools.cache  # a frozen config: computed once (undistorts the border)
def _render_extent(cfg: CameraConfig) -> tuple[int, int, float]:
    lens = cfg.lens()
    if lens.is_pinhole:
        return cfg.width, cfg.height, cfg.fovy_deg
    # the border of the image: the outer edges of the outer pixels, -0.5 .. W - 0.5 (and H)
    u = np.linspace(-0.5, cfg.width - 0.5, 200)
    v = np.linspace(-0.5, cfg.height - 0.5, 200)
    lo_u, hi_u, lo_v, hi_v = (np.full(200, c) for c in (-0.5, cfg.width - 0.5, -0.5, cfg.height - 0.5))
    border = np.concatenate([np.column_stack([u, lo_v]), np.column_stack([u, hi_v]),
                             np.column_stack([lo_u, v]), np.column_stack([hi_u, v])])
    why = lens.problem(cfg.width, cfg.height)
    if why is not None:
        raise ValueError(why)
    xy = lens.undistort(border)
    f = lens.fx
    half_w = math.ceil(f * float(np.abs(xy[:, 0]).max()) + 2.0)  # +2 px: bilinear taps stay inside
    half_h = math.ceil(f * float(np.abs(xy[:, 1]).max()) + 2.0)
    fovy = math.degrees(2 * math.atan(half_h / f))
    if fovy > 170.0 or 2 * math.degrees(math.atan(half_w / f)) > 170.0:
        raise ValueError(f"distortion {cfg.distortion_model} {list(cfg.distortion)}: the lens sees more "
                         f"than 170 deg, which no pinhole render can cover")
    return 2 * half_w, 2 * half_h, fovy


def quat_wxyz_to_mat(q: tuple[float, float, float, float] | np.ndarray) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def mat_to_quat_xyzw(r: np.ndarray) -> Quaternion:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=float).reshape(9))
    return Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))


OPT_FROM_MJCAM = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class SimCamera:
    """The simulator's camera: pinhole model and mount read back from the compiled MuJoCo model
    (never typed twice); what it renders with and publishes as ``camera/info``. The controller's
    view of the same camera is :class:`services.controller.camera.ControllerCamera`."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    t_body_cam: tuple[float, float, float]  # optical centre in the body frame, m
    r_body_opt: tuple[tuple[float, float, float], ...]  # optical axes (columns) in the body frame
    rate_hz: float
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = ()  # () = pinhole

    @classmethod
    def from_model(cls, model: mujoco.MjModel, cfg: CameraConfig, name: str = CAMERA_NAME) -> SimCamera:
        cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
        if cid < 0:
            raise ValueError(f"no camera {name!r} in the model")
        fovy = math.radians(float(model.cam_fovy[cid]))
        f = (cfg.render_size[1] / 2) / math.tan(fovy / 2)  # the render's = the lens' focal length
        r_body_mjcam = quat_wxyz_to_mat(model.cam_quat[cid])
        r_body_opt = r_body_mjcam @ OPT_FROM_MJCAM
        return cls(width=cfg.width, height=cfg.height, fx=f, fy=f, cx=cfg.width / 2 - 0.5,
                   cy=cfg.height / 2 - 0.5,
                   t_body_cam=tuple(float(v) for v in model.cam_pos[cid]),  # type: ignore[arg-type]
                   r_body_opt=tuple(tuple(float(v) for v in row) for row in r_body_opt),
                   rate_hz=cfg.rate_hz, distortion_model=cfg.distortion_model, distortion=cfg.lens().coeffs)

    @property
    def lens(self) -> Lens:
        return Lens(self.fx, self.fy, self.cx, self.cy, self.distortion_model, self.distortion)

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def R_body_opt(self) -> np.ndarray:  # noqa: N802
        return np.array(self.r_body_opt)

    def mount(self) -> Pose:
        t = self.t_body_cam
        return Pose(position=Vector3(x=t[0], y=t[1], z=t[2]), orientation=mat_to_quat_xyzw(self.R_body_opt))

    def camera_info(self, stamp: float = 0.0, seq: int = 0) -> CameraInfo:
        return CameraInfo(header=Header(stamp=stamp, seq=seq, frame_id="camera_optical"),
                          width=self.width, height=self.height, fx=self.fx, fy=self.fy, cx=self.cx,
                          cy=self.cy, distortion_model=self.distortion_model,  # type: ignore[arg-type]
                          distortion=list(self.distortion) or [0.0] * 5, mount=self.mount(),
                          rate_hz=self.rate_hz)

    def project(self, p_world: np.ndarray, r_world_body: np.ndarray, p_world_body: np.ndarray) -> np.ndarray:
        """Projection of world points (N x 3) to raw pixels (N x 2) for a body pose, through the lens."""
        r_world_opt = r_world_body @ self.R_body_opt
        p_world_cam = p_world_body + r_world_body @ np.array(self.t_body_cam)
        p_opt = (np.asarray(p_world, dtype=float) - p_world_cam) @ r_world_opt  # = R^T (p - t)
        uv = p_opt[:, :2] / p_opt[:, 2:3]
        if self.distortion:
            return self.lens.distort(uv)
        return np.column_stack([self.fx * uv[:, 0] + self.cx, self.fy * uv[:, 1] + self.cy])
