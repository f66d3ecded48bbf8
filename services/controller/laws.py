"""The control-law seam: a law maps (e, L, dt, frames) to a camera twist and on to the 4-DOF
body command (vx, vy, vz, wz), saturated. Registered by name; the parameter ``law`` (a profile)
picks one for the next goal.

    law = make_law("visp", params)
    cmd = law.compute(e, dt, R_body_cam, t_body_cam, R_tilt, L=lambda: L_s, L_star=L_s_star)

Built in: ``thesis`` (:mod:`law`: L' = -I4, per-axis PID, the default) and ``visp``
(:mod:`law_visp`: v = -lambda(x) (L cVe eJe)^+ e). A new law is one module with a class that
has ``name``, ``feature_sets`` (the sets it can drive, None = any), ``from_params(params)``,
``reset()``, ``carry_over(old)`` and ``compute(...)``, plus a :func:`register_law` call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol

from services.common.geometry import Mat3, Vec3

from .featureset import Row6

if TYPE_CHECKING:
    from .law import Command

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


LAWS: dict[str, Any] = {}


def register_law(cls: Any) -> Any:
    """Register a law class by its ``name``; ``cls.from_params(params)`` builds it (a decorator)."""
    LAWS[cls.name] = cls
    return cls


def law_names() -> list[str]:
    _builtins()
    return sorted(LAWS)


def make_law(name: str, params: Any) -> Law:
    _builtins()
    try:
        cls = LAWS[name]
    except KeyError:
        raise KeyError(f"unknown control law {name!r} (known: {', '.join(sorted(LAWS))})") from None
    return cls.from_params(params)


def check_pair(law_name: str, features: str) -> str | None:
    """Why ``law_name`` cannot drive the feature set ``features`` (None when it can)."""
    _builtins()
    cls = LAWS.get(law_name)
    if cls is None:
        return f"unknown control law {law_name!r} (known: {', '.join(sorted(LAWS))})"
    allowed = cls.feature_sets
    if allowed is not None and features not in allowed:
        return (f"control law {law_name!r} drives only the feature set(s) {', '.join(allowed)}, not "
                f"{features!r} (it assumes their interaction matrix, e.g. the thesis' L' = -I4); "
                f"use a law that takes L, e.g. profile 'visp' or parameter law: visp")
    return None


def _builtins() -> None:
    from . import law, law_visp  # noqa: F401  (they register themselves)
