"""Per-axis PID with anti-windup (thesis eq. 4.5) and ViSP's adaptive gain (vpAdaptiveGain).

Time is the frames' simulation time: ``dt`` comes from consecutive ``header.stamp`` values, so
the same frames give the same commands (bit-reproducible lockstep flights).

Anti-windup is by clamping (conditional integration): :meth:`PID.update` proposes the integral
including this step's error; the caller, after saturating the whole command, calls
:meth:`PID.commit` telling whether this axis was saturated. A saturated axis whose error pushes
further into saturation keeps its old integral. The integral term is also clamped to ``i_max``,
and with ``i_zone`` the error is integrated only near the goal (integral separation; with the
thesis' tiny k/i, an integral of the whole approach leaves a bias that decays with a time
constant of k/p / k/i ~ 160 s), after it has stayed there ``i_delay`` s (so the tail of an
approach is not integrated, a steady offset from wind is).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass(frozen=True, slots=True)
class AdaptiveGain:
    """lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf  (ViSP vpAdaptiveGain).

    ``l0`` gain at x = 0, ``linf`` gain for x -> inf, ``slope_0`` = l0', the slope at x = 0.
    ViSP evaluates x as the infinity norm of the whole unscaled velocity L^+ e. What x each law
    passes is that law's documented choice (:mod:`law`: the translational error only;
    :mod:`law_visp`: ViSP's rule)."""

    l0: float
    linf: float
    slope_0: float

    def __call__(self, x: float) -> float:
        d = self.l0 - self.linf
        if d <= 0.0:
            return self.linf
        return d * math.exp(-self.slope_0 * x / d) + self.linf


@dataclass(frozen=True, slots=True)
class ConstantGain:
    """lambda(x) = lambda (the thesis' ``lambda/lambda`` when ``use_adapt_lambda`` is false)."""

    value: float

    def __call__(self, x: float) -> float:
        return self.value


@dataclass(slots=True)
class PID:
    """u = Kp e + Ki int(e) + Kd de/dt on one axis (thesis eq. 4.5)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    i_max: float = math.inf
    """bound on |Ki int(e)|, in the output's unit"""
    i_zone: float = math.inf
    """integral separation: integrate only while |e| <= i_zone (no wind-up over the transient)"""
    i_delay: float = 0.0
    """integrate only once |e| has stayed within i_zone this long (s): the tail of an approach
    passes through the zone quickly and is not integrated; a steady offset (wind) is"""
    wrap: Callable[[float], float] | None = None
    """for an angle error: the derivative is of wrap(e - e_prev) (the wrapped difference), so a
    crossing of +-180 deg is the small true change, not a 2 pi jump"""
    integral: float = 0.0
    _e_prev: float | None = field(default=None, repr=False)
    _pending: float = field(default=0.0, repr=False)
    _in_zone: float = field(default=0.0, repr=False)

    def reset(self) -> None:
        self.integral = 0.0
        self._e_prev = None
        self._pending = 0.0
        self._in_zone = 0.0

    def take_state(self, old: PID) -> None:
        """Continue ``old``'s running goal (integral, last error, zone timer) with these gains:
        a parameter change between frames must not reset the integral nor kick the derivative."""
        self.integral = old.integral
        self._e_prev = old._e_prev
        self._in_zone = old._in_zone

    def update(self, e: float, dt: float) -> float:
        """The output for error ``e`` after ``dt`` s (sim time); call :meth:`commit` afterwards.

        ``dt <= 0`` (first sample, repeated stamp) contributes no integral and no derivative."""
        integral = self.integral
        de = 0.0
        if dt > 0.0:
            self._in_zone = self._in_zone + dt if abs(e) <= self.i_zone else 0.0
            if self._in_zone > self.i_delay:
                integral += e * dt
            if self._e_prev is not None:
                diff = e - self._e_prev
                de = (self.wrap(diff) if self.wrap is not None else diff) / dt
        if self.ki > 0.0 and math.isfinite(self.i_max):
            bound = self.i_max / self.ki
            integral = max(-bound, min(bound, integral))
        self._pending = integral
        self._e_prev = e
        return self.kp * e + self.ki * integral + self.kd * de

    def commit(self, saturated: bool = False, e: float = 0.0) -> None:
        """Accept the proposed integral unless the axis is saturated and ``e`` would wind it up
        further (|integral| growing)."""
        if saturated and abs(self._pending) > abs(self.integral) and e * self._pending > 0.0:
            return
        self.integral = self._pending
