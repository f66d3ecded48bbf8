"""Attitude compensation: a virtual level camera (the thesis' stated limitation, its ref. [46]).

A tilting quadrotor rotates its camera by roll and pitch; the features then move with wx, wy,
which the 4-DOF law (L' = -I4, thesis eq. 4.3) ignores. We rotate the normalized image points
from the real camera {C} onto a virtual camera {V} with the same optical centre and mount but
hanging from a *level* body frame {L} (the body's heading only):

    R_world_body = Rz(yaw) R_tilt           (ZYX split: R_tilt = Ry(pitch) Rx(roll))
    d_V = R_body_cam^T R_tilt R_body_cam d_C   for a ray d_C = (x, y, 1)

The law then runs in {V}; its velocity, transformed into {L} by the mount, is turned into the
real body frame by R_tilt^T (``cmd_frame: body``) or published as is (``cmd_frame: heading``,
the default: the sim's velocity loop, like hector's, takes the linear command in the heading
frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from services.common.geometry import IDENTITY, Mat3, matmul, quat_to_matrix, rot_z, transpose, yaw_of

from .camera import Point


@dataclass(frozen=True, slots=True)
class LevelingRotation:
    """``R_v_c`` rotates rays of the real camera into the virtual level camera;
    ``R_tilt`` (level body -> body) is the tilt of the body below its heading frame."""

    R_v_c: Mat3
    R_tilt: Mat3


NO_TILT = LevelingRotation(R_v_c=IDENTITY, R_tilt=IDENTITY)


def tilt_of(q_world_body: Sequence[float]) -> Mat3:
    """R_tilt = Rz(yaw)^T R_world_body: the roll and pitch part of the body attitude."""
    R_wb = quat_to_matrix(*q_world_body)
    return matmul(rot_z(-yaw_of(R_wb)), R_wb)


def leveling_rotation(q_world_body: Sequence[float], R_body_cam: Mat3) -> LevelingRotation:
    """The rotation onto the virtual level camera for an IMU attitude (x, y, z, w)."""
    R_tilt = tilt_of(q_world_body)
    R_v_c = matmul(matmul(transpose(R_body_cam), R_tilt), R_body_cam)
    return LevelingRotation(R_v_c=R_v_c, R_tilt=R_tilt)


def level_points(pts: Sequence[Point], R_v_c: Mat3) -> list[Point]:
    """Normalized points of the real camera -> normalized points of the virtual level camera."""
    (a, b, c), (d, e, f), (g, h, i) = R_v_c
    out: list[Point] = []
    for x, y in pts:
        X = a * x + b * y + c
        Y = d * x + e * y + f
        Z = g * x + h * y + i
        if Z <= 1e-9:
            raise ValueError("ray behind the virtual camera (tilt beyond 90 deg)")
        out.append((X / Z, Y / Z))
    return out
