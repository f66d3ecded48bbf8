"""The thesis' moment features s = (xn, yn, an, theta) from the tag corners (thesis 4.2; ViSP's
vpFeatureMomentAreaNormalized / vpFeatureMomentGravityCenterNormalized on a dense polygon), as
:class:`~services.controller.featureset.Feature` s, listed as the feature set ``moments``
(the default of every goal).

The tag's image geometry (corner order, moments, yaw) is in :mod:`tagimage`; the conventions
there hold here. For a tag parallel to the image plane an equals the depth Z and xn, yn the
metric offsets of the tag centre: the interaction matrix restricted to (vx, vy, vz, wz) is then
-I4 up to the wz column (yn, -xn, 0, -1) (thesis eq. 4.3).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from services.common.geometry import Mat3, Vec3, wrap_pi

from .camera import ControllerCamera, Point
from .featureset import Feature, FeatureSet, GoalRef, Row6, TagView
from .tagimage import Moments, corners_in_camera, polygon_moments, project_tag, tag_corners, tag_yaw

__all__ = ["MOMENTS", "DesiredFeatures", "FeatureVector", "Moments", "current_features",
           "desired_features", "error", "interaction_matrix", "polygon_moments", "project_tag",
           "tag_corners", "tag_yaw"]


def area_normalized(m: Moments, ref: GoalRef) -> float:
    """an = Z* sqrt(a*/a) (thesis 4.2)."""
    return ref.z_star * math.sqrt(ref.a_star / m.m00)


def gravity_center_rows(m: Moments, an: float, xn: float, yn: float, z: float) -> tuple[Row6, Row6]:
    """L_xn, L_yn for a parallel target plane (ViSP vpFeatureMomentGravityCenterNormalized::
    compute_interaction), n_ij = mu_ij / m00, C = 1/Z:
    L_xn = [-an C, 0, 0, 4 an n11 - xg yn/2, -an(1 + 4 n20) + xn xg/2, yn],
    L_yn = [0, -an C, 0, an(1 + 4 n02) - yn yg/2, -4 an n11 + xg yn/2, -xn]."""
    C = 1.0 / z
    n20, n02, n11 = m.mu20 / m.m00, m.mu02 / m.m00, m.mu11 / m.m00
    xg, yg = m.xg, m.yg
    L_xn = (-an * C, 0.0, 0.0, 4.0 * an * n11 - xg * yn / 2.0,
            -an * (1.0 + 4.0 * n20) + xn * xg / 2.0, yn)
    L_yn = (0.0, -an * C, 0.0, an * (1.0 + 4.0 * n02) - yn * yg / 2.0,
            -4.0 * an * n11 + xg * yn / 2.0, -xn)
    return L_xn, L_yn


def area_row(an: float, xn: float, yn: float, z: float) -> Row6:
    """L_an = [0, 0, -an C, -1.5 yn, 1.5 xn, 0] for a parallel plane (ViSP
    vpFeatureMomentAreaNormalized::compute_interaction), C = 1/Z."""
    return (0.0, 0.0, -an / z, -1.5 * yn, 1.5 * xn, 0.0)


def theta_row(m: Moments) -> Row6:
    """L_theta = [0, 0, 0, -xg/2, -yg/2, -1] for a parallel, off-centre tag: a camera rotation
    about x or y tilts the image plane, and perspective turns the tag's edges by half its
    centroid's offset (derived here; the tests check it against a numerical Jacobian to 1e-9).
    Translations leave a parallel tag's edge directions unchanged; wz turns them by -wz."""
    return (0.0, 0.0, 0.0, -m.xg / 2.0, -m.yg / 2.0, -1.0)


class FeatureXnYn(Feature):
    """xn = an xg, yn = an yg (thesis 4.2): parallel, the metric offsets of the tag centre.
    Rows: :func:`gravity_center_rows`."""

    names = ("xn", "yn")
    units = ("m", "m")

    def value(self, view: TagView, ref: GoalRef) -> tuple[float, float]:
        an = area_normalized(view.m, ref)
        return (an * view.m.xg, an * view.m.yg)

    def interaction(self, view: TagView, ref: GoalRef, s: Sequence[float]) -> tuple[Row6, Row6]:
        return gravity_center_rows(view.m, area_normalized(view.m, ref), s[0], s[1], view.depth)


class FeatureAn(Feature):
    """an = Z* sqrt(a*/a) (thesis 4.2). Parallel to the image plane an equals the depth Z.
    Row: :func:`area_row`."""

    names = ("an",)
    units = ("m",)

    def value(self, view: TagView, ref: GoalRef) -> tuple[float]:
        return (area_normalized(view.m, ref),)

    def interaction(self, view: TagView, ref: GoalRef, s: Sequence[float]) -> tuple[Row6]:
        an = s[0]
        return (area_row(an, an * view.m.xg, an * view.m.yg, view.depth),)


class FeatureTheta(Feature):
    """theta: the tag's in-plane orientation in the image (thesis eq. 4.1 with atan2 over all
    four edges, :func:`tagimage.tag_yaw`); its error is wrapped to (-pi, pi]."""

    names = ("theta",)
    units = ("rad",)

    def value(self, view: TagView, ref: GoalRef) -> tuple[float]:
        return (tag_yaw(view.pts),)

    def error(self, s: Sequence[float], s_star: Sequence[float]) -> tuple[float]:
        return (wrap_pi(s[0] - s_star[0]),)

    def interaction(self, view: TagView, ref: GoalRef, s: Sequence[float]) -> tuple[Row6]:
        """Row: :func:`theta_row`."""
        return (theta_row(view.m),)


MOMENTS = FeatureSet(
    "moments", (FeatureXnYn(), FeatureAn(), FeatureTheta()),
    "the thesis' s = (xn, yn, an, theta): normalized centroid and area, tag yaw (thesis 4.2)")
"""The default set. Its order (xn, yn, an, theta) is what the ``thesis`` law's L' = -I4 assumes."""


# -- the moment set as plain functions (goal error, search, tests) -------------------------------


@dataclass(frozen=True, slots=True)
class FeatureVector:
    """s = (xn, yn, an, theta): metres, metres, metres, radians."""

    xn: float
    yn: float
    an: float
    theta: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.xn, self.yn, self.an, self.theta)


@dataclass(frozen=True, slots=True)
class DesiredFeatures:
    """s* of the moment set and what defines it: a* (normalized area), Z* (goal depth), the
    projected corners and their depths in the goal pose."""

    s_star: FeatureVector
    a_star: float
    z_star: float
    corners_norm: tuple[Point, Point, Point, Point]
    corners_px: tuple[Point, Point, Point, Point]
    corner_depths: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


def desired_features(R_cam_tag: Mat3, t_cam_tag: Vec3, tag_size: float,
                     camera: ControllerCamera) -> DesiredFeatures:
    """F1: s* from the goal pose cdMo and the tag size: project the corners, take the same moments
    (a*, xg*, yg*, theta*); Z* is the depth of cdMo, an* = Z*, xn* = Z* xg*, yn* = Z* yg*."""
    pts = project_tag(R_cam_tag, t_cam_tag, tag_size)
    m = polygon_moments(pts)
    z_star = t_cam_tag[2]
    an = z_star  # an* = Z* sqrt(a*/a*)
    s_star = FeatureVector(xn=an * m.xg, yn=an * m.yg, an=an, theta=tag_yaw(pts))
    px = tuple(camera.to_pixel(x, y) for x, y in pts)
    depths = tuple(P[2] for P in corners_in_camera(R_cam_tag, t_cam_tag, tag_size))
    return DesiredFeatures(s_star=s_star, a_star=m.m00, z_star=z_star, corners_norm=tuple(pts),  # type: ignore[arg-type]
                           corners_px=px, corner_depths=depths)  # type: ignore[arg-type]


def current_features(pts: Sequence[Point], a_star: float, z_star: float) -> tuple[FeatureVector, Moments]:
    """F2: s from the detected corners (normalized coordinates, TL, TR, BR, BL)."""
    m = polygon_moments(pts)
    an = z_star * math.sqrt(a_star / m.m00)
    return FeatureVector(xn=an * m.xg, yn=an * m.yg, an=an, theta=tag_yaw(pts)), m


def error(s: FeatureVector, s_star: FeatureVector) -> tuple[float, float, float, float]:
    """F3: e = s - s* (thesis eq. 2.1), the yaw part wrapped to (-pi, pi]."""
    return (s.xn - s_star.xn, s.yn - s_star.yn, s.an - s_star.an, wrap_pi(s.theta - s_star.theta))


def interaction_matrix(s: FeatureVector, m: Moments, z: float) -> tuple[Row6, Row6, Row6, Row6]:
    """L_s (4x6) for s = (xn, yn, an, theta) in the parallel-plane case (thesis eq. 4.3 before the
    simplification to -I4); ``z`` the depth estimate. The rows of :data:`MOMENTS`."""
    L_xn, L_yn = gravity_center_rows(m, s.an, s.xn, s.yn, z)
    return (L_xn, L_yn, area_row(s.an, s.xn, s.yn, z), theta_row(m))
