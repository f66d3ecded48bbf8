"""Crash-only stack (issue 27): the supervisor of `ibvs up` restarts a service that exits, gives a
crash loop up, never takes the router down; the goal in flight ends ABORTED naming the service.

Realtime (a kill is a wall-time fault), one stack for the three kills: the robot's ground truth
says whether it stopped, the router's pid that it stayed."""

from __future__ import annotations

import math
import signal
import time

import pytest
from ibvs_testing import GoalRunner, reset

from schemas import Diagnostics, DiagnosticsRequest, State
from services.common.bus import wait_for_liveliness
from services.common.cli_session import cli_node
from services.common.protocol import ActionClient
from services.task_cli.flight import THESIS_SCENARIOS
from services.task_cli.stack import Stack, StackConfig, StackError
from services.task_cli.supervisor import RestartBook, RestartPolicy


def test_restart_book_backs_off_and_gives_a_crash_loop_up() -> None:
    book = RestartBook(RestartPolicy("on-failure", backoff_s=0.5, backoff_max_s=2.0, max_exits=4,
                                     window_s=60.0, start_failures=3))
    book.ready("detector")
    assert book.exited("detector", -9, 0.0) == 0.5
    assert book.exited("detector", 1, 1.0) == 1.0  # never ready in between: doubled
    book.ready("detector")
    assert book.exited("detector", 1, 2.0) == 0.5  # ready again: back to the first delay
    assert book.exited("detector", 1, 3.0) is None  # 4 exits within 60 s
    assert "4 exits within 60 s" in book.records["detector"].given_up
    # exits spread beyond the window never add up to a loop
    for i in range(10):
        book.ready("sim")
        assert book.exited("sim", -9, 100.0 * i) == 0.5
    # a service that never becomes ready: given up at the third exit in a row
    assert book.exited("controller", 2, 0.0) == 0.5
    assert book.exited("controller", 2, 0.6) == 1.0
    assert book.exited("controller", 2, 1.7) is None
    assert "3 times in a row before becoming ready" in book.records["controller"].given_up
    with pytest.raises(ValueError):
        RestartPolicy("always")


def _speed(st: State) -> float:
    v = st.linear_velocity
    return math.sqrt(v.x * v.x + v.y * v.y + v.z * v.z)


def test_each_service_killed_mid_flight_comes_back_and_the_next_goal_succeeds() -> None:
    cfg = StackConfig(mode="realtime", restart=RestartPolicy("on-failure", backoff_s=0.2))
    with Stack(cfg) as stack, cli_node(stack.settings, "t-super") as node:
        router_pid = stack.child("router").proc.pid
        states: list[tuple[float, State]] = []
        node.subscriber(node.keys.state, State, on_message=lambda m: states.append((time.monotonic(), m)))
        client = ActionClient(node.session, node.keys)
        kills = (("detector", "detector went away"), ("controller", "controller exited (killed by SIGKILL)"),
                 ("sim", "robot went away"))
        for name, named in kills:
            old = stack.child(name).proc
            reset(node, *THESIS_SCENARIOS["large"].start)
            run = GoalRunner(client)
            run.wait_feedback(20)  # moving at the speed cap
            assert _speed(states[-1][1]) > 0.08, name
            old.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            last = run.join(30)
            assert last.kind == "result" and last.result.status == "ABORTED", (name, last)
            assert named in last.result.message, (name, last.result.message)
            token = "robot" if name == "sim" else name
            assert wait_for_liveliness(node.session, node.keys.alive(token), 30), f"{name} not back"
            assert stack.child(name).proc.pid != old.pid
            print(f"{name}: back {time.monotonic() - t_kill:.1f} s after the kill")
            # the robot holds: the sim's watchdog (0.5 s sim) stopped it, or the restarted sim is at rest
            time.sleep(1.5)
            assert _speed(states[-1][1]) < 0.02, (name, states[-1][1].linear_velocity)
        d = node.call(node.keys.diag("supervisor"), DiagnosticsRequest(), Diagnostics)
        for name in ("detector", "controller", "sim"):
            assert d.counters[f"{name}.restarts"] == 1 and d.counters[f"{name}.last_exit"] == -9, d.counters
            assert d.counters[f"{name}.up"] == 1
        reset(node, *THESIS_SCENARIOS["small"].start)
        assert wait_for_liveliness(node.session, node.keys.alive("controller"), 10)
        final = GoalRunner(client).join(90)
        assert final.kind == "result" and final.result.status == "SUCCEEDED", final
        assert stack.child("router").proc.pid == router_pid and stack.child("router").proc.poll() is None


def test_a_service_that_crashes_at_start_is_retried_then_given_up_and_the_router_stays() -> None:
    cfg = StackConfig(mode="lockstep", services=("detector",), detector_args=("--family", "no-such-family"),
                      restart=RestartPolicy("on-failure", backoff_s=0.2, start_failures=3))
    stack = Stack(cfg)
    try:
        stack.start()
        t0 = time.monotonic()
        with pytest.raises(StackError, match="detector exited 3 times in a row before becoming ready"):
            stack.wait_ready(60)
        assert time.monotonic() - t0 > 0.2 + 0.4  # the two backoffs were waited
        assert stack.supervisor.book.records["detector"].restarts == 2
        assert stack.child("router").proc.poll() is None  # never taken down by a service
        assert stack.dead() is None
    finally:
        stack.close()
