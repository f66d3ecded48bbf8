"""Stacks built from parts (``ibvs up --services``), and the tools on a robot that is not a simulator:
they say what the robot lacks instead of waiting (docs/robot.md, "Optional parts")."""

from __future__ import annotations

import subprocess

from ibvs_testing import REPO, ibvs_cmd
from robot_testing import ContractVehicle

from services.common.cli_session import cli_node
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig


def test_detector_and_controller_join_a_robot_started_elsewhere() -> None:
    with Stack(StackConfig(mode="lockstep", services=("robot",), log_level="WARNING")) as robot:
        assert [c.name for c in robot.children] == ["router", "sim"]
        cfg = StackConfig(endpoint=robot.endpoint, start_router=False, services=("detector", "controller"),
                          log_level="WARNING")
        with Stack(cfg) as pipeline, cli_node(robot.settings, "test") as node:
            assert [c.name for c in pipeline.children] == ["detector", "controller"]
            rep = fly(node, THESIS_SCENARIOS["small"], hold_s=0.5)
    assert rep.status == "SUCCEEDED", rep.message


def _ibvs(settings, *args: str) -> subprocess.CompletedProcess:
    env = {"IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
    import os

    return subprocess.run(ibvs_cmd(*args), capture_output=True, text=True, timeout=60, cwd=REPO,
                          env={**os.environ, **env})


def test_sim_only_tools_on_a_real_vehicle_say_what_it_lacks(settings) -> None:
    r = _ibvs(settings, "state", "--timeout", "0.5")  # nothing at all on this robot: exit 7, the hint
    assert r.returncode == 7 and "is `ibvs sim` running?" in r.stderr and "robot/info either" in r.stderr, r
    v = ContractVehicle(settings, clock=lambda: 0.0)  # a vehicle that provides nothing optional
    try:
        r = _ibvs(settings, "state", "--timeout", "0.5")
        assert r.returncode == 1 and "has no ground truth" in r.stderr and "test-vehicle" in r.stderr, r
        r = _ibvs(settings, "reset", "0,0,1,0")
        assert r.returncode == 1 and "has no reset" in r.stderr, r
        r = _ibvs(settings, "world")
        assert r.returncode == 1 and "has no world description" in r.stderr, r
    finally:
        v.close()


def test_up_rejects_an_unknown_driver_and_services() -> None:
    r = subprocess.run(ibvs_cmd("up", "--driver", "nope"), capture_output=True, text=True, timeout=60,
                       cwd=REPO)
    assert r.returncode == 2 and "nope" in r.stderr, r.stderr
    r = subprocess.run(ibvs_cmd("up", "--services", "sim,detector"), capture_output=True, text=True,
                       timeout=60, cwd=REPO)
    assert r.returncode == 2, r.stderr
    assert "expected a comma-separated subset of robot, detector, controller" in r.stderr
