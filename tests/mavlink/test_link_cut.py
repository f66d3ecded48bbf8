"""The MAVLink link cut mid-flight (a relay between the stand-in and the driver goes silent):
setpoints stop reaching the autopilot, the controller aborts the goal naming the vehicle, the
stand-in's PX4 failsafe (COM_OF_LOSS_T -> AUTO.LOITER) holds the vehicle; spliced again,
telemetry resumes but nothing re-enters OFFBOARD by itself."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import time

import pytest
from ibvs_testing import Spawner, ibvs_cmd
from mavlink_testing import UdpRelay

from schemas import State
from services.common.cli_session import cli_node
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig


@pytest.fixture
def relay():
    # the driver's port stays bound while the relay binds its own two ephemeral ports: released
    # first, the kernel could hand it to one of them (a CI run: the driver's udpin "already in use")
    hold = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    hold.bind(("127.0.0.1", 0))
    drv = hold.getsockname()[1]
    r = UdpRelay(drv)
    hold.close()
    r.driver_port = drv
    yield r
    r.close()


def test_link_cut_mid_flight(relay, tmp_path) -> None:
    cfg = StackConfig(services=("detector", "controller"), log_dir=tmp_path / "stack")
    with Stack(cfg) as pipeline:
        spawn = Spawner(pipeline.settings, tmp_path)
        env = {"IBVS_ENDPOINT": pipeline.endpoint, "IBVS_ROBOT": pipeline.settings.robot}
        try:
            _fly_and_cut(pipeline, spawn, relay, env)
        finally:
            spawn.stop_all()


def _fly_and_cut(pipeline, spawn, relay, env) -> None:
    # each with its own credential of the pipeline's closed bus (the sim is the robot, the driver the vehicle)
    spawn("sim", "--mavlink", f"udpout://127.0.0.1:{relay.port}", "--start", "-0.2,0.2,1.4,10",
          "--width", "320", "--height", "240", env={"ZENOH_CONFIG": str(pipeline.credential("robot"))})
    spawn("vehicle", "mavlink", "--connect", f"udpin://127.0.0.1:{relay.driver_port}", "--system-id", "1",
          env={"ZENOH_CONFIG": str(pipeline.credential("vehicle"))})
    with cli_node(pipeline.settings, "test", wait_s=10) as node:
        spawn.wait_alive(node, "camera", timeout=90)
        spawn.wait_alive(node, "vehicle", timeout=90)

        def cli(*args: str) -> subprocess.CompletedProcess:
            return subprocess.run(ibvs_cmd("vehicle", *args), capture_output=True, text=True,
                                  env={**os.environ, **env}, timeout=60)

        deadline = time.monotonic() + 60
        while "position ok" not in (s := cli("status").stdout) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert cli("arm").returncode == 0
        r = cli("offboard")
        assert r.returncode == 0, (r.stdout, r.stderr, s)
        cut_at = []

        def during(t: float) -> None:
            if t > 1.0 and not cut_at:
                relay.cut = True
                cut_at.append(time.monotonic())

        states = node.subscriber(node.keys.state, State, latest_only=True)
        rep = fly(node, THESIS_SCENARIOS["small"], hold_s=0.0, server_timeout=30, wall_timeout=120,
                  during=during)
        assert cut_at, (rep.status, rep.message)
        assert rep.status == "ABORTED" and "vehicle" in rep.message, rep.message
        # the stand-in's failsafe after COM_OF_LOSS_T (1 s): it holds (zero velocity)
        time.sleep(3.0)
        st = states.recv(timeout=5.0)
        v = st.linear_velocity
        assert math.sqrt(v.x ** 2 + v.y ** 2 + v.z ** 2) < 0.05, st
        relay.cut = False  # spliced: telemetry resumes, the mode stays the failsafe's
        deadline = time.monotonic() + 20
        while "heartbeat 0." not in (s := cli("status").stdout) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert "mode AUTO.LOITER" in s and "ARMED" in s, s
        time.sleep(1.5)
        s = cli("status").stdout
        assert "mode AUTO.LOITER" in s and "not ready: mode AUTO.LOITER, not OFFBOARD" in s, s
