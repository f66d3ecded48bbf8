"""What this robot offers beyond the contract (``RobotInfo.provides``), and a clear sentence when
it does not: tools that need ground truth, a reset or the world ask here first instead of waiting
for a ``state`` that will never come (docs/robot.md, "Optional parts")."""

from __future__ import annotations

import zenoh

from schemas import Keys, RobotInfo, RobotInfoRequest
from services.common.bus import CallError, call

WHAT = {"state": "ground truth (state)", "reset": "reset (sim/reset)",
        "world": "world description (sim/world)", "lockstep": "lockstep clock"}


def query_robot_info(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> RobotInfo | None:
    """The vehicle's ``robot/info``, or None when no vehicle answers within ``timeout`` s."""
    try:
        return call(session, keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=timeout)
    except CallError:
        return None


def capability_gap(info: RobotInfo | None, capability: str) -> str | None:
    """Why this robot lacks ``capability`` ('state', 'reset', 'world', 'lockstep'), or None when it
    has it. ``info`` None: no vehicle answered ``robot/info``."""
    what = WHAT.get(capability, capability)
    if info is None:
        return (f"this robot has no {what}: no vehicle answers robot/info (a camera alone or a replay; "
                f"only a simulator has it)")
    if capability in info.provides:
        return None
    return f"this robot ({info.kind}: {info.name or 'unnamed'}) has no {what}: only a simulator has it"
