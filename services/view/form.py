"""The page's forms -> wire requests, with one clear message per bad input (pure; no zenoh).

The page sends the raw text of its inputs; the server is the one place that checks them, so a
bad value never reaches the bus: :class:`FormError` carries the message the page shows. The
goal and the reset themselves are built by the operator facade (:mod:`services.common.operator`,
degrees here as there).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from schemas import Goal, ResetRequest
from services.common.operator import DEFAULT_FEATURES, OperatorInputError, build_goal, reset_request
from services.common.operator import depth_range as depth_range  # re-exported: the bridge reads it here

GOAL_FIELDS = (("depth", "depth (m)"), ("x", "x (m)"), ("y", "y (m)"), ("yaw", "yaw (deg)"))
RESET_FIELDS = (("x", "x world (m)"), ("y", "y world (m)"), ("z", "z world (m)"), ("yaw", "yaw world (deg)"))


class FormError(ValueError):
    """Bad form input: ``str(err)`` is the message shown on the page."""


def number(data: Mapping[str, object], name: str, label: str) -> float:
    """A finite number from a form field (text or number); FormError naming the label otherwise."""
    raw = data.get(name)
    if isinstance(raw, bool) or raw is None:
        raise FormError(f"{label}: a number is required")
    if isinstance(raw, int | float):
        v = float(raw)
    elif isinstance(raw, str):
        text = raw.strip()
        if not text:
            raise FormError(f"{label}: a number is required")
        try:
            v = float(text)
        except ValueError:
            raise FormError(f"{label}: {raw!r} is not a number") from None
    else:
        raise FormError(f"{label}: a number is required")
    if not math.isfinite(v):
        raise FormError(f"{label}: {raw!r} is not a finite number")
    return v


def tag_id(data: Mapping[str, object]) -> int:
    raw = data.get("tag_id")
    if raw is None or raw == "":
        raise FormError("no tag selected: click a tag in the camera picture first")
    if isinstance(raw, bool) or not isinstance(raw, int) or raw < 0:
        raise FormError(f"tag id {raw!r}: expected an AprilTag id (an integer >= 0)")
    return raw


def goal_from_form(data: Mapping[str, object], depth_range: tuple[float, float] | None) -> Goal:
    """The goal of the form: hover ``depth`` m above the selected tag, offset (x, y) m in the
    camera frame and turned ``yaw`` deg about the optical axis, servoing on the feature set
    ``features`` (default moments; as ``ibvs task send``).

    ``depth_range`` is the controller's [min_depth, max_depth] (m), read from ``servo/params``
    when the goal is sent; None when the controller did not say (it still rejects with a reason).
    """
    tid = tag_id(data)
    depth, x, y, yaw_deg = (number(data, n, label) for n, label in GOAL_FIELDS)
    if depth_range is not None:
        lo, hi = depth_range
        if not lo <= depth <= hi:
            raise FormError(f"depth (m): {depth:g} is outside the controller's range [{lo:g}, {hi:g}] m")
    family = data.get("tag_family", "36h11")
    if not isinstance(family, str):
        raise FormError("tag family: expected a name")
    features = data.get("features") or DEFAULT_FEATURES
    if not isinstance(features, str):
        raise FormError("feature set: expected a name")
    try:
        return build_goal(tid, depth=depth, x=x, y=y, yaw_deg=yaw_deg, family=family,
                          features=features.strip())
    except OperatorInputError as exc:
        raise FormError(str(exc)) from None


def reset_from_form(data: Mapping[str, object]) -> ResetRequest:
    """Body pose in the world frame (m, yaw deg) for ``sim/reset``; the sim checks the limits."""
    x, y, z, yaw_deg = (number(data, n, label) for n, label in RESET_FIELDS)
    try:
        return reset_request(x, y, z, yaw_deg)
    except OperatorInputError as exc:
        raise FormError(str(exc)) from None
