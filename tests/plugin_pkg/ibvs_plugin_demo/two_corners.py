"""Feature set ``two_corners``: the top-left and bottom-right tag corners' normalized image
coordinates (4 rows: their midpoint sets x and y, their distance the depth, their direction the
yaw: one constraint per controlled DOF). Built from the project's own point feature."""

from __future__ import annotations

from services.controller.featureset import FeatureSet
from services.controller.points import FeatureImagePoint

TWO_CORNERS = FeatureSet("two_corners", (FeatureImagePoint(0), FeatureImagePoint(2)),
                         "plug-in: the TL and BR corners (x, y), point interaction matrix")
