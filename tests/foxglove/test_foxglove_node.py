"""Foxglove's own TypeScript code against a real flight: the recording and the live server.

A lockstep stack (sim + detector + controller) flies the thesis' large-displacement goal twice:
once recorded by ``ibvs record`` (default, Foxglove channels) and read back with ``@mcap/core``
(every channel's first message decoded from the file's own schema: protobufjs / JSON.parse);
once driven through ``ibvs foxglove`` by ``@foxglove/ws-protocol``'s ``FoxgloveClient`` on ``ws``
(channels advertised, camera frames and tags received, the goal service called, SUCCEEDED seen
on servo/result). The Node packages come from tests/foxglove/node (``npm ci`` in ``make test``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import time
from pathlib import Path

import pytest
from foxglove_testing import NODE_DIR, node_binary
from ibvs_testing import REPO, ibvs_cmd

from schemas import CameraInfo, CameraInfoRequest, Diagnostics, DiagnosticsRequest
from services.common.cli_session import cli_node
from services.foxglove.convert import channel_specs
from services.task_cli.plot import PANELS, plot_recording
from services.task_cli.record import read_recording
from services.task_cli.stack import Stack, StackConfig

START = "-0.9,-0.5,2.0,18"  # the thesis' large displacement


@pytest.fixture(scope="module")
def stack():
    with Stack(StackConfig(mode="lockstep", log_level="INFO")) as s:
        yield s


def _env(stack: Stack) -> dict[str, str]:
    return {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot}


def _ibvs(stack: Stack, *args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run(ibvs_cmd(*args), capture_output=True, text=True, timeout=timeout, env=_env(stack),
                          cwd=REPO)


def _spawn(stack: Stack, log: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen(ibvs_cmd(*args), stdout=log.open("w"), stderr=subprocess.STDOUT, env=_env(stack),
                            cwd=REPO)


def _wait_for(log: Path, pattern: str, proc: subprocess.Popen, timeout: float = 30.0) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, log.read_text())
        if m:
            return m
        assert proc.poll() is None, log.read_text()
        time.sleep(0.1)
    raise AssertionError(f"{pattern!r} not in {log}:\n{log.read_text()}")


def _stop(proc: subprocess.Popen) -> int:
    proc.terminate()
    try:
        return proc.wait(15)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait(5)


def test_recording_of_a_real_flight_decodes_with_mcap_core(stack: Stack, tmp_path: Path) -> None:
    node = node_binary()
    out = tmp_path / "flight.mcap"
    log = tmp_path / "record.log"
    assert _ibvs(stack, "reset", START).returncode == 0
    rec = _spawn(stack, log, "record", str(out), "--images", "every-5")
    try:
        _wait_for(log, r"recording ", rec)
        time.sleep(0.5)
        r = _ibvs(stack, "task", "send", "--tag", "0", "--depth", "1", "--json", "--timeout", "60")
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        time.sleep(0.5)
    finally:
        assert _stop(rec) == 0, log.read_text()
    p = subprocess.run([node, "read_mcap.mjs", str(out)], cwd=NODE_DIR, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    got = json.loads(p.stdout)
    ns = stack.settings.keys.ns
    chans = got["channels"]
    with cli_node(stack.settings) as n:
        info = n.call(n.keys.camera_info, CameraInfoRequest(), CameraInfo)
    # every channel that has messages decoded (the script exits 1 otherwise); these must have some
    for suffix in ("camera/image", "camera/info", "imu", "state", "tags", "cmd_vel", "servo/feedback",
                   "servo/result", "servo/status", "sim/world", "foxglove/calibration",
                   "foxglove/annotations", "foxglove/tf", "foxglove/scene"):
        c = chans[f"{ns}/{suffix}"]
        assert c["count"] > 0 and c["decoded"], (suffix, c)
    for suffix, spec in channel_specs(ns).items():
        c = chans.get(spec.topic)
        if c is not None:
            assert (c["schema"], c["encoding"]) == (spec.schema_name, spec.message_encoding), suffix
    img = got["image"]
    assert (img["width"], img["height"], img["encoding"], img["step"]) == (info.width, info.height, "mono8",
                                                                           info.width)
    assert img["bytes"] == info.width * info.height and img["frameId"] == "camera_optical"
    ann = chans[f"{ns}/foxglove/annotations"]["sample"]
    assert len(ann["points"]) >= 1 and len(ann["points"][0]["points"]) == 4
    assert any(t["text"] == "0" for t in ann["texts"])
    tf = chans[f"{ns}/foxglove/tf"]["sample"]["transforms"]
    pairs = {(t["parentFrameId"], t["childFrameId"]) for t in tf}
    assert pairs >= {("world", "body"), ("body", "camera_optical"), ("world", "tag_0")}
    cal = chans[f"{ns}/foxglove/calibration"]["sample"]
    assert cal["K"][0] == pytest.approx(info.fx) and cal["P"][2] == pytest.approx(info.cx)
    fb = chans[f"{ns}/servo/feedback"]["sample"]
    assert "error" in fb and "s_star_corners" in fb
    # log time is sim time (ns), publish time the wall clock
    st = chans[f"{ns}/state"]
    assert st["logTime"] < 3600 * 10**9 and abs(st["publishTime"] / 1e9 - time.time()) < 600
    # and ibvs plot reads the same file
    r = read_recording(out, decode_images=False)
    assert r.kind == "foxglove" and not r.undecodable
    assert r.messages("servo/result")[-1].status == "SUCCEEDED"
    assert plot_recording(r, tmp_path / "flight.png") == list(PANELS)


def _diag(stack: Stack) -> dict[str, float]:
    with cli_node(stack.settings) as n:
        return n.call(n.keys.diag("foxglove"), DiagnosticsRequest(), Diagnostics).counters


def test_live_server_with_foxglove_client(stack: Stack, tmp_path: Path) -> None:
    node = node_binary()
    log = tmp_path / "foxglove.log"
    assert _ibvs(stack, "reset", START).returncode == 0
    srv = _spawn(stack, log, "foxglove", "--port", "0")
    try:
        port = int(_wait_for(log, r"foxglove server on ws://127\.0\.0\.1:(\d+)", srv).group(1))
        # nobody connected: no zenoh subscription, nothing taken in while the sim runs
        time.sleep(1.0)
        d = _diag(stack)
        assert d["subscribed_keys"] == 0 and d["received"] == 0, d
        goal = json.dumps({"tag_id": 0, "depth": 1.0, "x": 0.0, "y": 0.0, "yaw": 0.0, "timeout_s": 60.0})
        ns = stack.settings.keys.ns
        p = subprocess.run([node, "live_client.mjs", f"ws://127.0.0.1:{port}", ns, goal, "150"], cwd=NODE_DIR,
                           capture_output=True, text=True, timeout=200)
        events = [json.loads(line) for line in p.stdout.splitlines() if line.startswith("{")]
        assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-2000:] + log.read_text()[-3000:]
        by = {}
        for e in events:
            by.setdefault(e["event"], e)
        topics = {c["topic"] for c in by["advertise"]["channels"]}
        assert topics == {s.topic for s in channel_specs(ns).values()}
        assert set(by["services"]["names"]) == {f"{ns}/servo/goal", f"{ns}/servo/cancel", f"{ns}/sim/reset"}
        assert {"services", "parameters"} <= set(by["serverInfo"]["capabilities"])
        assert by["firstImage"]["bytes"] > 0
        assert 0 in by["firstTags"]["ids"]
        assert by["parameters"]["count"] > 0
        accepted = by["serviceResponse"]["body"]
        assert accepted["accepted"] and accepted["goal_id"]
        end = events[-1]
        assert end["why"] == "SUCCEEDED" and end["got"]["feedback"] > 0 and end["got"]["annotations"] > 0
        # the client is gone: the server stops listening again
        deadline = time.monotonic() + 10
        while _diag(stack)["subscribed_keys"] != 0 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert _diag(stack)["subscribed_keys"] == 0
    finally:
        assert _stop(srv) == 0, log.read_text()


def test_live_services_and_parameters(stack: Stack, tmp_path: Path) -> None:
    """Reset, cancel, a rejected and a canceled goal, and servo/params through the parameter
    protocol (the controller's validation decides)."""
    node = node_binary()
    log = tmp_path / "foxglove.log"
    srv = _spawn(stack, log, "foxglove", "--port", "0")
    try:
        port = int(_wait_for(log, r"foxglove server on ws://127\.0\.0\.1:(\d+)", srv).group(1))
        ns = stack.settings.keys.ns
        p = subprocess.run([node, "services_client.mjs", f"ws://127.0.0.1:{port}", ns, "lambda/w", "120"],
                           cwd=NODE_DIR, capture_output=True, text=True, timeout=150)
        assert p.returncode == 0, p.stdout[-4000:] + p.stderr[-2000:] + log.read_text()[-3000:]
        steps = {e["step"]: e for e in (json.loads(line) for line in p.stdout.splitlines()
                                        if line.startswith("{"))}
        w0 = steps["params"]["lambda/w"]
        assert steps["params"]["count"] > 10 and isinstance(w0, int | float)
        assert steps["badParam"]["lambda/w"] == w0 and "lambda/w" in steps["badParam"]["status"]
        assert steps["goodParam"]["lambda/w"] == pytest.approx(w0 + 0.05)
        assert steps["restoreParam"]["lambda/w"] == pytest.approx(w0)
        assert steps["reset"]["body"]["ok"] is True
        assert steps["cancelIdle"]["body"] == {"ok": False, "goal_id": None, "message": "no active goal"}
        rej = steps["goalRejected"]["body"]
        assert rej["accepted"] is False and "depth" in rej["reason"], rej
        gid = steps["goal"]["body"]["goal_id"]
        assert steps["goal"]["body"]["accepted"] and gid
        assert steps["cancel"]["body"]["ok"] is True
        canceled = steps["canceled"]["body"]
        assert canceled["status"] == "CANCELED" and canceled["goal_id"] == gid
    finally:
        assert _stop(srv) == 0, log.read_text()
