"""Ground-truth figures of a flight: where the camera should be, how far it is, when it settled.

Pure functions on schema messages; used by ``ibvs demo``, ``ibvs plot`` and ``bench/flight.py``.
Frames: world (z up), tag frame {O} (x right of the printed tag, y toward its bottom, z into the
ground), camera optical frame {C}. A tag with yaw 0 has the top of its print toward world +x, so
R_world_tag(yaw=0) has columns x_O = -y_w, y_O = -x_w, z_O = -z_w.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas import CameraInfo, Pose, Quaternion, State, TagInfo
from services.controller.geometry import quat_to_matrix, rot_z


def quat_to_R(q: Quaternion | Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalized first (the controller's formula)."""
    x, y, z, w = q.as_list() if isinstance(q, Quaternion) else q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return np.array(quat_to_matrix(x / n, y / n, z / n, w / n))


def Rz(yaw: float) -> np.ndarray:
    return np.array(rot_z(yaw))


# x_O = -y_w, y_O = -x_w, z_O = -z_w for a yaw-0 tag
R_WORLD_TAG0 = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def tag_pose_world(tag: TagInfo) -> tuple[np.ndarray, np.ndarray]:
    """(t_world_tag, R_world_tag) of a tag of the world file."""
    return np.array(tag.position.as_list()), Rz(tag.yaw) @ R_WORLD_TAG0


def desired_camera_pose_world(tag: TagInfo, cdMo: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(t_world_cam*, R_world_cam*): wMc* = wMo (c*Mo)^-1."""
    t_wo, R_wo = tag_pose_world(tag)
    R_co = quat_to_R(cdMo.orientation)
    t_co = np.array(cdMo.position.as_list())
    R_oc = R_co.T
    t_oc = -R_oc @ t_co
    return t_wo + R_wo @ t_oc, R_wo @ R_oc


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking R_a to R_b."""
    c = (float(np.trace(R_a.T @ R_b)) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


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


def rpy_deg(q: Quaternion) -> tuple[float, float, float]:
    """Roll, pitch, yaw (deg) of a body->world quaternion (ZYX convention)."""
    R = quat_to_R(q)
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)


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
