"""The visual-feature seam: a :class:`Feature` owns its value, its error (angles wrapped by the
feature itself) and its interaction-matrix rows, each with its equation cited; a
:class:`FeatureSet` stacks them into s, s*, e and L and carries their names and units.

Adding a feature set is one new module that builds a :class:`FeatureSet` (see :mod:`points`)
plus its name in :data:`FEATURE_SETS` (built in) or an ``aerial_ibvs.feature_sets`` entry point
(a plug-in package, docs/architecture.md); goals name it (``Goal.features``), feedback,
results, plots and the CLI read names and units from it, never positions.

Models: ViSP's ``vpBasicFeature`` (``get_s``, ``error``, ``interaction``) and
``vpFeatureMoment*::compute_interaction``; Corke's ``visjac_p``.

Depth: the interaction matrices need the depth Z of the tag plane (parallel to the image plane
in the thesis' task). The current view takes it from the tag's known size (the normalized area
of a square of side ``size`` at depth Z is size^2 / Z^2, so Z = size / sqrt(a)); the desired view
from the goal pose (each corner's own depth).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from services.common.registry import Registry

from .camera import Point
from .tagimage import Moments, polygon_moments

Row6 = tuple[float, float, float, float, float, float]
"""One interaction-matrix row: d(feature)/dt per camera twist (vx, vy, vz, wx, wy, wz) in {C}."""


@dataclass(frozen=True, slots=True)
class GoalRef:
    """What the goal fixes for every frame: a* (normalized desired area), Z* (desired depth, m),
    the tag's black-square edge (m)."""

    a_star: float
    z_star: float
    tag_size: float


@dataclass(frozen=True, slots=True)
class TagView:
    """The tag as one (virtual level) camera sees it: normalized corners TL, TR, BR, BL, their
    dense-polygon moments and depths (m) for the interaction matrices."""

    pts: tuple[Point, Point, Point, Point]
    m: Moments
    corner_depths: tuple[float, float, float, float]

    @property
    def depth(self) -> float:
        """Depth of the tag centre (parallel plane: every corner's), m."""
        return sum(self.corner_depths) / 4.0


def current_view(pts: Sequence[Point], ref: GoalRef) -> TagView:
    """The measured view: depth from the tag's known size, Z = size / sqrt(a) (parallel tag).

    Raises ValueError on a degenerate polygon."""
    m = polygon_moments(pts)
    z = ref.tag_size / math.sqrt(m.m00)
    return TagView(pts=tuple(pts), m=m, corner_depths=(z, z, z, z))  # type: ignore[arg-type]


def desired_view(pts: Sequence[Point], corner_depths: Sequence[float]) -> TagView:
    """The goal's view: the projected corners and their depths in the goal pose."""
    return TagView(pts=tuple(pts), m=polygon_moments(pts),  # type: ignore[arg-type]
                   corner_depths=tuple(corner_depths))  # type: ignore[arg-type]


class Feature:
    """One visual feature (one or more rows of s). Subclasses set ``names``/``units`` and
    implement :meth:`value` and :meth:`interaction`; :meth:`error` is s - s* unless the feature
    wraps (an angle)."""

    names: tuple[str, ...] = ()
    units: tuple[str, ...] = ()

    def value(self, view: TagView, ref: GoalRef) -> tuple[float, ...]:
        raise NotImplementedError

    def error(self, s: Sequence[float], s_star: Sequence[float]) -> tuple[float, ...]:
        """e = s - s* (thesis eq. 2.1)."""
        return tuple(a - b for a, b in zip(s, s_star, strict=True))

    def interaction(self, view: TagView, ref: GoalRef, s: Sequence[float]) -> tuple[Row6, ...]:
        """The rows of L_s for this feature at ``view`` (whose value is ``s``)."""
        raise NotImplementedError


@dataclass(frozen=True)
class FeatureSet:
    """Stacked features: s = (s_1, ..., s_k), e and L in the same order."""

    name: str
    features: tuple[Feature, ...]
    description: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for f in self.features for n in f.names)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(u for f in self.features for u in f.units)

    def __len__(self) -> int:
        return len(self.names)

    def value(self, view: TagView, ref: GoalRef) -> tuple[float, ...]:
        """s (or s* for the desired view)."""
        out: list[float] = []
        for f in self.features:
            out.extend(f.value(view, ref))
        return tuple(out)

    def error(self, s: Sequence[float], s_star: Sequence[float]) -> tuple[float, ...]:
        """e = s - s*, each feature wrapping its own angles."""
        out: list[float] = []
        i = 0
        for f in self.features:
            k = len(f.names)
            out.extend(f.error(s[i:i + k], s_star[i:i + k]))
            i += k
        return tuple(out)

    def interaction(self, view: TagView, ref: GoalRef, s: Sequence[float]) -> tuple[Row6, ...]:
        """L_s (len(s) x 6) at ``view``."""
        out: list[Row6] = []
        i = 0
        for f in self.features:
            k = len(f.names)
            out.extend(f.interaction(view, ref, s[i:i + k]))
            i += k
        return tuple(out)


# The registry: the one place that lists the built-in sets; plug-ins add theirs through the
# entry-point group ``aerial_ibvs.feature_sets`` (value ``"module:FEATURE_SET_OBJECT"``).
FEATURE_SETS = Registry("feature_sets", {
    "moments": "services.controller.features:MOMENTS",
    "points": "services.controller.points:POINTS",
}, "feature set")


def register_feature_set(fs: FeatureSet) -> FeatureSet:
    """Make ``Goal.features == fs.name`` select ``fs`` at run time (tests; packages use the entry
    point). Features are stateless: one instance."""
    return FEATURE_SETS.register(fs.name, fs)


def feature_set(name: str) -> FeatureSet:
    """The set ``name``; KeyError (with the known names) otherwise."""
    fs = FEATURE_SETS.get(name)
    if not isinstance(fs, FeatureSet):
        raise KeyError(f"feature set {name!r}: {fs!r} is not a FeatureSet")
    return fs


def feature_set_names() -> list[str]:
    return FEATURE_SETS.names()
