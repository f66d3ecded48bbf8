"""Bus layer against a real router: typed pub/sub, malformed input, queryables, shutdown."""

from __future__ import annotations

import signal
import subprocess
import time

import pytest

from schemas import Header, Twist, Vector3, WorldInfo, WorldRequest
from services.common.bus import BusError, BusSettings, CallError, Node, ServeError, open_session


def twist(seq: int) -> Twist:
    return Twist(header=Header(stamp=seq * 0.1, seq=seq), linear=Vector3(x=0.1))


def test_typed_pub_sub(node):
    sub = node.subscriber(node.keys.cmd_vel, Twist)
    pub = node.publisher(node.keys.cmd_vel, Twist)
    time.sleep(0.2)
    for i in range(5):
        pub.put(twist(i))
    got = [sub.recv(timeout=2) for _ in range(5)]
    assert [m.header.seq for m in got] == list(range(5))


def test_if_matched_publisher_sends_only_while_someone_subscribes(node, settings):
    """``if_matched``: while no subscriber matches (zenoh's matching status) a put is counted and
    not sent; one that joins gets every message from then on; after it leaves, none is sent."""
    from ibvs_testing import wait_until

    pub = node.publisher(node.keys.cmd_vel, Twist, if_matched=True)
    pub.put(twist(0))
    assert (pub.count, pub.unmatched) == (1, 1)
    with Node("listener", settings, liveliness=False, handle_signals=False) as other:
        sub = other.subscriber(node.keys.cmd_vel, Twist)
        assert wait_until(lambda: pub._matched, 5.0)
        for i in range(1, 4):
            pub.put(twist(i))
        got = [sub.recv(timeout=2) for _ in range(3)]
        assert [m.header.seq for m in got] == [1, 2, 3] and (pub.count, pub.unmatched) == (4, 1)
        sub.undeclare()
        assert wait_until(lambda: not pub._matched, 5.0)
    pub.put(twist(4))
    assert (pub.count, pub.unmatched) == (5, 2)


def test_malformed_counted_and_subscriber_keeps_working(node):
    sub = node.subscriber(node.keys.cmd_vel, Twist)
    time.sleep(0.2)
    key = node.keys.cmd_vel
    node.session.put(key, b"\xc1 not msgpack")
    node.session.put(key, b"\x93\x01\x02\x03")  # a msgpack list
    node.publisher(key, Twist).put(twist(9))
    m = sub.recv(timeout=2)
    assert m is not None and m.header.seq == 9
    assert sub.malformed == 2 and "Twist" in (sub.last_error or "")


def test_latest_only_keeps_newest_and_counts_drops(node):
    sub = node.subscriber(node.keys.camera_image, Twist, latest_only=True)
    pub = node.publisher(node.keys.camera_image, Twist)
    time.sleep(0.2)
    for i in range(10):
        pub.put(twist(i))
    time.sleep(0.5)
    m = sub.recv(timeout=1)
    assert m is not None and m.header.seq == 9
    assert sub.dropped == 9 and sub.try_recv() is None


def test_wake_ends_a_waiting_recv(node):
    import threading

    sub = node.subscriber(node.keys.cmd_vel, Twist)
    out: list = []
    t = threading.Thread(target=lambda: out.append(sub.recv(timeout=30)))
    t.start()
    time.sleep(0.1)
    sub.wake()
    t.join(10)
    assert not t.is_alive() and out == [None]
    pub = node.publisher(node.keys.cmd_vel, Twist)
    time.sleep(0.2)
    sub.wake()
    pub.put(twist(3))
    m = sub.recv(timeout=2)
    # a wake with nothing queued may end this recv early: the message is then the next one
    m = m if m is not None else sub.recv(timeout=2)
    assert m is not None and m.header.seq == 3


def test_publisher_refuses_wrong_type(node):
    pub = node.publisher(node.keys.cmd_vel, Twist)
    with pytest.raises(TypeError):
        pub.put(WorldInfo())  # type: ignore[arg-type]


def test_queryable_reply_error_and_malformed(node):
    def handler(req: WorldRequest) -> WorldInfo:
        return WorldInfo()

    node.serve(node.keys.sim_world, WorldRequest, handler)

    def failing(req: WorldRequest) -> WorldInfo:
        raise ServeError("not today")

    node.serve(node.keys.sim_reset, WorldRequest, failing)
    time.sleep(0.2)
    assert node.call(node.keys.sim_world, WorldRequest(), WorldInfo) == WorldInfo()
    with pytest.raises(CallError, match="not today"):
        node.call(node.keys.sim_reset, WorldRequest(), WorldInfo)
    with pytest.raises(CallError, match="malformed request"):
        node.call(node.keys.sim_world, twist(1), WorldInfo)
    with pytest.raises(CallError) as ei:
        node.call(node.keys.servo_params, WorldRequest(), WorldInfo, timeout=1)
    assert ei.value.no_server


def test_no_router_clear_error():
    s = BusSettings(endpoint="tcp/127.0.0.1:9")  # nothing listens on the discard port
    t0 = time.monotonic()
    with pytest.raises(BusError, match="no zenoh router at tcp/127.0.0.1:9"):
        open_session(s, wait_s=1.0)
    assert time.monotonic() - t0 < 5


def test_liveliness_token(settings):
    from services.common.bus import wait_for_liveliness

    with Node("watcher", settings, liveliness=False, handle_signals=False) as w:
        assert not wait_for_liveliness(w.session, w.keys.alive("svc"), 0.3)
        with Node("svc", settings, handle_signals=False) as svc:
            assert not wait_for_liveliness(w.session, w.keys.alive("svc"), 0.3)  # not ready yet
            svc.ready()
            assert wait_for_liveliness(w.session, w.keys.alive("svc"), 5)


def test_router_sigterm_exits_cleanly():
    from ibvs_testing import start_router

    proc, endpoint = start_router()
    assert endpoint.startswith("tcp/127.0.0.1:") and not endpoint.endswith(":0")
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(5) == 0
    assert time.monotonic() - t0 < 2.0


def test_router_reports_busy_port(router):
    from ibvs_testing import ibvs_cmd

    r = subprocess.run(ibvs_cmd("router", "--endpoint", router), capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "Traceback" not in r.stderr


def test_diagnostics_queryable_counts_malformed(settings, node):
    from schemas import Diagnostics, DiagnosticsRequest

    with Node("svc", settings, handle_signals=False) as svc:
        sub = svc.subscriber(svc.keys.cmd_vel, Twist)
        svc.counters["frames"] = 3
        svc.counters["lazy"] = lambda: 4.5
        time.sleep(0.2)
        node.session.put(node.keys.cmd_vel, b"junk")
        node.publisher(node.keys.cmd_vel, Twist).put(twist(1))
        assert sub.recv(timeout=2) is not None
        d = node.call(node.keys.diag("svc"), DiagnosticsRequest(), Diagnostics)
    ch = next(c for c in d.channels if c.key == node.keys.cmd_vel)
    assert (ch.kind, ch.received, ch.malformed) == ("sub", 1, 1)
    assert d.counters == {"frames": 3.0, "lazy": 4.5} and d.service == "svc"


def test_ready_settles_the_heap_once(settings) -> None:
    """Node.ready: one full collection, then the objects alive frozen (bus.settle_heap); a second
    ready in the same process does not collect again."""
    import gc

    from services.common import bus

    bus._heap_settled = False
    with Node("svc", settings, handle_signals=False) as svc:
        full = gc.get_stats()[2]["collections"]
        svc.ready()
        assert gc.get_freeze_count() > 10_000
        assert gc.get_stats()[2]["collections"] == full + 1
        svc.unready()
        svc.ready()
        assert gc.get_stats()[2]["collections"] == full + 1
        assert svc.counters["gc_frozen_objects"]() == gc.get_freeze_count()
    gc.unfreeze()  # the rest of this test process collects as before
