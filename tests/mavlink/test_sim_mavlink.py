"""End to end in realtime: ``ibvs up --driver sim-mavlink`` (the sim as camera + stand-in PX4, the
MAVLink driver as vehicle, detector, controller). Goals are REJECTED until the operator arms and
starts offboard; then the thesis' large case flies to SUCCEEDED (ground truth from the sim's
``state``); a second GCS switching the mode mid-goal ABORTS it with the reason and the driver
does not switch back; foreign MAVLink on the driver's port is counted and ignored.

One stack for the module (one sim start-up); the tests run in file order and build on each other."""

from __future__ import annotations

import math
import os
import subprocess
import time

import pytest
from ibvs_testing import ibvs_cmd
from mavlink_testing import free_port

from schemas import Diagnostics, DiagnosticsRequest
from services.common.cli_session import cli_node
from services.mavlink.autopilot import PX4_POSCTL
from services.mavlink.link import mavlink, open_link, parse_url
from services.robot import drivers
from services.task_cli.flight import THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig

LARGE = THESIS_SCENARIOS["large"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    gcs = free_port()
    cfg = StackConfig(driver="sim-mavlink", mode="realtime", start="-0.9,-0.5,2.0,18",
                      log_dir=tmp_path_factory.mktemp("stack"),
                      driver_args=("--mavlink", f"udpin://127.0.0.1:{gcs}"))
    with Stack(cfg) as st:
        st.gcs_port = gcs
        yield st


@pytest.fixture
def node(stack):
    with cli_node(stack.settings, "test", wait_s=10) as n:
        yield n


def vehicle_cli(stack, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.settings.robot}
    return subprocess.run(ibvs_cmd("vehicle", *args), capture_output=True, text=True, env=env, timeout=60)


def status(stack) -> str:
    return vehicle_cli(stack, "status").stdout


def test_goals_rejected_until_the_operator_arms_and_starts_offboard(stack, node) -> None:
    deadline = time.monotonic() + 60  # the autopilot heard, its limits read: only the operator's steps miss
    while "not ready: not armed" not in status(stack) and time.monotonic() < deadline:
        time.sleep(0.5)
    time.sleep(1.5)  # robot/info (1 Hz) has reached the controller
    rep = fly(node, LARGE, hold_s=0.0, server_timeout=30)
    assert rep.status == "REJECTED" and rep.message.startswith("vehicle not ready: "), rep.message
    r = vehicle_cli(stack, "offboard")
    assert r.returncode == 1 and "offboard refused: not armed" in r.stderr, r.stderr
    r = vehicle_cli(stack, "arm")
    assert r.returncode == 0 and "ARMED" in r.stdout, (r.stdout, r.stderr)
    r = vehicle_cli(stack, "offboard")
    assert r.returncode == 0 and "mode OFFBOARD" in r.stdout, (r.stdout, r.stderr)
    assert "ready for a goal" in status(stack)


def test_large_case_flies_to_succeeded_in_realtime(stack, node) -> None:
    rep = fly(node, LARGE, hold_s=1.0, server_timeout=30, wall_timeout=240)
    assert rep.status == "SUCCEEDED", (rep.status, rep.message)
    # ground truth: the camera came to rest on the goal (1 m above tag 0), within 2 cm
    assert rep.final_position_error_mm is not None and rep.final_position_error_mm < 20.0, rep.summary()
    last = rep.states[-1]
    v = last.linear_velocity
    assert math.sqrt(v.x ** 2 + v.y ** 2 + v.z ** 2) < 0.05, last
    assert "mode OFFBOARD" in status(stack)


def test_a_second_gcs_switching_mode_aborts_the_goal(stack, node) -> None:
    gcs = open_link(parse_url(f"udpout://127.0.0.1:{stack.gcs_port}"), source_system=255,
                    source_component=190)
    sent = []

    def during(t: float) -> None:
        if t > 1.0 and not sent:  # mid-goal: the other GCS takes the vehicle to POSCTL
            gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_POSCTL, 0, 0, 0, 0, 0)
            sent.append(t)

    try:
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        rep = fly(node, LARGE, hold_s=0.0, server_timeout=30, wall_timeout=120, during=during)
    finally:
        gcs.close()
    assert sent, ("the goal ended before the mode change", rep.status, rep.message, rep.feedback_count)
    assert rep.status == "ABORTED", (rep.status, rep.message)
    assert rep.message == "vehicle not ready: mode POSCTL, not OFFBOARD (`ibvs vehicle offboard`)"
    time.sleep(2.0)  # the driver keeps streaming setpoints: they never bring OFFBOARD back
    s = status(stack)
    assert "mode POSCTL" in s and "ARMED" in s, s
    # and the next goal is REJECTED with the same reason
    rep = fly(node, LARGE, hold_s=0.0, server_timeout=30)
    assert rep.status == "REJECTED" and "mode POSCTL, not OFFBOARD" in rep.message


def test_foreign_mavlink_is_counted_and_ignored(stack, node) -> None:
    port = drivers._MAVLINK_PORTS[stack.settings.robot]
    import socket

    other = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(500):  # a flood: another PX4 (system 42) in OFFBOARD and ARMED, heartbeats
            hb = other.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                        mavlink.MAV_MODE_FLAG_SAFETY_ARMED | 1, 6 << 16, 4)
            s.sendto(hb.pack(other), ("127.0.0.1", port))
            if i % 100 == 0:
                s.sendto(b"garbage, not MAVLink " * 4, ("127.0.0.1", port))
                s.sendto(bytes([0xFD, 3, 0, 0, i % 256, 1, 1]) + (60000).to_bytes(3, "little") + b"abc\0\0",
                         ("127.0.0.1", port))
    time.sleep(1.0)
    d = node.call(node.keys.diag("vehicle"), DiagnosticsRequest(), Diagnostics, timeout=5)
    c = d.counters
    # a flood overflows the socket's buffer (the kernel drops some): what arrives is counted
    assert c["mavlink_foreign"] >= 100 and c["mavlink_bad"] >= 1 and c["mavlink_unknown"] >= 1, c
    s = status(stack)
    assert "(system 1)" in s and "mode POSCTL" in s, s  # still the stand-in's own state
