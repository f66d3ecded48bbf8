"""The ``thesis`` control law F3-F4 (the default): e -> PID (thesis eq. 4.5) with adaptive
gain -> camera velocity -> velocity twist transform to the body (thesis eq. 4.6) -> saturation ->
(vx, vy, vz, wz). Also what every law shares: :class:`Gains`, :class:`Command`,
:func:`saturate`, :func:`twist_cam_to_body`.

Sign convention (checked by the finite-difference test): in the parallel case the interaction
matrix of s = (xn, yn, an, theta) restricted to (vx, vy, vz, wz) is L' = -I4 (thesis eq. 4.3), so
v_cam = -lambda L'^+ e = lambda e (thesis eq. 4.4): a positive error moves the camera along +axis.
The law never evaluates L (it assumes -I4), so it drives only the ``moments`` feature set.

Adaptive gain: evaluated at x = max(|e_xn|, |e_yn|, |e_an|), the infinity norm of the
TRANSLATIONAL error (metres), yaw excluded; the yaw axis has its own gain ``lambda/w``. That is
a choice, not ViSP's rule: with L'^+ = -I4 ViSP's x = ||L^+ e||_inf would be
max(|e_xn|, |e_yn|, |e_an|, |e_theta|) and mix radians into the metres (a large yaw error would
lower the translational gain). The ``visp`` law (:mod:`law_visp`) uses ViSP's rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.common.geometry import Mat3, Vec3, cross, matvec, transpose, wrap_pi

from .laws import register_law
from .params import SPECS
from .pid import PID, AdaptiveGain, ConstantGain

# Gains field -> parameter key: the defaults are the parameters' (params.SPECS), one source.
GAIN_KEYS = {"kp": "k/p", "ki": "k/i", "kd": "k/d", "i_max": "k/i_max", "i_zone": "k/i_zone",
             "i_delay": "k/i_delay", "use_adapt_lambda": "use_adapt_lambda", "lambda_": "lambda/lambda",
             "lambda_zero": "lambda/zero", "lambda_inf": "lambda/inf", "lambda_slope": "lambda/slope",
             "lambda_w": "lambda/w", "ki_w": "lambda/w_i", "kd_w": "lambda/w_d", "v_max": "v_max",
             "w_max": "w_max"}


def _d(field: str):  # the default of a Gains field: its parameter's
    return SPECS[GAIN_KEYS[field]].default


@dataclass(frozen=True, slots=True)
class Gains:
    """What the laws need from the parameters (keys in :data:`GAIN_KEYS`; defaults from
    :data:`params.SPECS`)."""

    kp: float = _d("kp")
    ki: float = _d("ki")
    kd: float = _d("kd")
    i_max: float = _d("i_max")
    i_zone: float = _d("i_zone")
    i_delay: float = _d("i_delay")
    use_adapt_lambda: bool = _d("use_adapt_lambda")
    lambda_: float = _d("lambda_")
    lambda_zero: float = _d("lambda_zero")
    lambda_inf: float = _d("lambda_inf")
    lambda_slope: float = _d("lambda_slope")
    lambda_w: float = _d("lambda_w")
    ki_w: float = _d("ki_w")
    kd_w: float = _d("kd_w")
    v_max: float = _d("v_max")
    w_max: float = _d("w_max")

    @classmethod
    def from_values(cls, values: dict) -> Gains:
        """From a full parameter mapping (``Params.values``)."""
        return cls(**{f: values[k] for f, k in GAIN_KEYS.items()})


def gain_schedule(g: Gains) -> AdaptiveGain | ConstantGain:
    """lambda(x): ViSP's adaptive gain (``use_adapt_lambda``) or the constant ``lambda/lambda``."""
    return (AdaptiveGain(g.lambda_zero, g.lambda_inf, g.lambda_slope) if g.use_adapt_lambda
            else ConstantGain(g.lambda_))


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


@register_law
class ControlLaw:
    """The ``thesis`` law. Stateful (PID integrals and derivatives) for one goal; :meth:`reset`
    between goals."""

    name = "thesis"
    feature_sets = ("moments",)  # L' = -I4 holds for (xn, yn, an, theta) only

    def __init__(self, gains: Gains) -> None:
        self.gains = gains
        g = gains
        self.gain = gain_schedule(g)
        self.pids = [PID(g.kp, g.ki, g.kd, i_max=g.i_max, i_zone=g.i_zone, i_delay=g.i_delay)
                     for _ in range(3)]
        # yaw: the derivative of the WRAPPED difference (no kick across +-180 deg)
        self.pid_w = PID(g.lambda_w, g.ki_w, g.kd_w, i_max=g.i_max, wrap=wrap_pi)

    @classmethod
    def from_params(cls, params) -> ControlLaw:
        return cls(params.gains())

    def reset(self) -> None:
        for p in self.pids:
            p.reset()
        self.pid_w.reset()

    def carry_over(self, old: object) -> None:
        """Keep the running goal's integrals and last errors across a parameter change."""
        if isinstance(old, ControlLaw):
            for new_pid, old_pid in zip([*self.pids, self.pid_w], [*old.pids, old.pid_w], strict=True):
                new_pid.take_state(old_pid)

    def compute(self, e, dt: float, R_body_cam: Mat3, t_body_cam: Vec3, R_tilt: Mat3 | None = None,
                *, L=None, L_star=None) -> Command:
        """F4 for error e = (e_xn, e_yn, e_an, e_theta) after ``dt`` sim seconds (``L`` and
        ``L_star`` are not used: L' = -I4).

        ``R_tilt`` (level body -> body), when given, turns the level-frame command into the real
        body frame (attitude compensation with ``cmd_frame: body``)."""
        g = self.gains
        ex, ey, ez, eth = e
        # translational infinity norm, yaw excluded: this law's documented choice (module doc)
        lambda_ = self.gain(max(abs(ex), abs(ey), abs(ez)))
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
