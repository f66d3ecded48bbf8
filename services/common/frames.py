"""Frames everybody uses, in one place: quaternions to matrices, the tag frame, the desired camera pose.

Frames: world (z up), body (FLU), tag frame {O} (x right of the printed tag, y toward its bottom, z
into the ground), camera optical frame {C} (x right, y down, z forward). A tag with yaw 0 has the
top of its print toward world +x, so R_world_tag(yaw=0) has columns x_O = -y_w, y_O = -x_w,
z_O = -z_w. numpy versions of :mod:`services.common.geometry`'s plain-float formulas, for tools,
plots and converters (the controller's per-frame maths stays in plain floats).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from schemas import Pose, Quaternion, TagInfo
from services.common.geometry import quat_to_matrix, rot_z

# x_O = -y_w, y_O = -x_w, z_O = -z_w for a yaw-0 tag
R_WORLD_TAG0_F = ((0.0, -1.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 0.0, -1.0))  # plain floats (geometry.Mat3)
R_WORLD_TAG0 = np.array(R_WORLD_TAG0_F)


def quat_to_R(q: Quaternion | Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalized first (the controller's formula)."""
    x, y, z, w = q.as_list() if isinstance(q, Quaternion) else q
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return np.array(quat_to_matrix(x / n, y / n, z / n, w / n))


def Rz(yaw: float) -> np.ndarray:
    return np.array(rot_z(yaw))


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


def rpy_deg(q: Quaternion) -> tuple[float, float, float]:
    """Roll, pitch, yaw (deg) of a body->world quaternion (ZYX convention)."""
    R = quat_to_R(q)
    roll = math.atan2(R[2, 1], R[2, 2])
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    yaw = math.atan2(R[1, 0], R[0, 0])
    return math.degrees(roll), math.degrees(pitch), math.degrees(yaw)
