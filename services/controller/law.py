"""The ``thesis`` control law F3-F4 (the default): e -> PID (thesis eq. 4.5) with adaptive
gain -> camera velocity -> velocity twist transform to the body (thesis eq. 4.6) -> saturation ->
(vx, vy, vz, wz). What every law shares (:class:`Gains`, :class:`Command`, :func:`saturate`,
:func:`twist_cam_to_body`) is in :mod:`law_parts` (re-exported here).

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

from services.common.geometry import Mat3, Vec3, matvec, transpose, wrap_pi

from .law_parts import (  # noqa: F401  (re-exported: the names the tests and benches import from here)
    GAIN_KEYS,
    ZERO_COMMAND,
    Command,
    Gains,
    gain_schedule,
    saturate,
    twist_cam_to_body,
)
from .pid import PID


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
