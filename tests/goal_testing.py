"""A goal run in a thread with its events timed, and a sim reset: shared by the fault tests."""

from __future__ import annotations

import math
import threading
import time

from schemas import Goal, Pose, Quaternion, Vector3
from services.common.protocol import ActionClient, GoalEvent

GOAL = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0), orientation=Quaternion()), timeout_s=60.0)


class GoalRunner:
    """Runs one goal in a thread, keeping every event with its wall arrival time."""

    def __init__(self, client: ActionClient, goal: Goal = GOAL) -> None:
        self.events: list[tuple[float, GoalEvent]] = []
        self._t = threading.Thread(target=self._run, args=(client, goal), daemon=True)
        self._t.start()

    def _run(self, client: ActionClient, goal: Goal) -> None:
        for ev in client.send(goal, server_timeout=20):
            self.events.append((time.monotonic(), ev))

    def wait_feedback(self, n: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while sum(e.kind == "feedback" for _, e in self.events) < n:
            assert time.monotonic() < deadline, f"no feedback: {self.events[-3:]}"
            time.sleep(0.02)

    def join(self, timeout: float = 60.0) -> GoalEvent:
        self._t.join(timeout)
        assert not self._t.is_alive(), "goal did not end"
        return self.events[-1][1]


def reset(node, x, y, z, yaw_deg):
    from schemas import ResetRequest, ResetResponse

    r = node.call(node.keys.sim_reset, ResetRequest(x=x, y=y, z=z, yaw=math.radians(yaw_deg)), ResetResponse,
                  timeout=20)
    assert r.ok, r.message
