"""Issue 18: faults found by attacking the running stack (goals, bursts, rogue commanders, bus
outages), each against real processes. Flights are lockstep (bit-reproducible)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import time

import msgpack
import pytest
import zenoh
from ibvs_testing import REPO, GoalRunner, ibvs_cmd, reset

from schemas import (
    Diagnostics,
    DiagnosticsRequest,
    Goal,
    ParamsRequest,
    ParamsResponse,
    Pose,
    Quaternion,
    State,
    TagDetections,
    Twist,
    Vector3,
)
from services.common.bus import CallError, error_reason
from services.common.cli_session import cli_node
from services.common.protocol import ActionClient, GoalEvent
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig

GOAL = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0), orientation=Quaternion()), timeout_s=60.0)


@pytest.fixture(scope="module")
def stack():
    with Stack(StackConfig(mode="lockstep")) as s:
        yield s


def raw_goal_reply(node, obj: dict) -> list:
    return list(node.session.get(node.keys.servo_goal, payload=msgpack.packb(obj), timeout=10,
                                 consolidation=zenoh.ConsolidationMode.NONE))


def test_goal_for_an_impossible_tag_id_is_rejected_at_once_and_the_flight_goes_on(stack):
    with cli_node(stack.settings, "t-range") as node:
        client = ActionClient(node.session, node.keys)
        bad: dict[int, tuple[float, list[GoalEvent]]] = {}

        def during(t: float) -> None:
            if t > 0.5 and not bad:
                for tag in (2**40, 2**63):
                    t0 = time.monotonic()
                    evs = list(client.send(Goal(tag_id=tag, pose=GOAL.pose), server_timeout=5))
                    bad[tag] = (time.monotonic() - t0, evs)

        rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL, during=during)
    assert rep.status == "SUCCEEDED", rep  # not PREEMPTED by a goal that could never run
    for tag, (wall, evs) in bad.items():
        assert [e.kind for e in evs] == ["rejected"], evs
        assert f"tag id {tag}" in evs[0].text and "0-586" in evs[0].text
        assert wall < 2.0, wall  # at once, not after acquire_timeout


def test_megabyte_strings_are_refused_with_short_reasons_and_short_logs(stack):
    log = stack.child("controller").log_path
    size0 = log.stat().st_size
    with cli_node(stack.settings, "t-strings") as node:
        for _ in range(10):
            replies = raw_goal_reply(node, {"tag_id": 0, "tag_family": "x" * 5_000_000,
                                            "pose": {"position": {"z": 1.0}}})
            assert len(replies) == 1 and replies[0].err is not None
            reason = error_reason(replies[0].err)
            assert "tag_family" in reason and len(reason) <= 1024
        with pytest.raises(CallError) as exc:
            node.call(node.keys.servo_params, ParamsRequest.model_construct(set={"k" * 5_000_000: 1.0}),
                      ParamsResponse)
        assert len(exc.value.reason) <= 1024
    time.sleep(0.5)
    assert log.stat().st_size - size0 < 20_000  # was 52 MB for ten such goals


def test_a_rogue_cmd_vel_publisher_cannot_move_the_robot(stack):
    with cli_node(stack.settings, "t-rogue") as node:
        reset(node, 0.0, 0.0, 1.5, 0.0)
        states = node.subscriber(node.keys.state, State, latest_only=True)
        tags = node.subscriber(node.keys.tags, TagDetections, latest_only=True)
        pub = node.publisher(node.keys.cmd_vel, Twist)
        time.sleep(1.0)
        st0 = states.recv(timeout=5)
        assert st0 is not None
        diag0 = node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics).counters["foreign"]
        seq, stamp = 0, 0.0
        t_end = time.monotonic() + 3.0
        n = 0
        while time.monotonic() < t_end:  # 100 Hz, answering the newest frame, with and without a forged id
            t = tags.try_recv()
            if t is not None:
                seq, stamp = t.header.seq, t.header.stamp
            pub.put(Twist.model_validate({"header": {"stamp": stamp, "seq": seq},
                                          "linear": {"x": 0.9, "z": 0.5},
                                          "commander": "rogue" if n % 2 else ""}))
            n += 1
            time.sleep(0.01)
        time.sleep(0.5)
        st1 = states.recv(timeout=5)
        foreign = node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics).counters["foreign"]
    p0, p1 = st0.body.position, st1.body.position
    moved = math.dist(p0.as_list(), p1.as_list())
    assert st1.header.stamp > st0.header.stamp + 1.0  # the sim went on (the controller's answers)
    assert moved < 0.02, (p0, p1)  # was 2.5 m and 0.76 m up
    assert foreign - diag0 >= 0.9 * n, (foreign - diag0, n)
    assert "rejected: the robot obeys commander" in stack.child("sim").log_path.read_text()


def test_a_second_controller_refuses_to_start(stack):
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot}
    r = subprocess.run(ibvs_cmd("controller"), capture_output=True, text=True, timeout=60, env=env, cwd=REPO)
    assert r.returncode != 0 and "already running" in r.stderr, (r.returncode, r.stderr[-1000:])
    with cli_node(stack.settings, "t-second") as node:
        rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
    assert rep.status == "SUCCEEDED", rep


def test_controllers_started_together_leave_one_and_a_later_one_steps_down():
    """Two controllers started at the same instant may both pass the start check: exactly one is
    left (the one that started first, which the robot obeys) and it flies; a controller that sees
    an earlier commander's token steps down at once, exit 1, with the reason."""
    from services.robot.commander import Commander

    with Stack(StackConfig(mode="lockstep", services=("robot", "detector"))) as st:
        env = {**os.environ, "IBVS_ENDPOINT": st.endpoint, "IBVS_ROBOT": st.config.robot}
        procs = [subprocess.Popen(ibvs_cmd("controller"), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                  text=True, env=env, cwd=REPO) for _ in range(2)]
        try:
            deadline = time.monotonic() + 60
            while all(p.poll() is None for p in procs) and time.monotonic() < deadline:
                time.sleep(0.1)
            gone = [p for p in procs if p.poll() is not None]
            assert len(gone) == 1, "both controllers still run (or both died)"
            survivor = next(p for p in procs if p.poll() is None)
            err = gone[0].stderr.read()  # type: ignore[union-attr]
            assert gone[0].returncode == 1, err[-1000:]
            assert "already running" in err or "started first" in err, err[-1000:]
            with cli_node(st.settings, "t-race") as node:
                rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
                assert rep.status == "SUCCEEDED", rep
                assert survivor.poll() is None
                # a commander that started before it (smallest id) appears: it steps down
                earlier = Commander(node.session, node.keys, started_ns=1)
                try:
                    assert survivor.wait(10) == 1
                finally:
                    earlier.undeclare()
            err = survivor.stderr.read()  # type: ignore[union-attr]
            assert "started first" in err and earlier.id in err, err[-1000:]
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
                    p.wait(10)

def test_params_are_capped_by_the_robot_and_changes_during_a_goal_are_logged(stack):
    with cli_node(stack.settings, "t-params") as node:
        key = node.keys.servo_params
        with pytest.raises(CallError, match="exceeds the robot's limit 2"):
            node.call(key, ParamsRequest(set={"v_max": 10.0}), ParamsResponse)
        assert node.call(key, ParamsRequest(), ParamsResponse).params["v_max"] == 0.2
        changed: list[ParamsResponse] = []

        def during(t: float) -> None:
            if t > 0.3 and not changed:
                changed.append(node.call(key, ParamsRequest(set={"v_max": 0.25}, requester="t-params@test"),
                                         ParamsResponse))

        rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL, during=during)
        node.call(key, ParamsRequest(set={"v_max": 0.2}), ParamsResponse)
    assert rep.status == "SUCCEEDED" and changed and changed[0].ok
    log = stack.child("controller").log_path.read_text()
    assert "parameters changed DURING goal" in log and "t-params@test" in log and "0.2 -> 0.25" in log


def test_sim_killed_mid_flight_abort_names_imu_and_the_sim():
    cfg = StackConfig(mode="lockstep", env={"IBVS_CTRL_STALE_TIMEOUT": "2.0"})
    with Stack(cfg) as stack, cli_node(stack.settings, "t-simkill") as node:
        reset(node, *THESIS_SCENARIOS["large"].start)
        run = GoalRunner(ActionClient(node.session, node.keys))
        run.wait_feedback(10)
        stack.child("sim").proc.send_signal(signal.SIGKILL)
        last = run.join(60)
    assert last.kind == "result" and last.result.status == "ABORTED", last
    msg = last.result.message
    assert "stale input" in msg and "imu" in msg and "is the robot running" in msg, msg
    assert "detector running" not in msg


def test_router_restart_is_ridden_out_and_the_result_is_shown_after_the_fact():
    # stale_timeout 15 s: the controller keeps the goal through the outage, the client too
    cfg = StackConfig(mode="lockstep", env={"IBVS_CTRL_STALE_TIMEOUT": "15.0"})
    with Stack(cfg) as stack:
        with cli_node(stack.settings, "t-outage", wait_s=10) as node:
            reset(node, *THESIS_SCENARIOS["large"].start)
            run = GoalRunner(ActionClient(node.session, node.keys))
            run.wait_feedback(10)
            router = stack.child("router")
            router.proc.send_signal(signal.SIGKILL)
            router.proc.wait(5)
            t_kill = time.monotonic()
            stack.children.remove(router)
            child = stack._spawn("router", ["router", "--endpoint", stack.endpoint])
            deadline = time.monotonic() + 20
            while "listening on" not in child.log_path.read_text():
                assert time.monotonic() < deadline, child.tail()
                time.sleep(0.05)
            last = run.join(120)
            kinds = run.kinds()
            assert last.kind == "result" and last.result.status == "SUCCEEDED", (last, kinds[-5:])
            assert "outage" in kinds and "reattached" in kinds, kinds
            i = kinds.index("reattached")
            assert "feedback" in kinds[i:], kinds[i:]  # feedback shown again after the outage
            lost_at = [t for t, e in run.events if e.kind == "lost"]
            assert not lost_at and run.events[kinds.index("outage")][0] - t_kill < 1.0
            goal_id = next(e.accepted.goal_id for _, e in run.events if e.kind == "accepted")
        env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot}
        r = subprocess.run(ibvs_cmd("task", "status", "--goal-id", goal_id), capture_output=True, text=True,
                           timeout=60, env=env, cwd=REPO)
        assert r.returncode == 0 and f"goal {goal_id}: SUCCEEDED" in r.stdout, r.stdout + r.stderr
