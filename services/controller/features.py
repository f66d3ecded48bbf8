"""IBVS features s = (xn, yn, an, theta) from the tag corners (thesis 4.2; ViSP's
vpFeatureMomentAreaNormalized / vpFeatureMomentGravityCenterNormalized on a dense polygon).

Conventions:
- Points are normalized image coordinates x = (u - cx)/fx, y = (v - cy)/fy (thesis eq. 2.6).
- The tag's corners come in the order of its printed image: TL, TR, BR, BL. The tag frame {O} has
  x toward the right of the print and y toward its bottom, so its corners are
  TL = (-h, -h, 0), TR = (h, -h, 0), BR = (h, h, 0), BL = (-h, h, 0) with h = size / 2.
- Seen from the camera (y down) TL, TR, BR, BL run clockwise on screen: the shoelace area is
  positive. A mirrored detection would give a negative area: moments are taken with the sign of
  the area divided out (|a|), so sqrt(a*/a) is always defined.
- theta is the angle of the tag's +x axis in the image, atan2 over the full circle, averaged over
  all four edges (the thesis' eq. 4.1 uses TL->TR only, with arctan: ambiguous by 90 deg).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from .camera import CameraModel, Point
from .geometry import Mat3, Vec3, matvec, wrap_pi

Row6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class Moments:
    """Dense-polygon moments up to order 2 of the tag in normalized coordinates.

    ``m00`` is the area a (> 0), ``xg, yg`` the centroid, ``mu20, mu02, mu11`` centred moments
    (thesis eqs. 2.12, 2.13 for a dense region), ``orientation`` +1 when the corners ran clockwise
    on screen (the documented order), -1 when mirrored.
    """

    m00: float
    xg: float
    yg: float
    mu20: float
    mu02: float
    mu11: float
    orientation: float


@dataclass(frozen=True, slots=True)
class FeatureVector:
    """s = (xn, yn, an, theta): metres, metres, metres, radians."""

    xn: float
    yn: float
    an: float
    theta: float

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.xn, self.yn, self.an, self.theta)


def polygon_moments(pts: Sequence[Point]) -> Moments:
    """Moments of the dense polygon with vertices ``pts`` (Green's theorem; any orientation).

    Raises ValueError on a degenerate polygon (zero area)."""
    m00 = m10 = m01 = m20 = m02 = m11 = 0.0
    n = len(pts)
    for i in range(n):
        x0, y0 = pts[i]
        x1, y1 = pts[(i + 1) % n]
        c = x0 * y1 - x1 * y0
        m00 += c
        m10 += c * (x0 + x1)
        m01 += c * (y0 + y1)
        m20 += c * (x0 * x0 + x0 * x1 + x1 * x1)
        m02 += c * (y0 * y0 + y0 * y1 + y1 * y1)
        m11 += c * (x0 * y1 + 2.0 * x0 * y0 + 2.0 * x1 * y1 + x1 * y0)
    m00 *= 0.5
    if not m00 or not math.isfinite(m00):
        raise ValueError("degenerate tag polygon (zero area)")
    sign = 1.0 if m00 > 0.0 else -1.0
    m00 *= sign
    m10 *= sign / 6.0
    m01 *= sign / 6.0
    m20 *= sign / 12.0
    m02 *= sign / 12.0
    m11 *= sign / 24.0
    xg, yg = m10 / m00, m01 / m00
    return Moments(m00=m00, xg=xg, yg=yg, mu20=m20 - m00 * xg * xg, mu02=m02 - m00 * yg * yg,
                   mu11=m11 - m00 * xg * yg, orientation=sign)


def tag_yaw(pts: Sequence[Point]) -> float:
    """Angle of the tag's +x axis in the image, in (-pi, pi] (thesis eq. 4.1, with atan2).

    The two edges along +x (TL->TR, BL->BR) and the two along +y (TL->BL, TR->BR, turned by
    -90 deg in the image: (dx, dy) -> (dy, -dx)) are summed before the atan2."""
    (tlx, tly), (trx, try_), (brx, bry), (blx, bly) = pts[0], pts[1], pts[2], pts[3]
    dx = (trx - tlx) + (brx - blx) + (bly - tly) + (bry - try_)
    dy = (try_ - tly) + (bry - bly) - (blx - tlx) - (brx - trx)
    return math.atan2(dy, dx)


class FeatureAreaNormalized:
    """an = Z* sqrt(a*/a) (thesis 4.2). Parallel to the image plane an equals the depth Z."""

    @staticmethod
    def value(m: Moments, a_star: float, z_star: float) -> float:
        return z_star * math.sqrt(a_star / m.m00)

    @staticmethod
    def interaction(an: float, xn: float, yn: float, z: float) -> Row6:
        """L_an for a target plane parallel to the image plane (ViSP), C = 1/Z."""
        C = 1.0 / z
        return (0.0, 0.0, -an * C, -1.5 * yn, 1.5 * xn, 0.0)


class FeatureGravityCenterNormalized:
    """xn = an xg, yn = an yg (thesis 4.2): parallel, the metric offsets of the tag centre."""

    @staticmethod
    def value(m: Moments, an: float) -> tuple[float, float]:
        return (an * m.xg, an * m.yg)

    @staticmethod
    def interaction(m: Moments, an: float, xn: float, yn: float, z: float) -> tuple[Row6, Row6]:
        """L_xn, L_yn for a parallel target plane (ViSP), n_ij = mu_ij / m00, C = 1/Z."""
        C = 1.0 / z
        n20, n02, n11 = m.mu20 / m.m00, m.mu02 / m.m00, m.mu11 / m.m00
        xg, yg = m.xg, m.yg
        L_xn = (-an * C, 0.0, 0.0, 4.0 * an * n11 - xg * yn / 2.0,
                -an * (1.0 + 4.0 * n20) + xn * xg / 2.0, yn)
        L_yn = (0.0, -an * C, 0.0, an * (1.0 + 4.0 * n02) - yn * yg / 2.0,
                -4.0 * an * n11 + xg * yn / 2.0, -xn)
        return L_xn, L_yn


class FeatureYaw:
    """theta: the tag's in-plane orientation; moves with -wz (parallel case)."""

    @staticmethod
    def value(pts: Sequence[Point]) -> float:
        return tag_yaw(pts)

    @staticmethod
    def interaction() -> Row6:
        return (0.0, 0.0, 0.0, 0.0, 0.0, -1.0)


@dataclass(frozen=True, slots=True)
class DesiredFeatures:
    """s* and what defines it: a* (normalized area), Z* (goal depth), the projected corners."""

    s_star: FeatureVector
    a_star: float
    z_star: float
    corners_norm: tuple[Point, Point, Point, Point]
    corners_px: tuple[Point, Point, Point, Point]


def tag_corners(tag_size: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """TL, TR, BR, BL of the black square in the tag frame {O} (x right of the print, y down)."""
    h = tag_size / 2.0
    return ((-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0))


def project_tag(R_cam_tag: Mat3, t_cam_tag: Vec3, tag_size: float) -> list[Point]:
    """Normalized image points of the corners of a tag at pose (R, t) in the camera frame.

    Raises ValueError when a corner is not in front of the camera."""
    out: list[Point] = []
    for P in tag_corners(tag_size):
        X, Y, Z = matvec(R_cam_tag, P)
        X, Y, Z = X + t_cam_tag[0], Y + t_cam_tag[1], Z + t_cam_tag[2]
        if Z <= 1e-6:
            raise ValueError("tag corner behind the camera")
        out.append((X / Z, Y / Z))
    return out


def desired_features(R_cam_tag: Mat3, t_cam_tag: Vec3, tag_size: float,
                     camera: CameraModel) -> DesiredFeatures:
    """F1: s* from the goal pose cdMo and the tag size: project the corners, take the same moments
    (a*, xg*, yg*, theta*); Z* is the depth of cdMo, an* = Z*, xn* = Z* xg*, yn* = Z* yg*."""
    pts = project_tag(R_cam_tag, t_cam_tag, tag_size)
    m = polygon_moments(pts)
    z_star = t_cam_tag[2]
    an = z_star  # an* = Z* sqrt(a*/a*)
    xn, yn = FeatureGravityCenterNormalized.value(m, an)
    s_star = FeatureVector(xn=xn, yn=yn, an=an, theta=tag_yaw(pts))
    px = tuple(camera.to_pixel(x, y) for x, y in pts)
    return DesiredFeatures(s_star=s_star, a_star=m.m00, z_star=z_star,
                           corners_norm=tuple(pts), corners_px=px)  # type: ignore[arg-type]


def current_features(pts: Sequence[Point], a_star: float, z_star: float) -> tuple[FeatureVector, Moments]:
    """F2: s from the detected corners (normalized coordinates, TL, TR, BR, BL)."""
    m = polygon_moments(pts)
    an = FeatureAreaNormalized.value(m, a_star, z_star)
    xn, yn = FeatureGravityCenterNormalized.value(m, an)
    return FeatureVector(xn=xn, yn=yn, an=an, theta=tag_yaw(pts)), m


def error(s: FeatureVector, s_star: FeatureVector) -> tuple[float, float, float, float]:
    """F3: e = s - s* (thesis eq. 2.1), the yaw part wrapped to (-pi, pi]."""
    return (s.xn - s_star.xn, s.yn - s_star.yn, s.an - s_star.an, wrap_pi(s.theta - s_star.theta))


def interaction_matrix(s: FeatureVector, m: Moments, z: float) -> tuple[Row6, Row6, Row6, Row6]:
    """L_s (4x6) for s = (xn, yn, an, theta) in the parallel-plane case (thesis eq. 4.3 before the
    simplification to -I4); ``z`` the depth estimate."""
    L_xn, L_yn = FeatureGravityCenterNormalized.interaction(m, s.an, s.xn, s.yn, z)
    L_an = FeatureAreaNormalized.interaction(s.an, s.xn, s.yn, z)
    return (L_xn, L_yn, L_an, FeatureYaw.interaction())
