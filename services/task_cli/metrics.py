"""Ground-truth figures of a flight: where the camera should be, how far it is, when it settled.

Pure functions on schema messages; used by ``ibvs demo``, ``ibvs plot`` and ``bench/flight.py``.
The frames and their maths are :mod:`services.common.frames`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas import CameraInfo, State, TagInfo
from services.common.frames import quat_to_R, rotation_angle, tag_pose_world


@dataclass(frozen=True)
class PoseError:
    stamp: float
    position_m: float
    angle_deg: float  # full rotation angle between actual and desired camera orientation
    yaw_deg: float  # signed heading error of the camera about world z
    offset_world: tuple[float, float, float]


def camera_error(state: State, desired: tuple[np.ndarray, np.ndarray]) -> PoseError:
    """Ground-truth error of the camera optical frame against the desired camera pose."""
    t_des, R_des = desired
    t = np.array(state.camera.position.as_list())
    R = quat_to_R(state.camera.orientation)
    d = t - t_des
    # heading of the camera's image-x axis projected on the ground plane
    yaw = math.atan2(R[1, 0], R[0, 0]) - math.atan2(R_des[1, 0], R_des[0, 0])
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    return PoseError(state.header.stamp, float(np.linalg.norm(d)), math.degrees(rotation_angle(R_des, R)),
                     math.degrees(yaw), (float(d[0]), float(d[1]), float(d[2])))


def settling_time(errors: Sequence[PoseError], t0: float, *, tol_m: float = 0.01,
                  tol_deg: float = 0.5) -> float | None:
    """Sim seconds from ``t0`` until the error stays within tolerance to the end of ``errors``;
    None when it never settles (or is outside tolerance at the last sample)."""
    after = [e for e in errors if e.stamp >= t0]
    if not after or after[-1].position_m > tol_m or after[-1].angle_deg > tol_deg:
        return None
    settle = after[0].stamp
    for e in after:
        if e.position_m > tol_m or e.angle_deg > tol_deg:
            settle = None
        elif settle is None:
            settle = e.stamp
    return None if settle is None else max(0.0, settle - t0)


def overshoot_m(errors: Sequence[PoseError], t0: float, start_offset: Sequence[float]) -> float:
    """Largest excursion past the goal along the initial approach direction (m, >= 0)."""
    d0 = np.array(start_offset, dtype=float)
    n = float(np.linalg.norm(d0))
    if n < 1e-9:
        return 0.0
    u = d0 / n
    worst = 0.0
    for e in errors:
        if e.stamp >= t0:
            worst = max(worst, -float(np.dot(np.array(e.offset_world), u)))
    return worst


def path_length_m(states: Sequence[State]) -> float:
    """Length of the camera's ground-truth path through ``states`` (m)."""
    p = np.array([s.camera.position.as_list() for s in states])
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def tag_corners_px(state: State, tag: TagInfo, info: CameraInfo) -> list[tuple[float, float]]:
    """Where the tag's corners (TL, TR, BR, BL) are in the image at ``state`` (ground truth,
    pinhole, pixels); a corner behind the camera gets inf."""
    t_wo, R_wo = tag_pose_world(tag)
    t_wc = np.array(state.camera.position.as_list())
    R_wc = quat_to_R(state.camera.orientation)
    h = tag.size / 2.0
    out = []
    for c in ((-h, -h, 0.0), (h, -h, 0.0), (h, h, 0.0), (-h, h, 0.0)):
        p_c = R_wc.T @ (t_wo + R_wo @ np.array(c) - t_wc)
        if p_c[2] <= 1e-6:
            out.append((math.inf, math.inf))
            continue
        out.append((info.fx * p_c[0] / p_c[2] + info.cx, info.fy * p_c[1] / p_c[2] + info.cy))
    return out


def border_margin_px(corners: Sequence[tuple[float, float]], info: CameraInfo) -> float:
    """Smallest distance of a corner to the image border (px; negative: outside the image)."""
    m = math.inf
    for u, v in corners:
        if not (math.isfinite(u) and math.isfinite(v)):
            return -math.inf
        m = min(m, u + 0.5, info.width - 0.5 - u, v + 0.5, info.height - 0.5 - v)
    return m
