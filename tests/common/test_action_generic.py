"""Another action is a new schema, not a new protocol (issue 26): a toy ``count`` action with
its own Goal/Feedback/Result models, served by the shipped ActionServer and followed by the
shipped ActionClient over a real router, on its own keys (``count/*``)."""

from __future__ import annotations

import threading
from typing import Literal

from pydantic import BaseModel, Field

from schemas import GoalAccepted, StatusRequest
from services.common.action import ActionType
from services.common.action_client import ActionClient
from services.common.action_server import ActionServer
from services.common.bus import Node


class CountGoal(BaseModel):
    n: int = Field(ge=0)


class CountFeedback(BaseModel):
    goal_id: str
    i: int


class CountResult(BaseModel):
    goal_id: str
    status: str
    message: str = ""
    total: int = 0


class CountReply(BaseModel):
    type: Literal["accepted", "feedback", "result"]
    accepted: GoalAccepted | None = None
    feedback: CountFeedback | None = None
    result: CountResult | None = None


class CountStatus(BaseModel):
    active: bool
    last: CountResult | None = None


def _status(server: ActionServer, req: StatusRequest | None) -> CountStatus:
    return CountStatus(active=server.active is not None, last=server.last_result)


COUNT = ActionType("count", CountGoal, CountFeedback, CountResult, CountReply, CountStatus, _status,
                   lambda h, status, message: CountResult(goal_id=h.goal_id, status=status, message=message))


def test_a_new_action_type_runs_on_the_same_server_and_client(settings, node):
    with Node("counter", settings, handle_signals=False, wait_s=10) as srv_node:
        server = ActionServer(srv_node, stream_feedback_period_s=0.0, action=COUNT)
        srv_node.ready()  # the liveliness token the client waits for
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                h = server.poll(timeout=0.02)
                if h is None:
                    continue
                if h.goal.n > 100:
                    h.reject("too many")
                    continue
                h.accept()
                for i in range(h.goal.n):
                    h.feedback(CountFeedback(goal_id=h.goal_id, i=i))
                h.finish(CountResult(goal_id=h.goal_id, status="SUCCEEDED", total=h.goal.n))

        t = threading.Thread(target=serve, daemon=True)
        t.start()
        try:
            client = ActionClient(node.session, node.keys, server="counter", action=COUNT)
            events = list(client.send(CountGoal(n=3), server_timeout=20))
            assert [e.kind for e in events] == ["accepted", "feedback", "feedback", "feedback", "result"]
            assert [e.feedback.i for e in events[1:4]] == [0, 1, 2]
            assert isinstance(events[-1].result, CountResult) and events[-1].result.total == 3
            assert [e.kind for e in client.send(CountGoal(n=500))] == ["rejected"]
            st = client.status()
            assert isinstance(st, CountStatus) and not st.active and st.last.status == "REJECTED"
            assert node.keys.ns + "/count/goal" == COUNT.key(node.keys, "goal")
        finally:
            stop.set()
            t.join(5)
