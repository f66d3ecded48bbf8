"""The tag's image geometry: its corners in {O}, their projection, dense-polygon moments, yaw.

Conventions:
- Points are normalized image coordinates x = (u - cx)/fx, y = (v - cy)/fy (thesis eq. 2.6).
- The tag's corners come in the order of its printed image: TL, TR, BR, BL. The tag frame {O} has
  x toward the right of the print and y toward its bottom, so its corners are
  TL = (-h, -h, 0), TR = (h, -h, 0), BR = (h, h, 0), BL = (-h, h, 0) with h = size / 2.
- Seen from the camera (y down) TL, TR, BR, BL run clockwise on screen: the shoelace area is
  positive. A mirrored detection would give a negative area: moments are taken with the sign of
  the area divided out (|a|), so sqrt(a*/a) is always defined.
- The yaw is the angle of the tag's +x axis in the image, atan2 over the full circle, averaged
  over all four edges (the thesis' eq. 4.1 uses TL->TR only, with arctan: ambiguous by 90 deg).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from services.common.geometry import Mat3, Vec3, matvec

from .camera import Point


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


def tag_corners(tag_size: float) -> tuple[Vec3, Vec3, Vec3, Vec3]:
    """TL, TR, BR, BL of the black square in the tag frame {O} (x right of the print, y down)."""
    h = tag_size / 2.0
    return ((-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0))


def corners_in_camera(R_cam_tag: Mat3, t_cam_tag: Vec3, tag_size: float) -> list[Vec3]:
    """The corners TL, TR, BR, BL in the camera frame (m) for the tag at pose (R, t) in {C}."""
    out: list[Vec3] = []
    for P in tag_corners(tag_size):
        X, Y, Z = matvec(R_cam_tag, P)
        out.append((X + t_cam_tag[0], Y + t_cam_tag[1], Z + t_cam_tag[2]))
    return out


def project_tag(R_cam_tag: Mat3, t_cam_tag: Vec3, tag_size: float) -> list[Point]:
    """Normalized image points of the corners of a tag at pose (R, t) in the camera frame.

    Raises ValueError when a corner is not in front of the camera."""
    out: list[Point] = []
    for X, Y, Z in corners_in_camera(R_cam_tag, t_cam_tag, tag_size):
        if Z <= 1e-6:
            raise ValueError("tag corner behind the camera")
        out.append((X / Z, Y / Z))
    return out
