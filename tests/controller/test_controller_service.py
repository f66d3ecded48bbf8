"""The controller service against a real router, with a small kinematic camera model in the test
(no simulator): the test serves ``camera/info``, publishes ``imu`` and ``tags`` projected from
the current pose, waits for the ``cmd_vel`` answering each frame and integrates it (lockstep)."""

from __future__ import annotations

import math
import queue
import threading
import time

import pytest

from schemas import (
    CameraInfo,
    Feedback,
    Goal,
    Imu,
    ParamsRequest,
    ParamsResponse,
    Pose,
    Quaternion,
    TagDetections,
    Twist,
    Vector3,
)
from services.common.bus import CallError
from services.common.protocol import ActionClient
from services.controller.plant import KinematicPlant

FAST_ENV = {
    "IBVS_CTRL_LOST_TIMEOUT": "2.0",
    "IBVS_CTRL_LOST_HOLD": "0.3",
    "IBVS_CTRL_STALE_TIMEOUT": "1.0",
    "IBVS_CTRL_ACQUIRE_TIMEOUT": "1.0",
}


def goal(z=1.0, **kw) -> Goal:
    return Goal(tag_id=0, pose=Pose(position=Vector3(z=z), orientation=Quaternion()), **kw)


class Loop:
    """The test's world: kinematic plant + bus endpoints, one frame at a time."""

    def __init__(self, node, plant: KinematicPlant) -> None:
        self.node = node
        self.plant = plant
        k = node.keys
        self.info: CameraInfo = plant.info
        node.serve(k.camera_info, _EmptyReq, lambda _r: self.info)
        self.tags_pub = node.publisher(k.tags, TagDetections)
        self.imu_pub = node.publisher(k.imu, Imu)
        self.cmds: queue.Queue[Twist] = queue.Queue()
        node.subscriber(k.cmd_vel, Twist, on_message=self.cmds.put)
        self.feedback: list[Feedback] = []
        node.subscriber(k.servo_feedback, Feedback, on_message=self.feedback.append)
        self.client = ActionClient(node.session, node.keys)
        self.events: list = []
        self.answered = 0

    def send(self, g: Goal) -> threading.Thread:
        box: list = []
        self.events.append(box)

        def run():
            for ev in self.client.send(g, server_timeout=20):
                box.append(ev)

        th = threading.Thread(target=run, daemon=True)
        th.start()
        return th

    def wait_event(self, box_index: int, kind: str, timeout: float = 10.0, step: bool = False):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for ev in self.events[box_index]:
                if ev.kind == kind or (kind == "terminal" and ev.terminal):
                    return ev
            if step:
                self.frame()
            else:
                time.sleep(0.01)
        raise AssertionError(f"no {kind} event; got {[e.kind for e in self.events[box_index]]}")

    def frame(self, timeout: float = 3.0) -> Twist:
        """Publish frame k (imu first, as the sim does), wait for cmd_vel seq k, integrate it."""
        p = self.plant
        self.imu_pub.put(p.imu())
        self.tags_pub.put(p.detections())
        deadline = time.monotonic() + timeout
        while True:
            try:
                tw = self.cmds.get(timeout=max(0.001, deadline - time.monotonic()))
            except queue.Empty:
                raise AssertionError(f"no cmd_vel for frame {p.seq}") from None
            if tw.header.seq == p.seq and tw.header.stamp == p.t:
                break
        self.answered += 1
        p.advance((tw.linear.x, tw.linear.y, tw.linear.z), tw.angular.z, 1 / 30)
        return tw

    def run_until(self, box_index: int, kind: str = "terminal", frames: int = 3000):
        for _ in range(frames):
            for ev in self.events[box_index]:
                if ev.kind == kind or (kind == "terminal" and ev.terminal):
                    return ev
            self.frame()
        raise AssertionError(
            f"no {kind} after {frames} frames; got {[e.kind for e in self.events[box_index]]}"
        )


class _EmptyReq(ParamsRequest):  # any model with no required fields decodes an empty get
    pass


@pytest.fixture
def loop(node):
    return Loop(node, KinematicPlant(x=-0.4, y=0.3, z=1.6, yaw=math.radians(25)))


@pytest.fixture
def controller(spawn, node, loop):
    proc = spawn("controller", "--profile", "default", "--log-level", "INFO", env=FAST_ENV)
    spawn.wait_alive(node, "controller")
    # the controller learns the intrinsics by querying camera/info: wait until it answers frames
    # and accepts goals (a goal before that is rejected 'no camera/info')
    # (its liveliness token appears before its subscribers are matched: retry the first frame)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            loop.frame(timeout=0.5)
        except AssertionError:
            continue
        try:
            node.call(node.keys.servo_params, ParamsRequest(), ParamsResponse, timeout=2)
            break
        except CallError:
            time.sleep(0.05)
    yield proc
    assert proc.poll() is None, spawn.log_of(proc)[-3000:]


def test_converges_and_succeeds_answering_every_frame(loop, controller):
    loop.send(goal(1.0))
    loop.wait_event(0, "accepted", step=True)
    ev = loop.run_until(0)
    assert ev.kind == "result" and ev.result.status == "SUCCEEDED", ev
    p = loop.plant
    assert math.hypot(p.x, p.y) < 0.003 and abs(p.z - 1.035) < 0.003 and abs(p.yaw) < 0.005
    assert ev.result.final_error < 1e-3 and ev.result.iterations > 30 and ev.result.duration_s > 1.0
    phases = {f.phase for f in loop.feedback}
    assert "SERVOING" in phases
    # the desired outline in the feedback is where the tag ends up at the goal
    final = p.detections().detections[0].corners
    desired = loop.feedback[-1].s_star_corners
    assert len(desired) == 4
    assert max(math.hypot(a.u - b.u, a.v - b.v) for a, b in zip(final, desired, strict=True)) < 1.0
    # idle afterwards: every frame still answered, with zeros
    for _ in range(5):
        tw = loop.frame()
        assert (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.z) == (0.0, 0.0, 0.0, 0.0)


def test_thesis_goal_quaternion_is_rejected_with_reason(loop, controller):
    bad = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0), orientation=Quaternion(x=0, y=0, z=0, w=0)))
    loop.send(bad)
    ev = loop.wait_event(0, "terminal", step=True)
    assert ev.kind == "rejected" and "not a rotation" in ev.text, ev


def test_lost_target_hold_search_then_aborted(loop, controller):
    loop.send(goal(1.0))
    loop.wait_event(0, "accepted", step=True)
    for _ in range(20):
        loop.frame()
    loop.plant.hidden = True
    cmds = []
    ev = None
    for _ in range(30 * 4):
        cmds.append(loop.frame())
        done = [e for e in loop.events[0] if e.terminal]
        if done:
            ev = done[0]
            break
    assert ev is not None and ev.kind == "result" and ev.result.status == "ABORTED"
    assert "target lost" in ev.result.message
    phases = [f.phase for f in loop.feedback]
    assert "HOLDING" in phases and "SEARCHING" in phases
    assert phases.index("HOLDING") < phases.index("SEARCHING")
    assert any(c.linear.z > 0 for c in cmds)  # climbed while searching
    tw = loop.frame()
    assert (tw.linear.x, tw.linear.y, tw.linear.z) == (0.0, 0.0, 0.0)  # hovering


def test_reacquire_resumes_and_succeeds(loop, controller):
    loop.send(goal(1.0))
    loop.wait_event(0, "accepted", step=True)
    for _ in range(20):
        loop.frame()
    loop.plant.hidden = True
    for _ in range(30):  # 1 s: hold, then search
        loop.frame()
    loop.plant.hidden = False
    ev = loop.run_until(0)
    assert ev.kind == "result" and ev.result.status == "SUCCEEDED", ev
    phases = [f.phase for f in loop.feedback]
    i_lost = phases.index("HOLDING")
    assert "SERVOING" in phases[i_lost:]


def test_stale_input_zero_commands_then_aborted(loop, controller):
    loop.send(goal(1.0))
    loop.wait_event(0, "accepted", step=True)
    for _ in range(10):
        tw = loop.frame()
    assert math.hypot(tw.linear.x, tw.linear.y) > 0.01  # moving
    while not loop.cmds.empty():
        loop.cmds.get()
    t0 = time.monotonic()
    tw = loop.cmds.get(timeout=2.0)  # no more tags: the watchdog speaks
    waited = time.monotonic() - t0
    assert (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.z) == (0.0, 0.0, 0.0, 0.0)
    assert 0.2 < waited < 1.5
    ev = loop.wait_event(0, "terminal", timeout=5)
    assert ev.kind == "result" and ev.result.status == "ABORTED" and "stale" in ev.result.message


def test_preempt_then_cancel(loop, controller):
    loop.send(goal(1.2))
    loop.wait_event(0, "accepted", step=True)
    for _ in range(10):
        loop.frame()
    loop.send(goal(0.9))
    ev_old = loop.wait_event(0, "terminal", step=True)
    assert ev_old.kind == "result" and ev_old.result.status == "PREEMPTED"
    loop.wait_event(1, "accepted", step=True)
    for _ in range(10):
        loop.frame()
    resp = loop.client.cancel()
    assert resp.ok
    ev = loop.wait_event(1, "terminal", step=True)
    assert ev.kind == "result" and ev.result.status == "CANCELED"
    for _ in range(3):
        tw = loop.frame()
    assert (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.z) == (0.0, 0.0, 0.0, 0.0)


def test_params_get_set_reject(node, loop, controller):
    key = node.keys.servo_params
    got = node.call(key, ParamsRequest(), ParamsResponse)
    assert got.ok and got.params["v_max"] == 0.2 and got.params["lost_timeout"] == 2.0  # env override
    set_ = node.call(key, ParamsRequest(set={"k/p": 1.1, "v_max": 0.15}), ParamsResponse)
    assert set_.ok and set_.params["k/p"] == 1.1
    with pytest.raises(CallError, match="unknown parameter 'k/q'"):
        node.call(key, ParamsRequest(set={"k/q": 1.0}), ParamsResponse)
    with pytest.raises(CallError, match="v_max: .* out of range"):
        node.call(key, ParamsRequest(set={"v_max": -1.0}), ParamsResponse)
    loop.frame()  # applied between frames
    assert node.call(key, ParamsRequest(), ParamsResponse).params["v_max"] == 0.15
    # the new cap holds in flight
    loop.send(goal(1.0))
    loop.wait_event(0, "accepted", step=True)
    speeds = [
        math.sqrt(t.linear.x**2 + t.linear.y**2 + t.linear.z**2) for t in (loop.frame() for _ in range(30))
    ]
    assert max(speeds) <= 0.15 + 1e-9


def test_target_not_found(loop, controller):
    loop.plant.hidden = True
    loop.send(goal(1.0))
    ev = loop.run_until(0, frames=200)
    assert ev.kind == "result" and ev.result.status == "ABORTED" and "target not found" in ev.result.message


def test_garbage_and_bogus_camera_info_are_survived(node, loop, controller):
    k = node.keys
    assert node.session is not None
    for payload in (b"", b"\x00\xff garbage", b"\x93\x01\x02\x03"):
        node.session.put(k.tags, payload)
        node.session.put(k.imu, payload)
        node.session.put(k.camera_info, payload)
    bogus = loop.info.model_copy(update={"fx": 0.5, "cx": -100.0})
    node.publisher(k.camera_info, CameraInfo).put(bogus)
    time.sleep(0.2)
    loop.send(goal(1.0))
    loop.wait_event(0, "accepted", step=True)
    ev = loop.run_until(0)
    assert ev.kind == "result" and ev.result.status == "SUCCEEDED", ev


def test_hold_after_success_until_canceled_or_preempted(loop, controller):
    """Goal.hold over the bus: the stream ends SUCCEEDED, the controller keeps servoing (feedback
    phase HOLD on servo/feedback, status HOLD) and brings a pushed robot back; cancel ends the
    hold (no second result) and the commands are zero; a new goal ends a hold too."""
    loop.send(goal(1.0, hold=True))
    loop.wait_event(0, "accepted", step=True)
    ev = loop.run_until(0)
    assert ev.kind == "result" and ev.result.status == "SUCCEEDED", ev
    gid = ev.result.goal_id
    st = loop.client.status()
    assert st.phase == "HOLD" and st.goal_id == gid and not st.active
    loop.plant.x += 0.03  # a 3 cm push
    cmds = [loop.frame() for _ in range(30 * 4)]
    assert max(abs(c.linear.x) + abs(c.linear.y) for c in cmds) > 0.01  # it acted
    assert math.hypot(loop.plant.x, loop.plant.y) < 0.003
    held = [f for f in loop.feedback if f.goal_id == gid and f.phase == "HOLD"]
    assert len(held) >= 100
    resp = loop.client.cancel()
    assert resp.ok and resp.goal_id == gid and "hold ended" in resp.message
    for _ in range(3):
        tw = loop.frame()
    assert (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.z) == (0.0, 0.0, 0.0, 0.0)
    assert loop.client.status().phase == "IDLE"
    assert [e.kind for e in loop.events[0]].count("result") == 1
    # a hold ended by the next goal: that goal servoes to its own goal and succeeds
    loop.send(goal(1.0, hold=True))
    assert loop.run_until(1).result.status == "SUCCEEDED"
    loop.send(goal(1.2))
    loop.wait_event(2, "accepted", step=True)
    ev = loop.run_until(2)
    assert ev.kind == "result" and ev.result.status == "SUCCEEDED", ev
    assert abs(loop.plant.z - 1.235) < 0.003
    tw = loop.frame()
    assert (tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.z) == (0.0, 0.0, 0.0, 0.0)
