"""The camera as the controller sees it: intrinsics, lens distortion and the mount, from ``camera/info``.

Never hard-code the mount: it is whatever :class:`schemas.CameraInfo` says. Detected corners are
raw pixels (what the lens saw); :meth:`ControllerCamera.normalize_points` is the one place where
they become undistorted normalized coordinates for every feature set, and
:meth:`ControllerCamera.to_pixel` the way back (the goal's corners shown to clients, raw pixels).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

from schemas import CameraInfo, Point2
from services.common.geometry import Mat3, Vec3, quat_to_matrix
from services.common.lens import Lens

Point = tuple[float, float]


@dataclass(frozen=True, slots=True)
class ControllerCamera:
    """The camera as the controller knows it from ``camera/info`` (the simulator's own model is
    :class:`services.sim.camera.SimCamera`). Intrinsics (pixels, OpenCV pixel-centre convention)
    and the mount: ``R_body_cam`` and ``t_body_cam`` are the pose of the camera optical frame in
    the body FLU frame (p_body = R_body_cam p_cam + t_body_cam)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    R_body_cam: Mat3
    t_body_cam: Vec3
    rate_hz: float | None = None  # nominal frame rate: frame stamps are whole ticks of 1/rate_hz
    distortion_model: str = "plumb_bob"  # schemas.CameraInfo.distortion_model
    distortion: tuple[float, ...] = ()  # its coefficients; () or zeros = a pinhole camera

    @classmethod
    def from_info(cls, info: CameraInfo, *, ignore_distortion: bool = False) -> ControllerCamera:
        """``ignore_distortion``: take the lens for a pinhole (the comparison flights of
        ``ibvs controller --ignore-distortion``; wrong for a real lens)."""
        q = info.mount.orientation
        p = info.mount.position
        n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) ** 0.5
        dist = tuple(float(c) for c in info.distortion)
        return cls(width=info.width, height=info.height, fx=info.fx, fy=info.fy, cx=info.cx,
                   cy=info.cy, R_body_cam=quat_to_matrix(q.x / n, q.y / n, q.z / n, q.w / n),
                   t_body_cam=(p.x, p.y, p.z), rate_hz=info.rate_hz, distortion_model=info.distortion_model,
                   distortion=() if ignore_distortion or not any(dist) else dist)

    @property
    def lens(self) -> Lens:
        return Lens(self.fx, self.fy, self.cx, self.cy, self.distortion_model, self.distortion)

    @property
    def distorted(self) -> bool:
        return any(self.distortion)

    def without_distortion(self) -> ControllerCamera:
        return replace(self, distortion=())

    @staticmethod
    def check(info: CameraInfo) -> str | None:
        """Why ``info`` is not a usable camera (None when it is): guards against a stray or
        corrupted ``camera/info`` wrecking a running goal."""
        q = info.mount.orientation
        n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) ** 0.5
        if not (8 <= info.width <= 16384 and 8 <= info.height <= 16384):
            return f"image size {info.width}x{info.height} out of range"
        if not (1.0 <= info.fx <= 1e5 and 1.0 <= info.fy <= 1e5):
            return f"focal lengths fx={info.fx:g}, fy={info.fy:g} out of range"
        if not (0.0 <= info.cx < info.width and 0.0 <= info.cy < info.height):
            return f"principal point ({info.cx:g}, {info.cy:g}) outside the image"
        if abs(n - 1.0) > 1e-3:
            return f"mount orientation has norm {n:.6g}, not a rotation"
        p = info.mount.position
        if max(abs(p.x), abs(p.y), abs(p.z)) > 10.0:
            return "mount position more than 10 m from the body"
        if any(info.distortion):
            return Lens.from_info(info).problem(info.width, info.height)
        return None

    def normalize_points(self, corners_px: Sequence[Point2]) -> list[Point]:
        """Raw (distorted) pixels -> undistorted normalized image coordinates (thesis eq. 2.6 on
        the ideal pinhole point). Zero distortion: x = (u - cx)/fx, y = (v - cy)/fy, no OpenCV."""
        if not self.distortion:
            cx, cy, fx, fy = self.cx, self.cy, self.fx, self.fy
            return [((c.u - cx) / fx, (c.v - cy) / fy) for c in corners_px]
        xy = self.lens.undistort([(c.u, c.v) for c in corners_px])
        return [(float(x), float(y)) for x, y in xy]

    def normalize(self, u: float, v: float) -> Point:
        """One raw pixel -> undistorted normalized coordinates (see :meth:`normalize_points`)."""
        if not self.distortion:
            return ((u - self.cx) / self.fx, (v - self.cy) / self.fy)
        x, y = self.lens.undistort([(u, v)])[0]
        return (float(x), float(y))

    def to_pixel(self, x: float, y: float) -> Point:
        """Normalized (undistorted) coordinates -> the raw pixel the lens puts them at."""
        if not self.distortion:
            return (self.fx * x + self.cx, self.fy * y + self.cy)
        u, v = self.lens.distort([(x, y)])[0]
        return (float(u), float(v))

    def inside(self, u: float, v: float, margin_px: float = 0.0) -> bool:
        """True when pixel (u, v) lies in the image, at least ``margin_px`` from every border."""
        return (margin_px - 0.5 <= u <= self.width - 0.5 - margin_px
                and margin_px - 0.5 <= v <= self.height - 0.5 - margin_px)
