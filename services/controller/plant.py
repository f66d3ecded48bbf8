"""A small kinematic quadrotor + camera + tag model, for tests, the bench and in-process tuning.

Not the simulator: no physics, no rendering. The body tracks the commanded velocity (taken in
the heading frame like the sim's velocity loop, or in the tilted body frame with
``cmd_frame="body"``) with a first-order lag; optionally it tilts like a
quadrotor (pitch = atan(a_forward / g), roll = -atan(a_left / g)) so that attitude compensation
has something to compensate. Tag corners are projected analytically with the pinhole model.

World frame z up; a tag with yaw 0 has the top of its print toward world +x (as in the sim), so
a robot with yaw 0 sees it upright.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from schemas import CameraInfo, Header, Imu, Point2, Pose, Quaternion, TagDetection, TagDetections, Vector3
from services.common.frames import R_WORLD_TAG0_F
from services.common.geometry import (
    Mat3,
    Vec3,
    matmul,
    matrix_to_quat,
    matvec,
    quat_to_matrix,
    rot_x,
    rot_y,
    rot_z,
    transpose,
)

G = 9.81
# optical x = image right = body -y, optical y = image down = body -x, optical z = body -z
R_BODY_CAM_DOWN: Mat3 = ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0))
# tag x = right of the print, y = toward its bottom, z = into the ground; yaw 0: top toward +x
R_WORLD_TAG0: Mat3 = R_WORLD_TAG0_F


def camera_info(width: int = 640, height: int = 480, hfov_deg: float = 100.0,
                mount_z: float = -0.035, rate_hz: float = 30.0) -> CameraInfo:
    """hector's downward camera (640x480, 100 deg hfov, fx = fy ~ 268.5), mounted below the body."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    qx, qy, qz, qw = matrix_to_quat(R_BODY_CAM_DOWN)
    return CameraInfo(header=Header(stamp=0.0, seq=0, frame_id="camera_optical"), width=width,
                      height=height, fx=fx, fy=fx, cx=width / 2.0 - 0.5, cy=height / 2.0 - 0.5,
                      mount=Pose(position=Vector3(z=mount_z),
                                 orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
                      rate_hz=rate_hz)


@dataclass
class Tag:
    id: int = 0
    size: float = 0.2
    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    family: str = "36h11"

    def corners_world(self) -> list[Vec3]:
        R = matmul(rot_z(self.yaw), R_WORLD_TAG0)
        h = self.size / 2.0
        out = []
        for P in ((-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0)):  # TL, TR, BR, BL
            X = matvec(R, P)
            out.append((X[0] + self.x, X[1] + self.y, X[2]))
        return out


@dataclass
class KinematicPlant:
    """Body pose (x, y, z, yaw) in the world, velocity tracking with lag ``tau`` s."""

    x: float = 0.0
    y: float = 0.0
    z: float = 1.0
    yaw: float = 0.0
    tau: float = 0.15
    tau_yaw: float = 0.1
    tilt: bool = False
    info: CameraInfo = field(default_factory=camera_info)
    tags: list[Tag] = field(default_factory=lambda: [Tag()])
    noise_px: float = 0.0
    seed: int = 0
    substeps: int = 10
    t: float = 0.0
    seq: int = 0
    hidden: bool = False
    v_world: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    wz: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    cmd_frame: str = "heading"

    def __post_init__(self) -> None:
        self.rng = random.Random(self.seed)
        q = self.info.mount.orientation
        self.R_bc = quat_to_matrix(q.x, q.y, q.z, q.w)
        p = self.info.mount.position
        self.t_bc = (p.x, p.y, p.z)

    @property
    def R_world_body(self) -> Mat3:
        return matmul(rot_z(self.yaw), matmul(rot_y(self.pitch), rot_x(self.roll)))

    def camera_pose(self) -> tuple[Mat3, Vec3]:
        R_wb = self.R_world_body
        off = matvec(R_wb, self.t_bc)
        return matmul(R_wb, self.R_bc), (self.x + off[0], self.y + off[1], self.z + off[2])

    def imu(self) -> Imu:
        qx, qy, qz, qw = matrix_to_quat(self.R_world_body)
        return Imu(header=Header(stamp=self.t, seq=self.seq, frame_id="body"),
                   orientation=Quaternion(x=qx, y=qy, z=qz, w=qw), angular_velocity=Vector3(z=self.wz))

    def detections(self) -> TagDetections:
        """The tags in view, corners projected (+ Gaussian pixel noise)."""
        info = self.info
        R_wc, p_c = self.camera_pose()
        R_cw = transpose(R_wc)
        dets = []
        for tag in ([] if self.hidden else self.tags):
            px = []
            ok = True
            for P in tag.corners_world():
                X, Y, Z = matvec(R_cw, (P[0] - p_c[0], P[1] - p_c[1], P[2] - p_c[2]))
                if Z <= 0.05:
                    ok = False
                    break
                u = info.fx * X / Z + info.cx + (self.rng.gauss(0.0, self.noise_px) if self.noise_px else 0.0)
                v = info.fy * Y / Z + info.cy + (self.rng.gauss(0.0, self.noise_px) if self.noise_px else 0.0)
                if not (-0.5 <= u <= info.width - 0.5 and -0.5 <= v <= info.height - 0.5):
                    ok = False
                    break
                px.append((u, v))
            if not ok:
                continue
            cu = sum(p[0] for p in px) / 4.0
            cv = sum(p[1] for p in px) / 4.0
            dets.append(TagDetection(id=tag.id, family=tag.family,  # type: ignore[arg-type]
                                     corners=[Point2(u=u, v=v) for u, v in px],
                                     center=Point2(u=cu, v=cv), decision_margin=50.0))
        return TagDetections(header=Header(stamp=self.t, seq=self.seq, frame_id="camera_optical"),
                             detections=dets, image_width=info.width, image_height=info.height)

    def advance(self, v_body: Vec3, wz: float, dt: float) -> None:
        """Track the body-frame command for ``dt`` s, then move to the next frame (seq + 1)."""
        h = dt / self.substeps
        for _ in range(self.substeps):
            # the linear command is taken in the heading frame (as the sim's velocity loop does)
            vc = matvec(rot_z(self.yaw) if self.cmd_frame == "heading" else self.R_world_body, v_body)
            a = [(vc[i] - self.v_world[i]) / self.tau for i in range(3)]
            for i in range(3):
                self.v_world[i] += a[i] * h
            self.wz += (wz - self.wz) * h / self.tau_yaw
            self.x += self.v_world[0] * h
            self.y += self.v_world[1] * h
            self.z += self.v_world[2] * h
            self.yaw += self.wz * h
            if self.tilt:
                c, s = math.cos(self.yaw), math.sin(self.yaw)
                a_fwd = c * a[0] + s * a[1]
                a_left = -s * a[0] + c * a[1]
                self.pitch = math.atan2(a_fwd, G)
                self.roll = -math.atan2(a_left, G)
        self.t += dt
        self.seq += 1
