"""The goal / feedback / result protocol (the thesis' ROS action on zenoh), split by side:

- :mod:`services.common.action`: the wire (read its docstring), :class:`ActionType` and the
  ``servo`` action (:data:`SERVO`);
- :mod:`services.common.action_server`: :class:`ActionServer`, :class:`GoalHandle`;
- :mod:`services.common.action_client`: :class:`ActionClient`, :class:`GoalEvent`.

The names are re-exported here: ``from services.common.protocol import ActionClient`` keeps working.
"""

from __future__ import annotations

from services.common.action import (
    MAX_WALL_TIMEOUT_S,
    SERVER_SERVICE,
    SERVO,
    TERMINAL,
    ActionType,
    new_goal_id,
)
from services.common.action_client import (
    DEFAULT_OUTAGE_S,
    LINK_GRACE_S,
    ActionClient,
    EventKind,
    GoalEvent,
    ServerUnavailable,
    check_wall_timeout,
)
from services.common.action_server import PENDING_MAX, RESULTS_KEPT, ActionServer, GoalHandle
from services.common.bus import CallError

__all__ = ["ActionServer", "ActionClient", "ActionType", "GoalHandle", "GoalEvent", "ServerUnavailable",
           "CallError", "TERMINAL", "SERVO", "SERVER_SERVICE", "MAX_WALL_TIMEOUT_S", "PENDING_MAX",
           "RESULTS_KEPT", "DEFAULT_OUTAGE_S", "LINK_GRACE_S", "EventKind", "check_wall_timeout",
           "new_goal_id"]
