"""Fault and bad-input suite (issue 8), each against a real stack of real processes.

Flights are lockstep (bit-reproducible) except where a fault is defined in wall time (a killed
detector, a killed router): those run in realtime, as a robot would.
"""

from __future__ import annotations

import math
import random
import signal
import time

import msgpack
import pytest
from ibvs_testing import GOAL, GoalRunner, kill_router, reset, start_router_again

from schemas import (
    CameraInfo,
    CameraInfoRequest,
    Diagnostics,
    DiagnosticsRequest,
    Goal,
    Image,
    Imu,
    Pose,
    Quaternion,
    State,
    TagDetections,
    Twist,
    Vector3,
    encode,
)
from services.common.cli_session import cli_node
from services.common.protocol import ActionClient
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig


def horizontal_speed(st: State) -> float:
    v = st.linear_velocity
    return math.hypot(v.x, v.y)


@pytest.mark.parametrize("detector_back", [False, True], ids=["stays-dead", "comes-back"])
def test_detector_killed_mid_flight(detector_back):
    with Stack(StackConfig(mode="realtime")) as stack, cli_node(stack.settings, "test") as node:
        cmds: list[tuple[float, Twist]] = []
        states: list[tuple[float, State]] = []
        node.subscriber(node.keys.cmd_vel, Twist, on_message=lambda m: cmds.append((time.monotonic(), m)))
        node.subscriber(node.keys.state, State, on_message=lambda m: states.append((time.monotonic(), m)))
        reset(node, *THESIS_SCENARIOS["large"].start)
        if detector_back:  # ride the blip out (the default abort_on_loss ends the goal at once);
            # a detector start took 4-6 s on a loaded 2-core box: more than the 5 s stale_timeout
            from schemas import ParamsRequest, ParamsResponse

            ride_out = {"abort_on_loss": False, "stale_timeout": 30.0}
            node.call(node.keys.servo_params, ParamsRequest(set=ride_out), ParamsResponse)
        run = GoalRunner(ActionClient(node.session, node.keys))
        run.wait_feedback(30)  # ~1 s of servoing: the robot is moving at the 0.2 m/s cap
        assert horizontal_speed(states[-1][1]) > 0.08
        t_kill = time.monotonic()
        stack.child("detector").proc.send_signal(signal.SIGKILL)
        if detector_back:
            time.sleep(1.0)
            stack.restart("detector")
        else:
            time.sleep(2.0)
            after = [(t, c) for t, c in cmds if t > t_kill]
            zero_at = next(t for t, c in after
                           if c.linear.as_list() == [0.0, 0.0, 0.0] and c.angular.z == 0.0)
            assert zero_at - t_kill < 0.5, zero_at - t_kill
            assert all(c.linear.as_list() == [0.0, 0.0, 0.0] for t, c in after if t > t_kill + 0.5)
            slow_at = next(t for t, s in states if t > t_kill and horizontal_speed(s) < 0.05)
            assert slow_at - t_kill < 1.5, slow_at - t_kill
        last = run.join(90)
        if detector_back:
            assert last.kind == "result" and last.result.status == "SUCCEEDED", last
        else:
            assert last.kind == "result" and last.result.status == "ABORTED", last
            assert "detector went away" in last.result.message, last.result.message


def test_router_killed_and_restarted_mid_flight():
    with Stack(StackConfig(mode="realtime")) as stack:
        with cli_node(stack.settings, "test") as node:
            reset(node, *THESIS_SCENARIOS["small"].start)
            run = GoalRunner(ActionClient(node.session, node.keys))
            run.wait_feedback(10)
            kill_router(stack)
            last = run.join(30)
            assert last.kind == "lost" and "server lost" in last.text, last
        # the same port again: services reconnect by themselves
        start_router_again(stack)
        stack.wait_ready(30)
        with cli_node(stack.settings, "test2", wait_s=10) as node:
            rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
            assert rep.status == "SUCCEEDED", rep
        assert stack.dead() is None


def test_tag_hidden_2s_then_reacquired():
    # episode time 3..5 s: the goal is accepted right after the reset
    with Stack(StackConfig(mode="lockstep", driver_args=("--hide-tag", "0:3:5"))) as stack, \
            cli_node(stack.settings, "test") as node:
        phases: list[str] = []
        rep = fly(node, THESIS_SCENARIOS["large"], goal=GOAL,
                  on_event=lambda ev: ev.feedback and phases.append(ev.feedback.phase))
        assert rep.status == "SUCCEEDED", rep
        assert "HOLDING" in phases or "SEARCHING" in phases
        i = next(i for i, p in enumerate(phases) if p in ("HOLDING", "SEARCHING"))
        assert "SERVOING" in phases[i:]  # resumed
        assert rep.final_position_error_mm < 10


def test_tag_hidden_for_good_searching_then_target_lost_hovering():
    with Stack(StackConfig(mode="lockstep", driver_args=("--hide-tag", "0:2:1000"))) as stack, \
            cli_node(stack.settings, "test") as node:
        phases: list[str] = []
        rep = fly(node, THESIS_SCENARIOS["large"], goal=GOAL, hold_s=1.0,
                  on_event=lambda ev: ev.feedback and phases.append(ev.feedback.phase))
        assert rep.status == "ABORTED" and "target lost" in rep.message, rep
        assert "SEARCHING" in phases
        st = node.subscriber(node.keys.state, State, latest_only=True).recv(timeout=5)
        assert st is not None and horizontal_speed(st) < 0.05 and abs(st.linear_velocity.z) < 0.05


def _mutations(rng: random.Random, good: bytes) -> bytes:
    kind = rng.randrange(6)
    if kind == 0:
        return rng.randbytes(rng.randrange(0, 64))
    if kind == 1:  # flip bytes of a valid payload
        b = bytearray(good)
        for _ in range(rng.randrange(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    if kind == 2:  # truncated
        return good[: rng.randrange(len(good))]
    if kind == 3:  # valid msgpack, wrong shape
        return msgpack.packb(rng.choice([[1, 2], {"header": 3}, "x", None, 1.5, {"a": {"b": []}}]))
    if kind == 4:  # NaN/inf in a valid structure
        d = msgpack.unpackb(good)
        d["header"] = {"stamp": rng.choice([math.nan, math.inf, -1.0]), "seq": 1, "frame_id": ""}
        return msgpack.packb(d)
    return b""


def test_fuzz_every_key_then_a_goal_succeeds():
    with Stack(StackConfig(mode="lockstep")) as stack, cli_node(stack.settings, "fuzz") as node:
        k = node.keys
        # mutation bases: real messages of the running stack
        info = node.call(k.camera_info, CameraInfoRequest(), CameraInfo)
        imu = node.subscriber(k.imu, Imu, latest_only=True).recv(timeout=5)
        tags = node.subscriber(k.tags, TagDetections, latest_only=True).recv(timeout=5)
        assert imu is not None and tags is not None
        h = tags.header
        goods = {
            k.camera_image: encode(Image(header=h, width=8, height=8, data=bytes(64))),
            k.camera_info: encode(info),
            k.imu: encode(imu),
            k.tags: encode(tags),
            k.cmd_vel: encode(Twist(header=h)),
        }
        queried = [k.servo_goal, k.servo_cancel, k.servo_status, k.servo_params, k.sim_reset, k.sim_world,
                   k.camera_info]
        rng = random.Random(7)
        sent = 0
        per_key = 10_000 // (len(goods) + len(queried))
        # each key from the one user the access list lets write it (a buggy camera, detector ...):
        # the bus is closed, so the tools' session could not put them
        writer = {k.camera_image: "camera", k.camera_info: "camera", k.imu: "vehicle", k.tags: "detector",
                  k.cmd_vel: "controller"}
        for key, good in goods.items():
            with cli_node(stack.settings_for(stack.config.robot, writer[key]), "fuzz-" + writer[key]) as w:
                for _ in range(per_key):
                    w.session.put(key, _mutations(rng, good))
                    sent += 1
        for key in queried:
            for _ in range(per_key // 20):  # queries are round trips: fewer, still every mutation class
                for _r in node.session.get(key, payload=_mutations(rng, goods[k.cmd_vel]), timeout=2):
                    pass
                sent += 1
        assert stack.dead() is None, stack.death_report(stack.dead())
        malformed = {}
        for svc in ("robot", "detector", "controller"):
            d = node.call(k.diag(svc), DiagnosticsRequest(), Diagnostics)
            malformed[svc] = sum(c.malformed for c in d.channels)
        assert all(v > 0 for v in malformed.values()), malformed
        time.sleep(1.5)  # a byte flip can make a valid but wrong camera/info: the sim republishes at 1 Hz
        rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
        assert rep.status == "SUCCEEDED", rep
        assert stack.dead() is None


def test_goal_spam_older_preempted_last_succeeds():
    with Stack(StackConfig(mode="lockstep")) as stack, cli_node(stack.settings, "spam") as node:
        reset(node, *THESIS_SCENARIOS["small"].start)
        client = ActionClient(node.session, node.keys)
        runs = []
        for i in range(20):
            g = Goal(tag_id=0, pose=Pose(position=Vector3(x=0.01 * (i % 3), z=1.0 + 0.01 * i),
                                         orientation=Quaternion()), timeout_s=60.0)
            runs.append(GoalRunner(client, g))
            time.sleep(0.1)
        ends = [r.join(120) for r in runs]
        statuses = [e.result.status if e.kind == "result" else e.kind for e in ends]
        assert statuses[:-1] == ["PREEMPTED"] * 19, statuses
        assert statuses[-1] == "SUCCEEDED", statuses


def _trajectory(rep) -> list[tuple]:
    """Ground truth since the reset, on the episode's own clock (sim stamps keep counting)."""
    return [(round(s.header.stamp - rep.reset_stamp, 9), *s.body.position.as_list(),
             *s.body.orientation.as_list(), *s.linear_velocity.as_list(), *s.angular_velocity.as_list())
            for s in rep.states]


def test_lockstep_flight_bit_for_bit_through_the_whole_stack():
    """Same start, same controller: the same flight, float for float, in a second episode of the
    same stack and in a fresh stack (sim, detector and controller are all in the loop). The first
    stack runs frames by shared memory (IBVS_SHM=1) and the detector's refresh deferred (the lockstep
    default), the fresh one the pipeline before them (TCP, --no-defer-refresh) with the imu at the
    frames only (--imu-rate 0: the samples the controller uses): none of them changes a bit."""
    from services.task_cli.flight import Scenario

    sc = Scenario("repro", (-0.3, 0.2, 1.5, 12.0))
    reps = []
    shm = StackConfig(mode="lockstep", env={"IBVS_SHM": "1"})
    with Stack(shm) as stack, cli_node(stack.settings, "repro") as node:
        reps += [fly(node, sc, goal=GOAL, hold_s=0.5) for _ in range(2)]
        diag = node.call(node.keys.diag("detector"), DiagnosticsRequest(), Diagnostics, timeout=10)
        frames = next(c for c in diag.channels if c.key == node.keys.camera_image)
        assert frames.shm == frames.received > 100, frames  # every frame came by shared memory
    before = StackConfig(mode="lockstep", env={"IBVS_SHM": "0"}, detector_args=("--no-defer-refresh",),
                         driver_args=("--imu-rate", "0"))
    with Stack(before) as stack, cli_node(stack.settings, "repro") as node:
        reps.append(fly(node, sc, goal=GOAL, hold_s=0.5))
        diag = node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics, timeout=10)
        sent = {c.key: c.received for c in diag.channels if c.kind == "pub"}
        # one imu a frame (published just before it), where 100 Hz makes 3-4 more; the stack keeps
        # flying frames after the goal, so the counters may be read between a frame's two puts
        assert sent[node.keys.camera_image] > 100, sent
        assert 0 <= sent[node.keys.imu] - sent[node.keys.camera_image] <= 1, sent
        assert diag.counters["frames_drawn"] > 100, diag.counters  # the view is ground and tags: no GL
    assert all(r.status == "SUCCEEDED" for r in reps), reps
    trajs = [_trajectory(r) for r in reps]
    n = min(len(t) for t in trajs)
    assert n > 100
    assert trajs[0][:n] == trajs[1][:n] == trajs[2][:n]
    assert reps[0].iterations == reps[1].iterations == reps[2].iterations
