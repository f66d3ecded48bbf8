"""Image-point features: the textbook IBVS (Chaumette & Hutchinson 2006, "Visual servo control
I", eqs. 5-11; Corke's ``visjac_p``; ViSP's ``vpFeaturePoint``), registered as ``points``.

s = (x_tl, y_tl, x_tr, y_tr, x_br, y_br, x_bl, y_bl): the four corners' normalized image
coordinates (dimensionless, unit "1"), the same corners the moments are taken from. L is 8x6,
two rows per corner with its depth Z: for the current view from the tag's known size, for the
desired view from the goal pose (:mod:`featureset`). Unlike the moment set, L' restricted to
(vx, vy, vz, wz) is not -I: the ``thesis`` law (L' = -I4) does not apply; fly it with ``visp``.
"""

from __future__ import annotations

from collections.abc import Sequence

from .featureset import Feature, FeatureSet, GoalRef, Row6, TagView

CORNERS = ("tl", "tr", "br", "bl")


def point_rows(x: float, y: float, z: float) -> tuple[Row6, Row6]:
    """L_x = [-1/Z, 0, x/Z, x y, -(1 + x^2), y], L_y = [0, -1/Z, y/Z, 1 + y^2, -x y, -x]
    (Chaumette & Hutchinson 2006, eq. 11)."""
    iz = 1.0 / z
    return ((-iz, 0.0, x * iz, x * y, -(1.0 + x * x), y),
            (0.0, -iz, y * iz, 1.0 + y * y, -x * y, -x))


class FeatureImagePoint(Feature):
    """One tag corner (x, y), normalized image coordinates (thesis eq. 2.6)."""

    def __init__(self, index: int) -> None:
        self.index = index
        c = CORNERS[index]
        self.names = (f"x_{c}", f"y_{c}")
        self.units = ("1", "1")

    def value(self, view: TagView, ref: GoalRef) -> tuple[float, float]:
        return view.pts[self.index]

    def interaction(self, view: TagView, ref: GoalRef, s: Sequence[float]) -> tuple[Row6, Row6]:
        return point_rows(s[0], s[1], view.corner_depths[self.index])


POINTS = FeatureSet(
    "points", tuple(FeatureImagePoint(i) for i in range(4)),
    "the four tag corners' normalized coordinates, 8x6 point interaction matrix "
    "(Chaumette & Hutchinson 2006)")
