"""Every query gets an answer (issue 18): a full inbox answers 'busy' at once and counts it,
for a bare QueryInbox, every Server, and the goal intake. Real router, real queries."""

from __future__ import annotations

import threading
import time

import zenoh

from schemas import Diagnostics, DiagnosticsRequest, ErrorReply, WorldInfo, WorldRequest, decode, encode
from services.common.bus import INBOX_DEPTH, Node, error_reason, reply


class Replies:
    """Counts the replies of many concurrent gets (callback handlers: no thread per query)."""

    def __init__(self) -> None:
        self.ok = 0
        self.err: list[str] = []
        self.ended = 0
        self._lock = threading.Lock()

    def fire(self, session: zenoh.Session, key: str, n: int, payload: bytes | None = None) -> None:
        for _ in range(n):
            session.get(key, zenoh.handlers.Callback(self._on_reply, self._on_end), payload=payload,
                        timeout=30.0, consolidation=zenoh.ConsolidationMode.NONE)

    def _on_reply(self, r: zenoh.Reply) -> None:
        with self._lock:
            if r.ok is not None:
                self.ok += 1
            else:
                self.err.append(error_reason(r.err))

    def _on_end(self) -> None:
        with self._lock:
            self.ended += 1

    def wait_ended(self, n: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while self.ended < n:
            assert time.monotonic() < deadline, (self.ended, n, self.ok, len(self.err))
            time.sleep(0.02)


def test_full_query_inbox_answers_busy_at_once(node, settings):
    inbox = node.query_inbox(node.keys.servo_goal, depth=8)
    with Node("client", settings, liveliness=False, handle_signals=False, wait_s=10) as client:
        time.sleep(0.3)
        got = Replies()
        got.fire(client.session, node.keys.servo_goal, 50)
        got.wait_ended(42)  # the 42 that did not fit ended at once, nobody read the inbox yet
        assert got.ok == 0 and len(got.err) == 42 and all(e.startswith("busy") for e in got.err)
        assert inbox.busy == 42 and len(inbox) == 8
        while (q := inbox.recv(timeout=1.0)) is not None:
            with q:
                reply(q, WorldInfo())
        got.wait_ended(50)
        assert got.ok == 8  # every query answered: 8 served, 42 busy
    chan = next(c for c in node.diagnostics().channels if c.key == node.keys.servo_goal)
    assert chan.busy == 42 and chan.received == 8


def test_every_server_answers_every_query_of_a_burst(settings):
    release = threading.Event()

    def slow(_req: WorldRequest) -> WorldInfo:
        release.wait(10)
        return WorldInfo()

    n = INBOX_DEPTH + 150
    with Node("svc", settings, handle_signals=False, wait_s=10) as svc, \
            Node("client", settings, liveliness=False, handle_signals=False, wait_s=10) as client:
        svc.serve(svc.keys.sim_world, WorldRequest, slow)
        time.sleep(0.3)
        got = Replies()
        got.fire(client.session, svc.keys.sim_world, n, payload=encode(WorldRequest()))
        deadline = time.monotonic() + 20
        while len(got.err) < n - INBOX_DEPTH - 1:  # one is in the handler, INBOX_DEPTH wait
            assert time.monotonic() < deadline, (len(got.err), got.ok)
            time.sleep(0.02)
        release.set()
        got.wait_ended(n)
        assert got.ok + len(got.err) == n  # not one silent drop
        assert len(got.err) == n - INBOX_DEPTH - 1 and all("busy" in e for e in got.err)
        d = decode(next(iter(client.session.get(svc.keys.diag("svc"), payload=encode(DiagnosticsRequest()),
                                                timeout=5))).ok.payload.to_bytes(), Diagnostics)
        chan = next(c for c in d.channels if c.key == svc.keys.sim_world)
        assert chan.busy == len(got.err) and chan.received == got.ok


def test_busy_reply_is_an_error_reply_payload():
    # what clients decode: an ErrorReply, reason starting with 'busy'
    r = decode(encode(ErrorReply(reason="busy: 256 requests already wait on k; retry later")), ErrorReply)
    assert r.reason.startswith("busy")


def test_goal_burst_on_a_paused_server_every_query_answered(settings, tmp_path):
    """The issue's case: the server paused 0.5 s (SIGSTOP) while 1000 goals arrive. Each query
    gets at least one reply (accepted ... result, or an immediate 'busy' rejection), none ends
    silent (before: 355 of 1000 streams ended with no reply)."""
    import os
    import signal
    import subprocess
    import sys
    from pathlib import Path

    from schemas import Goal, Pose, Vector3

    stub = Path(__file__).with_name("servo_stub_server.py")
    env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot,
           "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    with (tmp_path / "stub.log").open("w") as log:
        proc = subprocess.Popen([sys.executable, str(stub)], env=env, stdout=log, stderr=subprocess.STDOUT)
    try:
        with Node("client", settings, liveliness=False, handle_signals=False, wait_s=10) as client:
            from services.common.bus import wait_for_liveliness

            assert wait_for_liveliness(client.session, client.keys.alive("controller"), 30)
            per_query: list[list[int]] = []  # [replies, ended]
            lock = threading.Lock()
            goal = encode(Goal(tag_id=0, pose=Pose(position=Vector3(z=1000.0))))  # runs until preempted
            proc.send_signal(signal.SIGSTOP)
            try:
                for _ in range(1000):
                    box = [0, 0]
                    per_query.append(box)

                    def on_reply(_r, box=box):
                        with lock:
                            box[0] += 1

                    def on_end(box=box):
                        with lock:
                            box[1] += 1

                    client.session.get(client.keys.servo_goal, zenoh.handlers.Callback(on_reply, on_end),
                                       payload=goal, timeout=120.0,
                                       consolidation=zenoh.ConsolidationMode.NONE)
                time.sleep(0.5)
            finally:
                proc.send_signal(signal.SIGCONT)
            deadline = time.monotonic() + 110
            while True:
                with lock:
                    ended = sum(b[1] for b in per_query)
                if ended >= 999:  # the last goal runs on: it is never preempted
                    break
                assert time.monotonic() < deadline, ended
                time.sleep(0.1)
            with lock:
                silent = sum(1 for b in per_query if b[1] and b[0] == 0)
            d = decode(next(iter(client.session.get(client.keys.diag("controller"), timeout=5)))
                       .ok.payload.to_bytes(), Diagnostics)
    finally:
        proc.kill()
        proc.wait()
    assert silent == 0
    assert d.counters["goals_busy"] > 0  # 1000 > the goals a paused loop may queue: said 'busy'
