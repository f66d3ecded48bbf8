"""The low-level controller: what ``cmd_vel`` meant to hector_quadrotor, as pure functions.

Cascade, evaluated at every physics step (plain floats: numpy is ~15x slower for this size)::

    velocity command (body FLU, vx vy vz wz)
      -> velocity loop (P, optional I)          -> desired acceleration, world
      -> attitude and thrust (tilt limit)       -> roll, pitch, collective thrust
      -> attitude / yaw-rate loop               -> body torques
      -> mixer                                  -> four rotor thrusts (clamped)

The linear command is taken in the gravity-aligned HEADING frame (body yaw only, hector's
``base_stabilized``): at zero tilt that is the body FLU frame, and a tilt never turns a horizontal
command into a vertical one. A P-only velocity loop is the default: hector's PI (P 2, I 1)
overshoots a step by ~21 %, which hurts visual servoing (measured on this model: a 0.2 m/s vx
step overshoots 21 % with a 0.53 s rise under hector's PI, 0.5 % under P only).

Wind is rejected by a disturbance observer instead of an integrator (``dob_tau``): the external
acceleration is what the measured velocity change has beyond what the applied thrust at the
measured attitude explains, low-passed with ``dob_tau`` and subtracted from the acceleration
command. It is zero without a disturbance, so a step response stays the P loop's (no integrator
wind-up, no overshoot), while constant wind no longer leaves the P loop's drift (~0.02 m/s at
0.3 m/s wind) and gusts slower than ``dob_tau`` are mostly cancelled. A real drone's velocity
controller does the same from its accelerometer (PX4's integrator or an observer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.sim.model import QuadParams

GRAVITY = 9.81


@dataclass(frozen=True)
class ControllerGains:
    kp_xy: float = 2.5  # 1/s, horizontal velocity loop (3.0 overshoots a step by 9 %)
    ki_xy: float = 0.0
    kp_z: float = 5.0  # 1/s, vertical velocity loop
    ki_z: float = 0.0
    kp_att: float = 100.0  # 1/s^2, roll/pitch (x inertia: a torque)
    kd_att: float = 20.0  # 1/s
    kp_yaw_rate: float = 5.0  # 1/s
    tilt_max: float = 0.785  # rad, hector's limit
    a_z_min: float = -0.7 * GRAVITY  # m/s^2: never command free fall
    a_z_max: float = 1.0 * GRAVITY
    i_limit: float = 2.0  # m/s^2: anti-windup clamp of the integral terms
    yaw_rate_max: float = 3.14  # rad/s
    dob_tau: float = 0.05  # s, low-pass of the disturbance observer; 0 = off (P-only, drifts in wind)
    dob_limit: float = 3.0  # m/s^2: bound of the estimated external acceleration per axis


@dataclass
class ControllerState:
    """The integrators (only used with ki > 0) and the disturbance observer's state."""

    i_x: float = 0.0
    i_y: float = 0.0
    i_z: float = 0.0
    # estimated external acceleration, world (m/s^2)
    d_x: float = 0.0
    d_y: float = 0.0
    d_z: float = 0.0
    # previous step: measured velocity and the acceleration its applied thrust gave (world)
    prev: tuple[float, float, float, float, float, float] | None = None

    def reset(self) -> None:
        self.i_x = self.i_y = self.i_z = 0.0
        self.d_x = self.d_y = self.d_z = 0.0
        self.prev = None


def observe_disturbance(st: ControllerState, v_world: tuple[float, float, float], dt: float,
                        gains: ControllerGains) -> None:
    """Update the external-acceleration estimate from the velocity change since the previous
    step and the thrust applied then (``st.prev``)."""
    if gains.dob_tau <= 0.0 or st.prev is None or dt <= 0.0:
        return
    vx0, vy0, vz0, ax0, ay0, az0 = st.prev
    a = dt / (gains.dob_tau + dt)
    lim = gains.dob_limit
    st.d_x = clamp(st.d_x + a * ((v_world[0] - vx0) / dt - ax0 - st.d_x), -lim, lim)
    st.d_y = clamp(st.d_y + a * ((v_world[1] - vy0) / dt - ay0 - st.d_y), -lim, lim)
    st.d_z = clamp(st.d_z + a * ((v_world[2] - vz0) / dt - az0 - st.d_z), -lim, lim)


@dataclass(frozen=True)
class AttitudeTarget:
    roll: float  # rad, heading frame (ZYX Euler)
    pitch: float  # rad
    yaw_rate: float  # rad/s
    thrust: float  # N, collective along body z


def clamp(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def euler_zyx(qw: float, qx: float, qy: float, qz: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a body->world quaternion, R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
    pitch = math.asin(clamp(2.0 * (qw * qy - qz * qx), -1.0, 1.0))
    yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def velocity_loop(cmd_v_heading: tuple[float, float, float], cmd_wz: float,
                  v_world: tuple[float, float, float], yaw: float, r33: float,
                  gains: ControllerGains, st: ControllerState, dt: float, mass: float) -> AttitudeTarget:
    """Velocity command (heading frame) -> attitude target and collective thrust.

    ``r33`` is the world-z component of the body z axis (cos of the tilt): the thrust is divided
    by it so that a tilted vehicle still holds its height (hector's load-factor compensation).
    """
    c, s = math.cos(yaw), math.sin(yaw)
    # velocity error in the heading frame
    vhx = c * v_world[0] + s * v_world[1]
    vhy = -s * v_world[0] + c * v_world[1]
    ex, ey, ez = cmd_v_heading[0] - vhx, cmd_v_heading[1] - vhy, cmd_v_heading[2] - v_world[2]
    if gains.ki_xy > 0.0:
        lim = gains.i_limit / gains.ki_xy
        st.i_x = clamp(st.i_x + ex * dt, -lim, lim)
        st.i_y = clamp(st.i_y + ey * dt, -lim, lim)
    if gains.ki_z > 0.0:
        st.i_z = clamp(st.i_z + ez * dt, -gains.i_limit / gains.ki_z, gains.i_limit / gains.ki_z)
    # disturbance feed-forward (zero with the observer off), heading frame
    dhx = c * st.d_x + s * st.d_y
    dhy = -s * st.d_x + c * st.d_y
    ax = gains.kp_xy * ex + gains.ki_xy * st.i_x - dhx
    ay = gains.kp_xy * ey + gains.ki_xy * st.i_y - dhy
    az = clamp(gains.kp_z * ez + gains.ki_z * st.i_z - st.d_z, gains.a_z_min, gains.a_z_max)
    gz = GRAVITY + az
    # tilt limit: scale the horizontal acceleration so that atan(|a_h| / (g + a_z)) <= tilt_max
    a_h = math.hypot(ax, ay)
    a_h_max = gz * math.tan(gains.tilt_max)
    if a_h > a_h_max:
        k = a_h_max / a_h
        ax, ay = ax * k, ay * k
    # body z along (ax, ay, gz) in the heading frame: R = Ry(pitch) Rx(roll) gives
    # z_body = (cos r sin p, -sin r, cos r cos p)
    pitch = math.atan2(ax, gz)
    roll = math.atan2(-ay, math.hypot(ax, gz))
    thrust = mass * gz / max(r33, math.cos(gains.tilt_max))
    return AttitudeTarget(roll=roll, pitch=pitch,
                          yaw_rate=clamp(cmd_wz, -gains.yaw_rate_max, gains.yaw_rate_max), thrust=thrust)


def attitude_loop(target: AttitudeTarget, roll: float, pitch: float, w_body: tuple[float, float, float],
                  gains: ControllerGains, inertia: tuple[float, float, float]) -> tuple[float, float, float]:
    """Attitude target -> body torques (N m): PD on roll/pitch, P on the yaw rate."""
    tx = inertia[0] * (gains.kp_att * (target.roll - roll) - gains.kd_att * w_body[0])
    ty = inertia[1] * (gains.kp_att * (target.pitch - pitch) - gains.kd_att * w_body[1])
    tz = inertia[2] * gains.kp_yaw_rate * (target.yaw_rate - w_body[2])
    return tx, ty, tz


@dataclass(frozen=True)
class Mixer:
    """Collective thrust and body torques -> rotor thrusts, by the inverse of the allocation
    matrix (computed once from the airframe)."""

    inv: tuple[tuple[float, float, float, float], ...]
    f_max: float

    @classmethod
    def from_params(cls, quad: QuadParams) -> Mixer:
        import numpy as np  # once, at construction only

        rows = [[1.0] * 4, [p[1] for p in quad.rotor_positions()],
                [-p[0] for p in quad.rotor_positions()],
                [s * quad.drag_torque_coef for s in quad.rotor_spin()]]
        inv = np.linalg.inv(np.array(rows))
        return cls(inv=tuple(tuple(float(v) for v in row) for row in inv), f_max=quad.rotor_max_thrust)

    def __call__(self, thrust: float, torques: tuple[float, float, float]) -> tuple[float, ...]:
        u = (thrust, torques[0], torques[1], torques[2])
        fm = self.f_max
        out = []
        for row in self.inv:
            f = row[0] * u[0] + row[1] * u[1] + row[2] * u[2] + row[3] * u[3]
            out.append(0.0 if f < 0.0 else fm if f > fm else f)
        return tuple(out)


@dataclass
class Controller:
    """The whole cascade with its state. ``update`` maps one command and the measured state to
    the four rotor thrusts (N)."""

    quad: QuadParams = field(default_factory=QuadParams)
    gains: ControllerGains = field(default_factory=ControllerGains)
    state: ControllerState = field(default_factory=ControllerState)

    def __post_init__(self) -> None:
        self.mixer = Mixer.from_params(self.quad)

    def reset(self) -> None:
        self.state.reset()

    def update(self, cmd_v_heading: tuple[float, float, float], cmd_wz: float,
               q_world_body_wxyz: tuple[float, float, float, float], v_world: tuple[float, float, float],
               w_body: tuple[float, float, float], dt: float) -> tuple[float, ...]:
        qw, qx, qy, qz = q_world_body_wxyz
        roll, pitch, yaw = euler_zyx(qw, qx, qy, qz)
        r33 = 1.0 - 2.0 * (qx * qx + qy * qy)
        st = self.state
        observe_disturbance(st, v_world, dt, self.gains)
        target = velocity_loop(cmd_v_heading, cmd_wz, v_world, yaw, r33, self.gains, st, dt,
                               self.quad.mass)
        torques = attitude_loop(target, roll, pitch, w_body, self.gains, self.quad.inertia)
        f = self.mixer(target.thrust, torques)
        if self.gains.dob_tau > 0.0:
            # the acceleration the applied (clamped) thrust gives at this attitude, world
            k = (f[0] + f[1] + f[2] + f[3]) / self.quad.mass
            st.prev = (v_world[0], v_world[1], v_world[2], k * 2.0 * (qx * qz + qw * qy),
                       k * 2.0 * (qy * qz - qw * qx), k * r33 - GRAVITY)
        return f
