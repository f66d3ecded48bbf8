"""``ibvs sim`` as a process against a real router: queryables, reset, watchdog, bad input,
lockstep reproducibility. Small images keep it quick; no timing assertions on speed."""

from __future__ import annotations

import itertools
import math
import threading
import time

import msgpack
import pytest
import zenoh
from ibvs_testing import wait_until

from schemas import (
    CameraInfo,
    CameraInfoRequest,
    Diagnostics,
    DiagnosticsRequest,
    Header,
    Image,
    ResetRequest,
    ResetResponse,
    State,
    Twist,
    Vector3,
    WorldInfo,
    WorldRequest,
    encode,
)
from services.common.bus import CallError
from services.robot.commander import Commander

SMALL = ("--width", "160", "--height", "120")


class Recorder:
    """Collects every message of one key (callback: never blocks zenoh)."""

    def __init__(self, node, key, model):
        self.items: list = []
        self._lock = threading.Lock()
        self.sub = node.subscriber(key, model, on_message=self._add)

    def _add(self, msg) -> None:
        with self._lock:
            self.items.append(msg)

    def snapshot(self) -> list:
        with self._lock:
            return list(self.items)

    def wait(self, pred, timeout: float = 20.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in reversed(self.snapshot()):
                if pred(m):
                    return m
            time.sleep(0.01)
        raise AssertionError(f"no matching message on {self.sub.key} within {timeout} s")


def twist(seq: int, stamp: float = 0.0, vx=0.0, vy=0.0, vz=0.0, wz=0.0) -> Twist:
    return Twist(header=Header(stamp=stamp, seq=seq), linear=Vector3(x=vx, y=vy, z=vz),
                 angular=Vector3(z=wz))


def test_world_camera_info_and_reset(spawn, node):
    proc = spawn("sim", "--mode", "lockstep", "--lockstep-timeout", "30", *SMALL)
    spawn.wait_alive(node, "robot")
    frames = Recorder(node, node.keys.camera_image, Image)
    states = Recorder(node, node.keys.state, State)
    w = node.call(node.keys.sim_world, WorldRequest(), WorldInfo)
    assert {t.id for t in w.tags} == {0, 18}
    tag0 = next(t for t in w.tags if t.id == 0)
    assert tag0.size == pytest.approx(0.2) and tag0.yaw == 0.0
    info = node.call(node.keys.camera_info, CameraInfoRequest(), CameraInfo)
    assert (info.width, info.height, info.cx, info.cy) == (160, 120, 79.5, 59.5)
    assert info.fx == pytest.approx(80 / math.tan(math.radians(50)))
    assert node.call(node.keys.camera_info, None, CameraInfo) == info  # empty payload works too

    # the sim is waiting for the answer to its first frame: a reset must still be applied
    r = node.call(node.keys.sim_reset, ResetRequest(x=0.5, y=-0.3, z=1.7, yaw=0.4), ResetResponse)
    assert r.ok and r.episode == 1 and r.stamp > 0.0
    st = states.wait(lambda s: s.header.stamp == r.stamp)
    assert (st.body.position.x, st.body.position.y, st.body.position.z) == pytest.approx((0.5, -0.3, 1.7))
    assert st.linear_velocity.as_list() == [0.0, 0.0, 0.0]
    f = frames.wait(lambda m: m.header.stamp == r.stamp)
    assert f.header.seq >= 1  # seqs never restart

    bad = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=-1.0), ResetResponse)
    assert not bad.ok and "below ground" in bad.message
    assert node.call(node.keys.sim_reset, ResetRequest(x=1e6, y=0.0, z=1.0), ResetResponse).ok is False
    with pytest.raises(CallError, match="z"):  # NaN cannot even be decoded
        _raw_call(node, node.keys.sim_reset, {"x": 0.0, "y": 0.0, "z": float("nan"), "yaw": 0.0})
    # after the rejected ones the episode is unchanged and the sim is alive
    r2 = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=1.0), ResetResponse)
    assert r2.ok and r2.episode == 2 and r2.stamp > r.stamp
    assert proc.poll() is None
    assert "reset refused" in spawn.log_of(proc)
    diag = node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics)
    assert diag.counters["resets"] == 2 and diag.counters["frames_published"] >= 3
    assert diag.counters["episode"] == 2


def _raw_call(node, key: str, obj: dict):
    from services.common.bus import error_reason

    for rep in node.session.get(key, payload=msgpack.packb(obj), timeout=5.0,
                                consolidation=zenoh.ConsolidationMode.NONE):
        if rep.err is not None:
            raise CallError(error_reason(rep.err))
        return rep
    raise CallError("no reply")


def test_watchdog_and_bad_commands_in_realtime(spawn, node):
    proc = spawn("sim", "--mode", "realtime", "--stats-period", "0.3", *SMALL)
    spawn.wait_alive(node, "robot")
    states = Recorder(node, node.keys.state, State)
    frames = Recorder(node, node.keys.camera_image, Image)
    pub = node.publisher(node.keys.cmd_vel, Twist)
    cmdr = Commander(node.session, node.keys)  # the sim obeys one commander: this test
    last = frames.wait(lambda m: True)
    # bad input first: garbage, NaN, wrong field type, beyond the limits: none may move the robot
    raw = node.session.declare_publisher(node.keys.cmd_vel)
    raw.put(b"\x00garbage")
    good = encode(cmdr.stamp(twist(last.header.seq)))
    d = msgpack.unpackb(good)
    d["linear"]["x"] = float("nan")
    raw.put(msgpack.packb(d))
    d["linear"]["x"] = "fast"
    raw.put(msgpack.packb(d))
    pub.put(cmdr.stamp(twist(last.header.seq, vx=10.0)))
    pub.put(cmdr.stamp(twist(last.header.seq, wz=4.0)))
    time.sleep(0.4)
    vmax = max(abs(s.linear_velocity.x) for s in states.snapshot())
    assert vmax < 1e-6
    # a valid command moves it; then silence: after 0.5 s sim time the watchdog makes it hover
    f = frames.wait(lambda m: True)
    pub.put(cmdr.stamp(twist(f.header.seq, vx=0.4)))
    states.wait(lambda s: s.linear_velocity.x > 0.2, timeout=5)
    t_moving = states.snapshot()[-1].header.stamp
    states.wait(lambda s: s.header.stamp > t_moving + 2.5 and abs(s.linear_velocity.x) < 0.02, timeout=10)
    time.sleep(0.5)
    raw.undeclare()
    assert proc.poll() is None
    log = spawn.log_of(proc)
    assert log.count("watchdog: no valid cmd_vel") == 1  # once per episode
    assert "malformed message on" in log
    assert "rejected" in log
    stats = [ln for ln in log.splitlines() if "stats:" in ln]
    assert stats and "malformed=3" in stats[-1] and "rejected=2" in stats[-1]


def fly_lockstep(spawn, node, n_frames: int, *extra: str) -> tuple[State, Image]:
    """Answer every frame with a fixed command sequence; return the state and image of the last
    frame."""
    proc = spawn("sim", "--mode", "lockstep", "--start", "-0.2,0.2,1.4,10", "--lockstep-timeout", "30",
                 *SMALL, *extra)
    spawn.wait_alive(node, "robot")
    states = Recorder(node, node.keys.state, State)
    frames = node.subscriber(node.keys.camera_image, Image, depth=256)
    pub = node.publisher(node.keys.cmd_vel, Twist)
    cmdr = Commander(node.session, node.keys)
    # frame 0 may have been published before we subscribed: a reset gives a first frame we see
    r = node.call(node.keys.sim_reset, ResetRequest(x=-0.2, y=0.2, z=1.4, yaw=math.radians(10)),
                  ResetResponse)
    assert r.ok
    img = None
    answered = 0
    while answered < n_frames:
        img = frames.recv(timeout=20)
        assert img is not None, "lockstep sim stopped publishing"
        if img.header.stamp < r.stamp:
            continue  # from before the reset
        k = answered
        pub.put(cmdr.stamp(twist(img.header.seq, img.header.stamp, vx=0.3 * math.sin(0.2 * k), vy=0.15,
                                 vz=0.1 * math.cos(0.1 * k), wz=0.2 * math.sin(0.05 * k))))
        answered += 1
    last = frames.recv(timeout=20)
    assert last is not None
    st = states.wait(lambda s: s.header.stamp == last.header.stamp)
    # it waits: no further frame without an answer
    assert frames.recv(timeout=0.5) is None
    cmdr.undeclare()  # else it renews its lease on the next sim of this test and holds it
    spawn.stop_all()
    stats = [ln for ln in spawn.log_of(proc).splitlines() if "stats:" in ln]
    assert stats and "misses=0" in stats[-1] and "stale=0" in stats[-1], stats
    return st, last


def test_lockstep_is_bit_identical(spawn, node):
    a_state, a_img = fly_lockstep(spawn, node, 45)
    b_state, b_img = fly_lockstep(spawn, node, 45)
    assert a_state.body.position.x != -0.2  # it flew
    # exact float equality (stamps too, frame seqs may differ by when the reset came)
    assert a_state.model_dump(exclude={"header": {"seq"}}) == b_state.model_dump(exclude={"header": {"seq"}})
    assert a_img.data == b_img.data


PERIOD = 1 / 30  # the sim camera's default rate


def test_lockstep_with_one_period_of_latency_is_bit_identical(spawn, node):
    """``--latency`` one camera period: the next frame is rendered while this one is answered; the
    flight is as reproducible, one frame at a time still (fly_lockstep checks both)."""
    a_state, a_img = fly_lockstep(spawn, node, 45, "--latency", f"{PERIOD:.4f}")
    b_state, b_img = fly_lockstep(spawn, node, 45, "--latency", f"{PERIOD:.4f}")
    c_state, _ = fly_lockstep(spawn, node, 45)
    assert a_state.model_dump(exclude={"header": {"seq"}}) == b_state.model_dump(exclude={"header": {"seq"}})
    assert a_img.data == b_img.data
    assert a_state.body.position.x != c_state.body.position.x  # the same answers, acting later


def lockstep_sim(spawn, node, *args: str) -> tuple:
    """A lockstep sim (``args`` added) and what a commander needs: (frames, cmd_vel publisher,
    Commander). ``Recorder``s made after this see every state of the episode the caller resets to."""
    spawn("sim", "--mode", "lockstep", "--lockstep-timeout", "30", *args, *SMALL)
    spawn.wait_alive(node, "robot")
    frames = node.subscriber(node.keys.camera_image, Image, depth=64)
    return frames, node.publisher(node.keys.cmd_vel, Twist), Commander(node.session, node.keys)


def episode_frames(frames, since: float):
    """The frames of the episode that began at stamp ``since``, as they come (older ones skipped)."""
    while True:
        img = frames.recv(timeout=20)
        assert img is not None, "lockstep sim stopped publishing"
        if img.header.stamp >= since:
            yield img


def test_a_reset_in_the_pipelined_loop_leaves_no_gap_in_the_frame_seqs(spawn, node):
    """With one period of latency the next frame is made before the answer to this one; a reset
    that comes first discards it, so the new episode's first frame takes its seq (a gap in the seqs
    would read as a dropped frame)."""
    frames, pub, cmdr = lockstep_sim(spawn, node, "--latency", f"{PERIOD:.4f}")
    r = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=1.2), ResetResponse)
    assert r.ok
    seqs: list[int] = []
    for img in episode_frames(frames, r.stamp):
        seqs.append(img.header.seq)
        if len(seqs) == 5:  # the fifth stays unanswered: the sim holds the sixth, made ahead
            break
        pub.put(cmdr.stamp(twist(img.header.seq, img.header.stamp, vx=0.1)))
    assert seqs == list(range(seqs[0], seqs[0] + 5))
    r2 = node.call(node.keys.sim_reset, ResetRequest(x=0.3, y=0.0, z=1.2), ResetResponse)
    assert r2.ok
    assert next(episode_frames(frames, r2.stamp)).header.seq == seqs[-1] + 1
    cmdr.undeclare()


def first_moving_frame(spawn, node, latency: str) -> int:
    """Answer frames 0..5 of an episode with zeros and frame 6 with vx = 0.5 m/s (then zeros);
    the index (in the episode) of the first frame whose ground truth moves."""
    frames, pub, cmdr = lockstep_sim(spawn, node, "--start", "0,0,1.2,0", "--latency", latency)
    states = Recorder(node, node.keys.state, State)
    r = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=1.2, yaw=0.0), ResetResponse)
    assert r.ok
    stamps: list[float] = []
    for i, img in enumerate(itertools.islice(episode_frames(frames, r.stamp), 12)):
        stamps.append(img.header.stamp)
        pub.put(cmdr.stamp(twist(img.header.seq, img.header.stamp, vx=0.5 if i == 6 else 0.0)))
    cmdr.undeclare()  # else it renews its lease on the next sim of this test and holds it
    for i, t in enumerate(stamps):
        st = states.wait(lambda s, t=t: s.header.stamp == t)
        if abs(st.linear_velocity.x) > 1e-4:
            spawn.stop_all()
            return i
    raise AssertionError("the command never moved the robot")


def test_latency_delays_the_answer_by_one_period(spawn, node):
    """Without latency frame 6's answer acts from frame 6's capture on, so frame 7 shows it; with
    one period it acts from frame 7 on and frame 8 is the first to show it."""
    assert first_moving_frame(spawn, node, "0") == 7
    assert first_moving_frame(spawn, node, f"{PERIOD:.4f}") == 8


def test_robot_info_tells_the_modelled_latency(spawn, node):
    """The vehicle states its camera-to-actuation delay (RobotInfo.command_latency_s), which the
    controller's stop test looks past: one period, rounded to whole physics steps, with --latency;
    0 without."""
    from schemas import RobotInfo, RobotInfoRequest

    spawn("sim", "--mode", "lockstep", "--latency", f"{PERIOD:.4f}", *SMALL)
    spawn.wait_alive(node, "robot")
    info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=10)
    assert info.command_latency_s == pytest.approx(PERIOD, abs=2e-3) and info.command_latency_s > 0.03, info
    spawn.stop_all()
    spawn("sim", "--mode", "lockstep", *SMALL)
    spawn.wait_alive(node, "robot")
    info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=10)
    assert info.command_latency_s == 0.0 and "lockstep" in info.provides, info
    spawn.stop_all()
    spawn("sim", "--mode", "realtime", *SMALL)  # 'lockstep' is what it runs, not what it could
    spawn.wait_alive(node, "robot")
    info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=10)
    assert "lockstep" not in info.provides and {"state", "reset", "world"} <= set(info.provides), info


def test_a_paused_reset_does_not_wait_for_an_answer_already_refused(spawn, node):
    """A paused reset first lets the current frame's answer come back (no frame of the old episode
    left in the pipeline). An answer the vehicle refused (not the commander's: on a fresh stack the
    controller answers before it holds the lease) came back all the same: the reset must not wait
    out the lockstep timeout for it (it did: 2 s of every fresh stack's first flight)."""
    spawn("sim", "--mode", "lockstep", "--lockstep-timeout", "60", *SMALL)
    spawn.wait_alive(node, "robot")
    frames = node.subscriber(node.keys.camera_image, Image, depth=16)
    r = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=1.2), ResetResponse, timeout=10)
    assert r.ok, r.message
    img = frames.recv(timeout=20)
    while img is not None and img.header.stamp < r.stamp:
        img = frames.recv(timeout=20)
    assert img is not None
    node.publisher(node.keys.cmd_vel, Twist).put(twist(img.header.seq, img.header.stamp))  # no lease: refused

    def foreign() -> float:
        return node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics).counters["foreign"]

    assert wait_until(lambda: foreign() >= 1, 20.0), "the refused answer was not counted"
    paused = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=1.2, paused=True), ResetResponse,
                       timeout=20)  # not 60 s
    assert paused.ok, paused.message


@pytest.mark.parametrize(("args", "says"), [
    (("--latency", "0.0333"), "lockstep option"),
    (("--mode", "lockstep", "--latency", "0.05"), "at most one camera period (0.0333 s)"),
    (("--mode", "lockstep", "--latency", "-1"), "must be >= 0 s"),
])
def test_latency_out_of_range_stops_start_up(spawn, args, says):
    proc = spawn("sim", *args, *SMALL)
    assert proc.wait(30) == 2
    assert says in spawn.log_of(proc)


def test_invalid_world_file_stops_start_up_naming_the_field(spawn, tmp_path):
    bad = tmp_path / "w.yaml"
    bad.write_text("tags:\n  - {id: 0, x: 0.0, y: zero}\n")
    proc = spawn("sim", "--world", str(bad))
    assert proc.wait(30) != 0
    assert "tags.0.y" in spawn.log_of(proc)
