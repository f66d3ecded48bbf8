"""ViSP's classical eye-in-hand law on the 4 DOF a quadrotor controls (vpServo,
EYEINHAND_L_cVe_eJe), registered as ``visp``:

    v_e = -lambda(x) (L cVe eJe)^+ e,    x = ||(L cVe eJe)^+ e||_inf

- ``L`` (k x 6) the interaction matrix of the goal's feature set, from the current features,
  the desired ones or their mean (parameter ``interaction``: ViSP's CURRENT, DESIRED, MEAN);
- ``cVe`` (6x6) the twist transform from the body (the "effector") to the camera, the inverse of
  the thesis' eq. 4.6: cVe = [R_cb, [t_cb]x R_cb; 0, R_cb] with R_cb = R_body_cam^T,
  t_cb = -R_cb t_body_cam;
- ``eJe`` (6x4) selects the body's (vx, vy, vz, wz): the quadrotor cannot command wx, wy;
- lambda(x) ViSP's vpAdaptiveGain evaluated at the infinity norm of the whole unscaled
  velocity (yaw rate included: ViSP's rule), or the constant ``lambda/lambda``.

Then, as the ``thesis`` law: the level command is rotated into the tilted body with
``cmd_frame: body``, the linear vector scaled to ``v_max`` and |wz| clipped to ``w_max``.
No PID: ViSP's law is proportional; the k/* parameters do not apply.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from services.common.geometry import Mat3, Vec3, matvec, transpose

from .featureset import Row6
from .law_parts import Command, Gains, gain_schedule, saturate
from .laws import Interaction
from .params import Spec

# eJe: body twist (vx, vy, vz, wx, wy, wz) from the 4 controlled DOF (vx, vy, vz, wz)
E_J_E = np.zeros((6, 4))
E_J_E[0, 0] = E_J_E[1, 1] = E_J_E[2, 2] = E_J_E[5, 3] = 1.0


def skew(t: Sequence[float]) -> np.ndarray:
    return np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])


def c_V_e(R_body_cam: Mat3, t_body_cam: Vec3) -> np.ndarray:
    """Twist transform body -> camera (6x6): v_c = R_cb v_b + [t_cb]x R_cb w_b, w_c = R_cb w_b."""
    R_cb = np.array(R_body_cam).T
    t_cb = -R_cb @ np.array(t_body_cam)
    V = np.zeros((6, 6))
    V[:3, :3] = R_cb
    V[:3, 3:] = skew(t_cb) @ R_cb
    V[3:, 3:] = R_cb
    return V


def select_interaction(mode: str, L: Interaction | None, L_star: Sequence[Row6] | None) -> np.ndarray:
    """L from the current features, the desired ones or their mean (ViSP's 0.5 (L + L*))."""
    if mode == "desired":
        if L_star is None:
            raise ValueError("visp law, interaction 'desired': no desired interaction matrix")
        return np.array(L_star, dtype=float)
    if L is None:
        raise ValueError(f"visp law, interaction {mode!r}: no current interaction matrix")
    Lc = np.array(L(), dtype=float)
    if mode == "current":
        return Lc
    if L_star is None:
        raise ValueError("visp law, interaction 'mean': no desired interaction matrix")
    return 0.5 * (Lc + np.array(L_star, dtype=float))


class VispLaw:
    """Stateless apart from its parameters (proportional law)."""

    name = "visp"
    feature_sets = None  # any set with an interaction matrix
    MODES = ("current", "desired", "mean")
    params = {  # this law's own parameters (params.specs() merges every law's)
        "interaction": Spec("str", "current", "visp law: the interaction matrix L from the 'current' "
                            "features, the 'desired' ones or their 'mean' (ViSP's CURRENT, DESIRED, MEAN)",
                            choices=MODES),
    }

    def __init__(self, gains: Gains, interaction: str = "current") -> None:
        if interaction not in self.MODES:
            raise ValueError(f"interaction must be one of {', '.join(self.MODES)}, got {interaction!r}")
        self.gains = gains
        self.interaction = interaction
        self.gain = gain_schedule(gains)

    @classmethod
    def from_params(cls, params: Any) -> VispLaw:
        return cls(params.gains(), params["interaction"])

    def reset(self) -> None:
        pass

    def carry_over(self, old: Any) -> None:
        pass  # no state

    def compute(self, e: Sequence[float], dt: float, R_body_cam: Mat3, t_body_cam: Vec3,
                R_tilt: Mat3 | None = None, *, L: Interaction | None = None,
                L_star: Sequence[Row6] | None = None) -> Command:
        g = self.gains
        Ls = select_interaction(self.interaction, L, L_star)
        cVe = c_V_e(R_body_cam, t_body_cam)
        J = Ls @ cVe @ E_J_E  # k x 4
        u = np.linalg.pinv(J) @ np.asarray(e, dtype=float)  # (L cVe eJe)^+ e
        lambda_ = self.gain(float(np.max(np.abs(u))))  # ViSP: x = ||(L cVe eJe)^+ e||_inf
        q = -lambda_ * u  # v_e = -lambda (L cVe eJe)^+ e: (vx, vy, vz, wz) of the level body
        tw_cam = cVe @ (E_J_E @ q)  # the camera twist this is, for the record
        v_b: Vec3 = (float(q[0]), float(q[1]), float(q[2]))
        if R_tilt is not None:
            v_b = matvec(transpose(R_tilt), v_b)
        v_b, wz_b, sat_v, sat_w = saturate(v_b, float(q[3]), g.v_max, g.w_max)
        return Command(v_cam=(float(tw_cam[0]), float(tw_cam[1]), float(tw_cam[2])),
                       wz_cam=float(tw_cam[5]), v_body=v_b, wz_body=wz_b, lambda_=lambda_,
                       saturated_linear=sat_v, saturated_yaw=sat_w)
