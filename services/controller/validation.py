"""Goal validation: every rule of the controller issue, each with its own reason.

A goal that passes becomes a :class:`ServoTask` (its feature set and law, desired features,
tag size, tolerances, timeout). The target not being in view is NOT a rejection (the server
waits ``acquire_timeout``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas import TAG_FAMILIES, Goal, clip, tag_id_range
from services.common.geometry import Mat3, Vec3, quat_to_matrix

from .camera import ControllerCamera
from .features import DesiredFeatures, desired_features
from .featureset import FeatureSet, GoalRef, Row6, TagView, desired_view, feature_set
from .laws import check_pair
from .params import Params


class GoalInvalid(ValueError):
    """The goal is rejected; ``str(exc)`` is the reason sent to the client."""


@dataclass(frozen=True, slots=True)
class ServoTask:
    tag_id: int
    tag_family: str
    tag_size: float
    R_cam_tag: Mat3
    t_cam_tag: Vec3
    desired: DesiredFeatures
    """the moment set's s* and the goal's projection (the stop test, overlays)"""
    tol_translation: float
    tol_rotation: float
    timeout_s: float
    features: FeatureSet
    """the goal's feature set (``Goal.features``): what the law servoes on"""
    law: str
    """the control law's name (parameter ``law`` at acceptance)"""
    ref: GoalRef
    view_star: TagView
    s_star: tuple[float, ...]
    """s* of ``features``"""
    L_star: tuple[Row6, ...]
    """L_s at the desired view (depths from the goal pose)"""
    hold: bool = False
    """``Goal.hold``: keep servoing at the goal after SUCCEEDED (station keeping)"""


def _finite(name: str, v: float | None) -> None:
    if v is not None and (isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)):
        raise GoalInvalid(f"{name} must be a finite number, got {v!r}")


def validate_goal(goal: Goal, params: Params, camera: ControllerCamera | None) -> ServoTask:
    """The task for ``goal``, or :class:`GoalInvalid` with the reason."""
    if goal.tag_family not in TAG_FAMILIES:  # the schema allows only these; a Goal built in-process may not
        raise GoalInvalid(clip(f"unknown tag family {goal.tag_family!r} (known: {', '.join(TAG_FAMILIES)})"))
    id_lo, id_hi = tag_id_range(goal.tag_family)
    if goal.tag_id < 0:
        raise GoalInvalid(f"tag id {goal.tag_id} is negative: AprilTag ids are >= 0 "
                          f"({goal.tag_family} has ids {id_lo}-{id_hi})")
    if goal.tag_id > id_hi:
        # rejected before acceptance: the goal that is flying is not preempted for a goal that
        # could never run (it would wait acquire_timeout for 'target not found')
        raise GoalInvalid(clip(f"tag id {goal.tag_id} is outside the {goal.tag_family} family "
                               f"(ids {id_lo}-{id_hi})"))
    try:
        fs = feature_set(goal.features)
    except KeyError as exc:
        raise GoalInvalid(f"features: {exc.args[0]}") from None
    law = params["law"]
    if (why := check_pair(law, fs.name)) is not None:
        raise GoalInvalid(f"features {fs.name!r}: {why}")
    p, q = goal.pose.position, goal.pose.orientation
    for name, v in (("pose.position.x", p.x), ("pose.position.y", p.y), ("pose.position.z", p.z),
                    ("pose.orientation.x", q.x), ("pose.orientation.y", q.y),
                    ("pose.orientation.z", q.z), ("pose.orientation.w", q.w),
                    ("tag_size", goal.tag_size), ("tolerance_translation", goal.tolerance_translation),
                    ("tolerance_rotation", goal.tolerance_rotation), ("timeout_s", goal.timeout_s)):
        _finite(name, v)
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if abs(norm - 1.0) > 1e-3:
        hint = (" (the thesis' example goal uses (0, 0, 0, 0), which is not a rotation; for the tag "
                "upright in the image use (0, 0, 0, 1))") if norm < 1e-9 else ""
        raise GoalInvalid(f"pose.orientation ({q.x:g}, {q.y:g}, {q.z:g}, {q.w:g}) has norm {norm:.6g}, "
                          f"not within 1e-3 of 1: it is not a unit quaternion{hint}")
    for name, v in (("tag_size", goal.tag_size), ("tolerance_translation", goal.tolerance_translation),
                    ("tolerance_rotation", goal.tolerance_rotation), ("timeout_s", goal.timeout_s)):
        if v is not None and v <= 0.0:
            raise GoalInvalid(f"{name} must be positive, got {v!r}")
    R = quat_to_matrix(q.x / norm, q.y / norm, q.z / norm, q.w / norm)
    # tag normal (its z axis, into the ground) vs the optical axis: must be parallel
    tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, R[2][2]))))
    max_tilt = params["max_goal_tilt_deg"]
    if tilt_deg > max_tilt:
        raise GoalInvalid(f"desired orientation tilts the tag plane {tilt_deg:.1f} deg from the image "
                          f"plane (max {max_tilt:g} deg): a 4-DOF aerial robot cannot hold a tilted "
                          f"camera; only a rotation about the optical axis (yaw) is reachable")
    lo, hi = params["min_depth"], params["max_depth"]
    if not lo <= p.z <= hi:
        raise GoalInvalid(f"desired depth pose.position.z = {p.z:g} m is outside [{lo:g}, {hi:g}] m")
    if camera is None:
        raise GoalInvalid("camera intrinsics unknown: no camera/info received yet")
    size = goal.tag_size if goal.tag_size is not None else params.tag_size(goal.tag_id)
    t = (p.x, p.y, p.z)
    try:
        desired = desired_features(R, t, size, camera)
    except ValueError as exc:
        raise GoalInvalid(f"desired tag projection is invalid: {exc}") from None
    margin = params["image_margin_px"]
    for name, (u, v) in zip(("top-left", "top-right", "bottom-right", "bottom-left"), desired.corners_px,
                            strict=True):
        if not camera.inside(u, v, margin):
            raise GoalInvalid(f"desired tag projection leaves the image: {name} corner at "
                              f"({u:.1f}, {v:.1f}) px is not inside {camera.width}x{camera.height} "
                              f"with a {margin:g} px margin")
    ref = GoalRef(a_star=desired.a_star, z_star=desired.z_star, tag_size=size)
    view_star = desired_view(desired.corners_norm, desired.corner_depths)
    s_star = fs.value(view_star, ref)
    return ServoTask(
        tag_id=goal.tag_id, tag_family=goal.tag_family, tag_size=size, R_cam_tag=R, t_cam_tag=t,
        desired=desired, features=fs, law=law, ref=ref, view_star=view_star, s_star=s_star,
        L_star=fs.interaction(view_star, ref, s_star),
        tol_translation=goal.tolerance_translation or params["tol/error/translation"],
        tol_rotation=goal.tolerance_rotation or params["tol/error/rotation"],
        timeout_s=goal.timeout_s or params["goal_timeout"], hold=goal.hold,
    )
