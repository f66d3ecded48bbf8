"""`ibvs task send` and friends against a real stack in lockstep (issue 6)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ibvs_testing import REPO, ibvs_cmd

from schemas import Pose, Quaternion, State, Vector3, WorldInfo, WorldRequest
from services.common import frames
from services.common.cli_session import cli_node
from services.task_cli import metrics
from services.task_cli.stack import Stack, StackConfig


@pytest.fixture(scope="module")
def stack():
    with Stack(StackConfig(mode="lockstep", log_level="INFO")) as s:
        yield s


def ibvs(stack: Stack, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot}
    return subprocess.run(ibvs_cmd(*args), capture_output=True, text=True, timeout=timeout, env=env, cwd=REPO)


def camera_error(stack: Stack, tag_id: int, pose: Pose) -> metrics.PoseError:
    with cli_node(stack.settings) as node:
        world = node.call(node.keys.sim_world, WorldRequest(), WorldInfo)
        st = node.subscriber(node.keys.state, State, latest_only=True).recv(timeout=5)
    assert st is not None
    tag = next(t for t in world.tags if t.id == tag_id)
    return metrics.camera_error(st, frames.desired_camera_pose_world(tag, pose))


@pytest.mark.parametrize("scenario,start", [("large", "-0.9,-0.5,2.0,18"), ("small", "-0.2,0.2,1.4,10")])
def test_thesis_scenarios_succeed_through_task_send(stack, scenario, start):
    r = ibvs(stack, "reset", start)
    assert r.returncode == 0, r.stderr
    r = ibvs(stack, "task", "send", "--tag", "0", "--depth", "1", "--json", "--timeout", "60")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    lines = [json.loads(line) for line in r.stdout.splitlines()]
    assert lines[0]["type"] == "accepted"
    assert lines[-1]["type"] == "result" and lines[-1]["result"]["status"] == "SUCCEEDED"
    assert {"final_error", "duration_s", "message"} <= set(lines[-1]["result"])
    assert any(line["type"] == "feedback" for line in lines)
    err = camera_error(stack, 0, Pose(position=Vector3(z=1.0), orientation=Quaternion()))
    assert err.position_m < 0.01, err
    assert err.angle_deg < 1.0, err


def test_json_lines_and_exit_3_for_zero_quaternion(stack, tmp_path):
    pose = tmp_path / "thesis_goal.yaml"
    pose.write_text("position: {x: 0.0, y: 0.0, z: 1.0}\norientation: {x: 0.0, y: 0.0, z: 0.0, w: 0.0}\n")
    r = ibvs(stack, "task", "send", "--tag", "18", "--pose-file", str(pose), "--json")
    assert r.returncode == 3, r.stdout + r.stderr
    last = json.loads(r.stdout.splitlines()[-1])["result"]
    assert last["status"] == "REJECTED" and "quaternion" in last["message"].lower()
    assert "Traceback" not in r.stderr


def test_tag_not_in_world_exits_4_target_not_found(stack):
    r = ibvs(stack, "task", "send", "--tag", "7", "--depth", "1")
    assert r.returncode == 4, r.stdout + r.stderr
    assert "target not found" in (r.stdout + r.stderr).lower()


def test_cancel_exits_6(stack):
    assert ibvs(stack, "reset", "-0.9,-0.5,2.0,18").returncode == 0
    # slow enough to be still flying when the cancel comes: a lockstep flight runs faster than the
    # wall clock, and each `ibvs` call takes seconds on a loaded box
    v_max = json.loads(ibvs(stack, "params", "get", "v_max", "--json").stdout)["params"]["v_max"]
    assert ibvs(stack, "params", "set", "v_max=0.02").returncode == 0
    try:
        _cancel_exits_6(stack)
    finally:
        assert ibvs(stack, "params", "set", f"v_max={v_max}").returncode == 0


def _cancel_exits_6(stack):
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot}
    send = subprocess.Popen(ibvs_cmd("task", "send", "--tag", "0", "--json"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)
    assert send.stdout is not None
    first = json.loads(send.stdout.readline())
    assert first["type"] == "accepted"
    st = ibvs(stack, "task", "status", "--json")
    assert st.returncode == 0 and json.loads(st.stdout)["active"] is True
    c = ibvs(stack, "task", "cancel")
    assert c.returncode == 0, c.stderr
    out, err = send.communicate(timeout=30)
    assert send.returncode == 6, out[-1000:] + err
    assert json.loads(out.splitlines()[-1])["result"]["status"] == "CANCELED"


def test_bad_input_one_line_and_exit_codes(stack, tmp_path):
    cases = [
        (["task", "send", "--tag", "0", "--family", "99h9"], 2, "unknown tag family"),
        (["task", "send", "--tag", "zero"], 2, "--tag"),
        (["reset", "1,2,x,0"], 2, "X,Y,Z,YAW_DEG"),
        (["task", "send", "--tag", "0", "--endpoint", "tcp/127.0.0.1:9"], 7, "no zenoh router"),
    ]
    missing = tmp_path / "pose.yaml"
    missing.write_text("position: {x: 0, y: 0}\norientation: [0, 0, 0, 1]\n")
    cases.append((["task", "send", "--tag", "0", "--pose-file", str(missing)], 2, "position.z: missing"))
    for args, code, text in cases:
        r = ibvs(stack, *args, timeout=30)
        assert r.returncode == code, (args, r.returncode, r.stderr)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and text in lines[0], (args, r.stderr)


def test_world_and_state_json_shapes(stack):
    w = json.loads(ibvs(stack, "world", "--json").stdout)
    ids = {t["id"] for t in w["tags"]}
    assert {0, 18} <= ids
    t0 = next(t for t in w["tags"] if t["id"] == 0)  # the WorldInfo wire model
    assert set(t0) == {"id", "family", "size", "position", "yaw"} and t0["size"] == pytest.approx(0.2)
    assert set(t0["position"]) == {"x", "y", "z"}
    s = json.loads(ibvs(stack, "state", "--json").stdout)  # the State wire model
    assert set(s["body"]["position"]) == {"x", "y", "z"}
    assert set(s["camera"]["orientation"]) == {"x", "y", "z", "w"}
    assert isinstance(s["header"]["stamp"], float)
    q = np.array([s["camera"]["orientation"][c] for c in "xyzw"])
    assert abs(np.linalg.norm(q) - 1) < 1e-6


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_up_ready_then_sigterm_leaves_no_orphans(tmp_path):
    proc = subprocess.Popen(ibvs_cmd("up", "--endpoint", "tcp/127.0.0.1:0", "--mode", "lockstep"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    assert proc.stdout is not None
    ready: list[str] = []
    t = threading.Thread(target=lambda: ready.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(90)
    assert ready and ready[0].startswith("ready:"), (ready, proc.poll())
    kids = _children(proc.pid)
    assert len(kids) == 4  # router, sim, detector, controller
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(15) == 0
    time.sleep(0.2)
    assert not [k for k in kids if _alive(k)]


def test_up_reports_a_dead_service(tmp_path):
    bad_world = tmp_path / "world.yaml"
    bad_world.write_text("tags:\n  - id: 0\n    x: 0\n")  # y missing: the sim refuses to start
    r = subprocess.run(ibvs_cmd("up", "--endpoint", "tcp/127.0.0.1:0", "--world", str(bad_world)),
                       capture_output=True, text=True, timeout=90, cwd=REPO)
    assert r.returncode == 1
    assert "sim exited" in r.stderr and "y" in r.stderr
