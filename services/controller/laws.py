"""The control-law seam: a law maps (e, L, dt, frames) to a camera twist and on to the 4-DOF
body command (vx, vy, vz, wz), saturated. Registered by name; the parameter ``law`` (a profile)
picks one for the next goal.

    law = make_law("visp", params)
    cmd = law.compute(e, dt, R_body_cam, t_body_cam, R_tilt, L=lambda: L_s, L_star=L_s_star)

Built in (listed in :data:`LAWS`): ``thesis`` (:mod:`law`: L' = -I4, per-axis PID, the default)
and ``visp`` (:mod:`law_visp`: v = -lambda(x) (L cVe eJe)^+ e). A new law is one module with a
class that has ``name``, ``feature_sets`` (the sets it can drive, None = any), optionally
``params`` (its own parameters, key -> :class:`params.Spec`), ``from_params(params)``,
``reset()``, ``carry_over(old)`` and ``compute(...)``, built from :mod:`law_parts`; it is named
in :data:`LAWS` (built in) or by an ``aerial_ibvs.laws`` entry point (a plug-in package).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

from services.common.geometry import Mat3, Vec3
from services.common.registry import Registry

from .featureset import Row6

if TYPE_CHECKING:
    from .law_parts import Command

log = logging.getLogger("ibvs.controller")

Interaction = Callable[[], Sequence[Row6]]


class Law(Protocol):
    name: str
    feature_sets: tuple[str, ...] | None
    """the feature sets whose e this law can take (None: any with an interaction matrix)"""

    def reset(self) -> None: ...

    def carry_over(self, old: Any) -> None:
        """Take over the running goal's state (integrals) of ``old`` after a parameter change."""

    def compute(self, e: Sequence[float], dt: float, R_body_cam: Mat3, t_body_cam: Vec3,
                R_tilt: Mat3 | None = None, *, L: Interaction | None = None,
                L_star: Sequence[Row6] | None = None) -> Command:
        """The command for error ``e`` after ``dt`` sim s; ``L()`` the current interaction
        matrix (computed only when called), ``L_star`` the desired one."""


# The registry: the one place that lists the built-in laws; plug-ins add theirs through the
# entry-point group ``aerial_ibvs.laws`` (value ``"module:LawClass"``).
LAWS = Registry("laws", {
    "thesis": "services.controller.law:ControlLaw",
    "visp": "services.controller.law_visp:VispLaw",
}, "control law")


def register_law(cls: Any) -> Any:
    """Register a law class by its ``name`` at run time (tests; packages use the entry point)."""
    return LAWS.register(cls.name, cls)


def law_names() -> list[str]:
    return LAWS.names()


def law_class(name: str) -> Any:
    """The law class ``name``; KeyError with the known names."""
    return LAWS.get(name)


def make_law(name: str, params: Any) -> Law:
    return law_class(name).from_params(params)


def law_params() -> dict[str, Any]:
    """Every loadable law's own parameters (``cls.params``: key -> ``params.Spec``), merged. A key
    two laws declare differently keeps the first law's (by name) and is logged: a plug-in's
    mistake must not stop the controller."""
    out: dict[str, Any] = {}
    for name, cls in LAWS.load_all().items():
        for key, spec in getattr(cls, "params", {}).items():
            if key in out and out[key] != spec:
                log.error("control law %r redeclares parameter %r differently: ignored", name, key)
                continue
            out[key] = spec
    return out


def check_pair(law_name: str, features: str) -> str | None:
    """Why ``law_name`` cannot drive the feature set ``features`` (None when it can)."""
    try:
        cls = LAWS.get(law_name)
    except KeyError as exc:
        return str(exc.args[0])
    allowed = cls.feature_sets
    if allowed is not None and features not in allowed:
        return (f"control law {law_name!r} drives only the feature set(s) {', '.join(allowed)}, not "
                f"{features!r} (it assumes their interaction matrix, e.g. the thesis' L' = -I4); "
                f"use a law that takes L, e.g. profile 'visp' or parameter law: visp")
    return None
