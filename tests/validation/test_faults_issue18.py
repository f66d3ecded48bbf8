"""Issue 18: faults found by attacking the running stack (goals, bursts, rogue commanders, bus
outages), each against real processes. Flights are lockstep (bit-reproducible)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time

import msgpack
import pytest
import zenoh
from ibvs_testing import REPO, GoalRunner, ibvs_cmd, kill_router, reset, start_router_again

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


def as_controller(stack, name: str):
    """A session with the controller's own credential: the access list lets it put cmd_vel and ask
    for the lease (a compromised or second controller); only the lease stands in its way."""
    return cli_node(stack.settings_for(stack.config.robot, "controller"), name)


def test_a_rogue_cmd_vel_publisher_cannot_move_the_robot(stack):
    with cli_node(stack.settings, "t-rogue") as node, as_controller(stack, "t-rogue-pub") as rogue:
        reset(node, 0.0, 0.0, 1.5, 0.0)
        states = node.subscriber(node.keys.state, State, latest_only=True)
        tags = node.subscriber(node.keys.tags, TagDetections, latest_only=True)
        pub = rogue.publisher(rogue.keys.cmd_vel, Twist)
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


def test_rogue_tokens_forged_commanders_replays_and_lease_requests_cannot_take_the_robot(stack):
    """Issue 27: the smallest commander id as a token, the granted controller's id forged in
    cmd_vel (no MAC, a wrong key), its own commands replayed, a rogue lease request: the robot
    obeys the granted controller only, which flies its goal to SUCCEEDED."""
    from schemas import LeaseGrant, LeaseRequest
    from services.robot.commander import twist_mac

    with cli_node(stack.settings, "t-rogue-lease") as node, as_controller(stack, "t-rogue-ctl") as ctl:
        d0 = node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics).counters
        rogue = ctl.session.liveliness().declare_token(ctl.keys.commander("0" * 20 + "-rogue"))
        grant = ctl.call(ctl.keys.command_lease, LeaseRequest(commander="0" * 20 + "-rogue"), LeaseGrant)
        assert not grant.granted and grant.secret == "" and "holds the robot" in grant.reason
        holder = grant.holder
        assert holder and holder != "0" * 20 + "-rogue"
        seen: list[Twist] = []
        node.subscriber(node.keys.cmd_vel, Twist, on_message=seen.append)
        pub = ctl.publisher(ctl.keys.cmd_vel, Twist)
        stop = threading.Event()
        sent = [0]

        def attack() -> None:
            while not stop.is_set():
                if seen:
                    good = seen[-1]
                    pub.put(good)  # a replay of the controller's own, MAC'd command
                    fast = good.model_copy(update={"linear": Vector3(x=0.9, z=0.5),
                                                   "nonce": good.nonce + 1000})
                    pub.put(fast)  # altered: the MAC no longer matches
                    pub.put(fast.model_copy(update={"mac": twist_mac("cd" * 32, fast)}))  # another key
                    pub.put(fast.model_copy(update={"mac": ""}))  # the holder's id, no MAC at all
                    sent[0] += 4
                time.sleep(0.01)

        t = threading.Thread(target=attack, daemon=True)
        t.start()
        try:
            rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
        finally:
            stop.set()
            t.join(5)
            rogue.undeclare()
        assert rep.status == "SUCCEEDED", rep
        d1 = node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics).counters
    assert sent[0] > 100
    assert d1["lease_refusals"] - d0["lease_refusals"] >= 1
    assert d1["lease_bad_mac"] - d0["lease_bad_mac"] >= 0.7 * sent[0] * 3 / 4, (d1, sent)
    assert d1["lease_replays"] - d0["lease_replays"] >= 1
    assert d1["lease_grants"] == d0["lease_grants"]  # nobody else was granted the robot


def test_a_second_controller_is_refused_stays_available_and_never_answers_beside_the_first(stack, tmp_path):
    """Issue 27: a second controller on the robot is refused the lease and never exits; goals reach
    the one that commands the robot (its servo/* queryables are complete, the refused one's are
    not), so exactly one answers; with --takeover, a third takes command and the others refuse
    goals with the reason; once it stops, the first takes the lease back."""
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot,
           "ZENOH_CONFIG": str(stack.credential("controller"))}
    second_log = (tmp_path / "second.log").open("w")
    second = subprocess.Popen(ibvs_cmd("controller"), stdout=second_log, stderr=subprocess.STDOUT,
                              env=env, cwd=REPO)
    try:
        with cli_node(stack.settings, "t-second") as node:
            deadline = time.monotonic() + 60
            while len(list(node.session.liveliness().get(node.keys.commander(), timeout=1.0))) < 2:
                assert second.poll() is None and time.monotonic() < deadline
                time.sleep(0.2)
            time.sleep(1.0)
            for _ in range(3):
                replies = raw_goal_reply(node, {"tag_id": 0, "tag_family": "36h11",
                                                "pose": {"position": {"z": 0.0}}})
                assert len(replies) == 1, replies  # one controller answers (here: rejects the bad depth)
            rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
            assert rep.status == "SUCCEEDED", rep
            assert second.poll() is None
            third = subprocess.Popen(ibvs_cmd("controller", "--takeover"), stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, env=env, cwd=REPO)
            try:
                deadline = time.monotonic() + 60
                while "TOOK OVER" not in stack.child("sim").log_path.read_text():
                    assert third.poll() is None and time.monotonic() < deadline
                    time.sleep(0.2)
                time.sleep(1.5)  # the displaced controller learns it at its next renewal
                rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
                assert rep.status == "SUCCEEDED", rep  # flown by the third
            finally:
                third.terminate()
                assert third.wait(20) == 0
            # the third released the lease: one of the others takes it, and flies
            time.sleep(1.5)
            rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
            assert rep.status == "SUCCEEDED", rep
            assert second.poll() is None
    finally:
        second.terminate()
        second.wait(20)
    second_log.close()
    assert "does not command the robot" in (tmp_path / "second.log").read_text()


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
    # the stale-input path (abort_on_loss off: the part-loss abort, tested in test_supervisor.py,
    # would end the goal first)
    cfg = StackConfig(mode="lockstep", env={"IBVS_CTRL_STALE_TIMEOUT": "2.0",
                                           "IBVS_CTRL_ABORT_ON_LOSS": "false"})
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
            kill_router(stack)
            t_kill = time.monotonic()
            start_router_again(stack)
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
