"""A minimal action server process for protocol tests, built on the shipped ActionServer.

Goal semantics (test-only): tag_id < 0 -> rejected; otherwise accepted, then one feedback every
20 ms; SUCCEEDED after ``round(pose.position.z * 10)`` feedbacks (z = 1 -> 10 feedbacks);
z >= 100 -> runs until canceled or preempted.
Usage: python servo_stub_server.py  (bus settings from IBVS_ENDPOINT / IBVS_ROBOT)
"""

from __future__ import annotations

import time

from schemas import Features, Feedback, Header, Result, Twist
from services.common.bus import BusSettings, Node
from services.common.logs import setup_logging
from services.common.protocol import ActionServer, GoalHandle


def main() -> None:
    setup_logging("INFO", "stub")
    with Node("controller", BusSettings.from_env()) as node:
        server = ActionServer(node, stream_feedback_period_s=0.0)
        node.ready()
        active: GoalHandle | None = None
        n = 0
        while not node.stopped:
            h = server.poll(timeout=0.02)
            if h is not None:
                if h.goal.tag_id < 0:
                    h.reject(f"tag id {h.goal.tag_id} < 0")
                else:
                    h.accept(stamp=time.monotonic())
                    active, n = h, 0
            if active is not None and active.active:
                n += 1
                z = Features()
                active.feedback(Feedback(goal_id=active.goal_id, stamp=0.0, seq=n, phase="SERVOING",
                                         tag_visible=True, error=z, error_norm=1.0 / n, s=z,
                                         s_star=z, command=Twist(header=Header(stamp=0.0, seq=n))))
                if active.goal.pose.position.z < 100 and n >= round(active.goal.pose.position.z * 10):
                    active.finish(Result(goal_id=active.goal_id, status="SUCCEEDED",
                                         final_error=1.0 / n, iterations=n, message="done"))
                    active = None


if __name__ == "__main__":
    main()
