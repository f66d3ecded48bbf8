"""What every control law shares (:mod:`laws`): the gains read from the parameters
(:class:`Gains`), the gain schedule lambda(x), the body command (:class:`Command`), the velocity
twist transform camera -> body (thesis eq. 4.6) and the saturation. A new law imports these;
none of them knows a particular law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from services.common.geometry import Mat3, Vec3, cross, matvec

from .params import core_spec
from .pid import AdaptiveGain, ConstantGain

# Gains field -> parameter key: the defaults are the parameters' (params.py), one source.
GAIN_KEYS = {"kp": "k/p", "ki": "k/i", "kd": "k/d", "i_max": "k/i_max", "i_zone": "k/i_zone",
             "i_delay": "k/i_delay", "use_adapt_lambda": "use_adapt_lambda", "lambda_": "lambda/lambda",
             "lambda_zero": "lambda/zero", "lambda_inf": "lambda/inf", "lambda_slope": "lambda/slope",
             "lambda_w": "lambda/w", "ki_w": "lambda/w_i", "kd_w": "lambda/w_d", "v_max": "v_max",
             "w_max": "w_max"}


def _d(field: str):  # the default of a Gains field: its parameter's
    return core_spec(GAIN_KEYS[field]).default


@dataclass(frozen=True, slots=True)
class Gains:
    """What the laws need from the parameters (keys in :data:`GAIN_KEYS`; defaults from
    :mod:`params`)."""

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
