"""A fleet on one router (`ibvs up --robots N`): each robot its own namespace, services and tag, and
no robot sees another's commands: a goal to one moves no other."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterator

import pytest

from schemas import Goal, Pose, ResetRequest, ResetResponse, State, Twist, Vector3, WorldInfo, WorldRequest
from schemas.keys import Keys
from services.common.bus import Node
from services.common.protocol import ActionClient
from services.task_cli.stack import Stack, StackConfig


@pytest.fixture(scope="module")
def fleet() -> Iterator[Stack]:
    with Stack(StackConfig(robots=2, robot="fl", log_level="WARNING")) as stack:
        yield stack


class Watch:
    """Everything a robot's sim receives on cmd_vel and its latest state."""

    def __init__(self, node: Node, robot: str) -> None:
        k = Keys(robot)
        self.max_cmd = 0.0
        self.cmds = 0
        self.state: State | None = None
        self._lock = threading.Lock()
        node.subscriber(k.cmd_vel, Twist, on_message=self._cmd)
        node.subscriber(k.state, State, on_message=self._state)

    def _cmd(self, m: Twist) -> None:
        with self._lock:
            self.cmds += 1
            self.max_cmd = max(self.max_cmd, abs(m.linear.x), abs(m.linear.y), abs(m.linear.z),
                               abs(m.angular.z))

    def _state(self, m: State) -> None:
        self.state = m

    def position(self) -> tuple[float, float, float]:
        deadline = time.monotonic() + 5
        while self.state is None:
            assert time.monotonic() < deadline, "no state"
            time.sleep(0.05)
        p = self.state.body.position
        return (p.x, p.y, p.z)


def test_fleet_robots_have_their_own_namespace_and_tag(fleet: Stack) -> None:
    assert fleet.robot_names == ["fl0", "fl1"]
    with Node("test", fleet.settings, liveliness=False, handle_signals=False, wait_s=10) as node:
        for i, robot in enumerate(fleet.robot_names):
            w = node.call(Keys(robot).sim_world, WorldRequest(), WorldInfo, timeout=5)
            assert [t.id for t in w.tags] == [i]


def test_goal_to_one_robot_moves_no_other(fleet: Stack) -> None:
    a, b = fleet.robot_names
    with Node("test", fleet.settings, liveliness=False, handle_signals=False, wait_s=10) as node:
        for robot in (a, b):
            r = node.call(Keys(robot).sim_reset, ResetRequest(x=-0.4, y=0.3, z=1.6), ResetResponse,
                          timeout=10)
            assert r.ok, r.message
        wa, wb = Watch(node, a), Watch(node, b)
        time.sleep(0.5)
        pb0 = wb.position()
        pa0 = wa.position()
        assert node.session is not None
        events = list(ActionClient(node.session, Keys(a)).send(
            Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), timeout_s=30.0), server_timeout=10))
        time.sleep(0.3)
        pa1, pb1 = wa.position(), wb.position()
        st_b = ActionClient(node.session, Keys(b)).status()
    assert events[-1].result is not None and events[-1].result.status == "SUCCEEDED", events[-1]
    assert math.dist(pa0, pa1) > 0.3, "the commanded robot did not fly"  # the check below can fail
    assert wa.max_cmd > 0.05
    assert math.dist(pb0, pb1) < 0.005, f"{b} moved {math.dist(pb0, pb1):.4f} m"
    assert wb.max_cmd < 1e-9, f"{b} received a command of {wb.max_cmd} m/s"
    assert not st_b.active and st_b.last_result is None, st_b
