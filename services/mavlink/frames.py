"""The project's frames <-> MAVLink's, as pure functions.

Project (schemas/messages.py): world ENU-like (x east, y north, z up), body FLU (x forward, y
left, z up); ``Imu.orientation`` is the body(FLU) -> world rotation. MAVLink / PX4 / ArduPilot:
local NED (x north, y east, z down), body FRD (x forward, y right, z down); ``ATTITUDE_QUATERNION``
is body(FRD) -> NED (https://mavlink.io/en/messages/common.html#ATTITUDE_QUATERNION).

Both changes of axes are involutions: A (ENU <-> NED: swap x and y, negate z) and B (FLU <-> FRD:
negate y and z), so R_enu_flu = A R_ned_frd B and R_ned_frd = A R_enu_flu B: one function for
both ways. A vector's FLU <-> FRD change is (x, -y, -z); a yaw rate about up is minus the one about
down.
"""

from __future__ import annotations

import math

Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (w, x, y, z)
Mat = tuple[Vec, Vec, Vec]


def flu_frd(v: Vec) -> Vec:
    """A vector FLU -> FRD or FRD -> FLU (the same map)."""
    return (v[0], -v[1], -v[2])


def quat_to_mat(q: Quat) -> Mat:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def mat_to_quat(r: Mat) -> Quat:
    """Rotation matrix -> unit quaternion (w >= 0), Shepperd's method."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = r
    tr = m00 + m11 + m22
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def swap_frames(q: Quat) -> Quat:
    """body(FRD) -> NED  <->  body(FLU) -> world(ENU): A R B (both directions)."""
    r = quat_to_mat(q)
    # A R: rows x and y swapped, row z negated; (A R) B: columns y and z negated
    ar = (r[1], r[0], (-r[2][0], -r[2][1], -r[2][2]))
    return mat_to_quat(tuple((row[0], -row[1], -row[2]) for row in ar))  # type: ignore[arg-type]


def euler_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    """ZYX Euler angles (R = Rz(yaw) Ry(pitch) Rx(roll)) -> quaternion."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def quat_to_euler(q: Quat) -> Vec:
    """quaternion -> ZYX (roll, pitch, yaw), rad."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def body_to_heading(v: Vec, q_world_body: Quat) -> Vec:
    """A body-frame vector in the heading frame (the body's yaw only): R_z(-yaw) R v."""
    r = quat_to_mat(q_world_body)
    w = tuple(r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2] for i in range(3))
    yaw = math.atan2(r[1][0], r[0][0])
    c, s = math.cos(yaw), math.sin(yaw)
    return (c * w[0] + s * w[1], -s * w[0] + c * w[1], w[2])


def velocity_setpoint(linear: Vec, yaw_rate: float, frame_id: str,
                      q_world_body: Quat | None) -> tuple[Vec, float]:
    """A Twist (FLU of ``frame_id``: 'heading' or 'body') -> PX4's MAV_FRAME_BODY_NED velocity and
    yaw rate: (vx forward, vy right, vz down) m/s in the heading frame, yaw rate rad/s about down.

    The heading frame (yaw only) is what the controller's ``heading`` Twist, the sim's velocity
    loop and the stand-in autopilot take; a ``body`` Twist is first rotated into it by the latest
    attitude (tilt), when one is known. MAVLink defines a BODY_NED velocity as body FRD
    (https://mavlink.io/en/messages/common.html#MAV_FRAME_BODY_NED); whether PX4 rotates it by
    the full attitude or the yaw only was not checked against its source here: the two differ by
    the tilt (a few degrees while servoing). docs/mavlink.md, "Frames and signs"."""
    if frame_id == "body" and q_world_body is not None:
        linear = body_to_heading(linear, q_world_body)
    return flu_frd(linear), -yaw_rate
