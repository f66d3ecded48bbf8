"""The control law F3-F4: e -> PID (thesis eq. 4.5) with adaptive gain -> camera velocity ->
velocity twist transform to the body (thesis eq. 4.6) -> saturation -> (vx, vy, vz, wz).

Sign convention (checked by the finite-difference test): in the parallel case the interaction
matrix of s = (xn, yn, an, theta) restricted to (vx, vy, vz, wz) is L' = -I4 (thesis eq. 4.3), so
v_cam = -lambda L'^+ e = lambda e (thesis eq. 4.4): a positive error moves the camera along +axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .geometry import Mat3, Vec3, cross, matvec, transpose
from .pid import PID, AdaptiveGain, ConstantGain


@dataclass(frozen=True, slots=True)
class Gains:
    """What the law needs from the parameters (see :mod:`params`)."""

    kp: float = 0.8
    ki: float = 0.005
    kd: float = 0.001
    i_max: float = 0.1
    i_zone: float = 0.05
    i_delay: float = 0.0
    use_adapt_lambda: bool = True
    lambda_: float = 1.0
    lambda_zero: float = 1.2
    lambda_inf: float = 0.4
    lambda_slope: float = 5.0
    lambda_w: float = 0.25
    ki_w: float = 0.0
    kd_w: float = 0.0
    v_max: float = 0.2
    w_max: float = 0.2


@dataclass(frozen=True, slots=True)
class Command:
    """One law output. ``v_cam``/``wz_cam`` in the (virtual) camera frame before saturation;
    ``v_body``/``wz_body`` the selected, saturated body command (body FLU, m/s, rad/s)."""

    v_cam: Vec3
    wz_cam: float
    v_body: Vec3
    wz_body: float
    lambda_: float
    saturated_linear: bool
    saturated_yaw: bool


ZERO_COMMAND = Command(v_cam=(0.0, 0.0, 0.0), wz_cam=0.0, v_body=(0.0, 0.0, 0.0), wz_body=0.0,
                       lambda_=0.0, saturated_linear=False, saturated_yaw=False)


def twist_cam_to_body(v_cam: Vec3, w_cam: Vec3, R_body_cam: Mat3, t_body_cam: Vec3) -> tuple[Vec3, Vec3]:
    """Velocity twist transform bVc = [R, [t]x R; 0, R] (thesis eq. 4.6): the twist of the
    camera (at its origin, in {C}) as the twist of the body (at its origin, in {B})."""
    w_body = matvec(R_body_cam, w_cam)
    v_body = matvec(R_body_cam, v_cam)
    tw = cross(t_body_cam, w_body)
    return (v_body[0] + tw[0], v_body[1] + tw[1], v_body[2] + tw[2]), w_body


def saturate(v: Vec3, wz: float, v_max: float, w_max: float) -> tuple[Vec3, float, bool, bool]:
    """Scale the linear vector to |v| <= v_max (direction kept), clip |wz| <= w_max."""
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    sat_v = n > v_max
    if sat_v:
        k = v_max / n
        v = (v[0] * k, v[1] * k, v[2] * k)
    sat_w = abs(wz) > w_max
    if sat_w:
        wz = math.copysign(w_max, wz)
    return v, wz, sat_v, sat_w


class ControlLaw:
    """Stateful (PID integrals and derivatives) law for one goal; :meth:`reset` between goals."""

    def __init__(self, gains: Gains) -> None:
        self.gains = gains
        g = gains
        self.gain = (AdaptiveGain(g.lambda_zero, g.lambda_inf, g.lambda_slope) if g.use_adapt_lambda
                     else ConstantGain(g.lambda_))
        self.pids = [PID(g.kp, g.ki, g.kd, i_max=g.i_max, i_zone=g.i_zone, i_delay=g.i_delay)
                     for _ in range(3)]
        self.pid_w = PID(g.lambda_w, g.ki_w, g.kd_w, i_max=g.i_max)

    def reset(self) -> None:
        for p in self.pids:
            p.reset()
        self.pid_w.reset()

    def compute(self, e: tuple[float, float, float, float], dt: float, R_body_cam: Mat3,
                t_body_cam: Vec3, R_tilt: Mat3 | None = None) -> Command:
        """F4 for error e = (e_xn, e_yn, e_an, e_theta) after ``dt`` sim seconds.

        ``R_tilt`` (level body -> body), when given, turns the level-frame command into the real
        body frame (attitude compensation with ``cmd_frame: body``)."""
        g = self.gains
        ex, ey, ez, eth = e
        lambda_ = self.gain(max(abs(ex), abs(ey), abs(ez)))  # ViSP: x = |L^+ e|_inf
        px, py, pz = self.pids
        v_cam = (lambda_ * px.update(ex, dt), lambda_ * py.update(ey, dt),  # thesis eq. 4.5
                 lambda_ * pz.update(ez, dt))
        wz_cam = self.pid_w.update(eth, dt)  # yaw: lambda/w (thesis 4.1: proportional)
        v_b, w_b = twist_cam_to_body(v_cam, (0.0, 0.0, wz_cam), R_body_cam, t_body_cam)  # eq. 4.6
        if R_tilt is not None:
            v_b = matvec(transpose(R_tilt), v_b)
        v_b, wz_b, sat_v, sat_w = saturate(v_b, w_b[2], g.v_max, g.w_max)
        px.commit(sat_v, ex)
        py.commit(sat_v, ey)
        pz.commit(sat_v, ez)
        self.pid_w.commit(sat_w, eth)
        return Command(v_cam=v_cam, wz_cam=wz_cam, v_body=v_b, wz_body=wz_b, lambda_=lambda_,
                       saturated_linear=sat_v, saturated_yaw=sat_w)
