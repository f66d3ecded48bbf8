"""The camera as the controller sees it: pinhole intrinsics and the mount, from ``camera/info``.

Never hard-code the mount: it is whatever :class:`schemas.CameraInfo` says.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas import CameraInfo
from services.common.geometry import Mat3, Vec3, quat_to_matrix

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

    @classmethod
    def from_info(cls, info: CameraInfo) -> ControllerCamera:
        q = info.mount.orientation
        p = info.mount.position
        n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) ** 0.5
        return cls(width=info.width, height=info.height, fx=info.fx, fy=info.fy, cx=info.cx,
                   cy=info.cy, R_body_cam=quat_to_matrix(q.x / n, q.y / n, q.z / n, q.w / n),
                   t_body_cam=(p.x, p.y, p.z), rate_hz=info.rate_hz)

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
        return None

    def normalize(self, u: float, v: float) -> Point:
        """Pixel -> normalized image coordinates x = (u - cx)/fx, y = (v - cy)/fy (thesis eq. 2.6)."""
        return ((u - self.cx) / self.fx, (v - self.cy) / self.fy)

    def to_pixel(self, x: float, y: float) -> Point:
        return (self.fx * x + self.cx, self.fy * y + self.cy)

    def inside(self, u: float, v: float, margin_px: float = 0.0) -> bool:
        """True when pixel (u, v) lies in the image, at least ``margin_px`` from every border."""
        return (margin_px - 0.5 <= u <= self.width - 0.5 - margin_px
                and margin_px - 0.5 <= v <= self.height - 0.5 - margin_px)
