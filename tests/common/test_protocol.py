"""Goal / feedback / result protocol against a real router and a real server process."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from schemas import Goal, Pose, Quaternion, Result, Vector3
from services.common.protocol import ActionClient, ServerUnavailable

STUB = Path(__file__).with_name("servo_stub_server.py")
REPO = Path(__file__).resolve().parents[2]


def goal(z: float = 1.0, tag_id: int = 0) -> Goal:
    return Goal(tag_id=tag_id, pose=Pose(position=Vector3(z=z), orientation=Quaternion()))


@pytest.fixture
def server(settings, tmp_path):
    env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot,
           "PYTHONPATH": str(REPO)}
    log = (tmp_path / "stub.log").open("w")
    proc = subprocess.Popen([sys.executable, str(STUB)], env=env, stdout=log, stderr=subprocess.STDOUT)
    yield proc
    if proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.fixture
def client(node, server):
    c = ActionClient(node.session, node.keys)
    assert c.wait_for_server(20), "stub server did not come up"
    return c


def test_accept_feedback_in_order_result_last(client):
    events = list(client.send(goal(1.0)))
    kinds = [e.kind for e in events]
    assert kinds[0] == "accepted"
    assert kinds[-1] == "result" and kinds.count("result") == 1
    assert set(kinds[1:-1]) == {"feedback"}
    seqs = [e.feedback.seq for e in events if e.kind == "feedback"]
    assert seqs == sorted(seqs) and len(seqs) == 10
    res = events[-1].result
    assert res.status == "SUCCEEDED" and res.goal_id == events[0].accepted.goal_id
    assert res.iterations == 10


def test_reject_with_reason(client):
    events = list(client.send(goal(1.0, tag_id=-3)))
    assert [e.kind for e in events] == ["rejected"]
    assert "tag id -3 < 0" in events[0].text


def test_observers_see_feedback_and_result(client, node):
    results = node.subscriber(node.keys.servo_result, Result)
    time.sleep(0.3)
    list(client.send(goal(0.5)))
    r = results.recv(timeout=5)
    assert r is not None and r.status == "SUCCEEDED"


def test_preempt_old_stream_ends_preempted(client):
    first = client.send(goal(1000.0))  # runs until preempted
    ev = next(first)
    assert ev.kind == "accepted"
    second_events: list = []
    t = threading.Thread(target=lambda: second_events.extend(client.send(goal(0.5))))
    t.start()
    rest = list(first)
    t.join(10)
    assert rest[-1].kind == "result" and rest[-1].result.status == "PREEMPTED"
    assert second_events[-1].result.status == "SUCCEEDED"


def test_cancel(client):
    stream = client.send(goal(1000.0))
    acc = next(stream)
    assert acc.kind == "accepted"
    st = client.status()
    assert st.active and st.goal_id == acc.accepted.goal_id
    assert next(stream).kind == "feedback"
    resp = client.cancel()
    assert resp.ok and resp.goal_id == acc.accepted.goal_id
    rest = list(stream)
    assert rest[-1].result.status == "CANCELED"
    # a server without end_result: the figures of the goal's last feedback (the stub: |e| = 1/n)
    res = rest[-1].result
    assert res.iterations >= 1 and res.final_error == pytest.approx(1.0 / res.iterations)
    assert not client.cancel().ok  # nothing left to cancel
    assert not client.status().active


def test_server_killed_mid_goal_reported_lost_within_2s(client, server):
    stream = client.send(goal(1000.0))
    assert next(stream).kind == "accepted"
    next(stream)
    t0 = time.monotonic()
    server.send_signal(signal.SIGKILL)
    last = None
    for ev in stream:
        last = ev
    assert last is not None and last.kind == "lost", last
    assert time.monotonic() - t0 < 2.0


def test_no_server_clear_error(node):
    c = ActionClient(node.session, node.keys)
    with pytest.raises(ServerUnavailable, match="is the controller running"):
        list(c.send(goal(), server_timeout=0.5))


def test_sigterm_shuts_service_down_within_2s(client, server):
    t0 = time.monotonic()
    server.send_signal(signal.SIGTERM)
    assert server.wait(5) == 0
    assert time.monotonic() - t0 < 2.0
