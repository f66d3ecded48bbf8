"""Control law ``constant_gain``: v = -k (L cVe eJe)^+ e on (vx, vy, vz, wz) with a constant gain
``k`` from its own parameter ``constant_gain/k`` (1/s), then the project's saturation. It
declares the parameter itself: no edit of the project's parameter table."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from services.controller.law_parts import Command, saturate
from services.controller.law_visp import E_J_E, c_V_e
from services.controller.params import Spec


class ConstantGainLaw:
    name = "constant_gain"
    feature_sets = None  # any set with an interaction matrix
    params = {"constant_gain/k": Spec("float", 1.0, "plug-in law constant_gain: gain k, 1/s",
                                      0.0, 10.0, True)}

    def __init__(self, k: float, v_max: float, w_max: float) -> None:
        self.k, self.v_max, self.w_max = k, v_max, w_max

    @classmethod
    def from_params(cls, params: Any) -> ConstantGainLaw:
        return cls(params["constant_gain/k"], params["v_max"], params["w_max"])

    def reset(self) -> None:
        pass

    def carry_over(self, old: Any) -> None:
        pass

    def compute(self, e: Sequence[float], dt: float, R_body_cam, t_body_cam, R_tilt=None, *,  # noqa: ANN001
                L=None, L_star=None) -> Command:  # noqa: ANN001
        cVe = c_V_e(R_body_cam, t_body_cam)
        J = np.array(L(), dtype=float) @ cVe @ E_J_E
        q = -self.k * (np.linalg.pinv(J) @ np.asarray(e, dtype=float))  # level body (vx, vy, vz, wz)
        tw_cam = cVe @ (E_J_E @ q)
        v_b, wz_b, sat_v, sat_w = saturate((float(q[0]), float(q[1]), float(q[2])), float(q[3]),
                                           self.v_max, self.w_max)
        return Command(v_cam=(float(tw_cam[0]), float(tw_cam[1]), float(tw_cam[2])), wz_cam=float(tw_cam[5]),
                       v_body=v_b, wz_body=wz_b, lambda_=self.k, saturated_linear=sat_v, saturated_yaw=sat_w)
