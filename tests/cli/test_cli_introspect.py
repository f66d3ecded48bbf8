"""`ibvs keys | echo | hz | params | diag` and the one-CLI rules (issue 13), against a real stack in
lockstep: text and --json output of each command, every --json output validated with jsonschema
against what `ibvs schemas` writes, an invalid `params set`, the figures of a CANCELED and a
PREEMPTED result, exit 7 + the same hint from every command, `ibvs up` from a folder holding its
own `schemas/` and `services/` packages."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import pytest
from ibvs_testing import REPO, ibvs_cmd

from services.common.cli_errors import NO_SERVER_HINT
from services.task_cli.stack import Stack, StackConfig

RATE_HZ = 30.0  # the default world's camera rate: one control iteration per frame
# what a user runs: the console script (`python -m` would itself put the current folder first)
IBVS = Path(sys.executable).with_name("ibvs")


@pytest.fixture(scope="module")
def stack():
    with Stack(StackConfig(mode="lockstep", log_level="INFO")) as s:
        yield s


@pytest.fixture(scope="module")
def schemas(tmp_path_factory) -> dict[str, dict]:
    """Model name -> JSON Schema, as `ibvs schemas --out DIR` writes them."""
    out = tmp_path_factory.mktemp("schemas")
    r = subprocess.run(ibvs_cmd("schemas", "--out", str(out)), capture_output=True, text=True, cwd=REPO,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    return {p.name.removesuffix(".schema.json"): json.loads(p.read_text()) for p in out.glob("*.schema.json")}


def ibvs(stack: Stack | None, *args: str, timeout: float = 120.0,
         cwd: Path = REPO) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if stack is not None:
        env.update(IBVS_ENDPOINT=stack.endpoint, IBVS_ROBOT=stack.config.robot)
    return subprocess.run(ibvs_cmd(*args), capture_output=True, text=True, timeout=timeout, env=env, cwd=cwd)


def valid(schemas: dict[str, dict], model: str, obj: object) -> object:
    jsonschema.validate(obj, schemas[model])
    return obj


def ok(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 0, (r.args, r.returncode, r.stdout[-2000:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    return r.stdout


# -- keys ----------------------------------------------------------------------------------------


def test_keys_text_and_json(stack, schemas):
    out = ok(ibvs(stack, "keys", "--duration", "2"))
    assert "streams under ibvs/" in out
    for key, model in [("camera/image", "Image"), ("tags", "TagDetections"), ("state", "State"),
                       ("cmd_vel", "Twist"), ("imu", "Imu")]:
        line = next(ln for ln in out.splitlines() if ln.split()[:1] == [key])
        assert model in line and " Hz" in line and line.rstrip().endswith(" s"), line
    assert "servo/goal" in out and "served by controller" in out
    assert "services up (alive/<service>): controller, detector, robot" in out

    entries = json.loads(ok(ibvs(stack, "keys", "--json", "--duration", "2")))
    assert isinstance(entries, list)
    for e in entries:
        valid(schemas, "KeyEntry", e)
    streams = {e["key"]: e for e in entries if e["kind"] == "stream"}
    assert streams["tags"]["type"] == "TagDetections" and streams["tags"]["rate_hz"] > 0
    assert streams["camera/image"]["last_stamp"] > 0
    queryables = {e["key"]: e["service"] for e in entries if e["kind"] == "queryable"}
    assert queryables["servo/params"] == "controller" and queryables["sim/reset"] == "robot"
    assert queryables["servo/goal"] == "controller" and queryables["diag/detector"] == "detector"
    assert {e["service"] for e in entries if e["kind"] == "liveliness"} == {"robot", "detector", "controller"}


# -- echo ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("key,model", [
    ("tags", "TagDetections"), ("camera/info", "CameraInfo"), ("state", "State"), ("imu", "Imu"),
    ("cmd_vel", "Twist"), ("camera/image", "Image"), ("servo/status", "ServoStatus"),
    ("sim/world", "WorldInfo"), ("diag/robot", "Diagnostics"), ("servo/params", "ParamsResponse"),
])
def test_echo_json_is_the_wire_model(stack, schemas, key, model):
    lines = ok(ibvs(stack, "echo", key, "-n", "2", "--json", "--period", "0.1")).splitlines()
    assert len(lines) == 2
    for ln in lines:
        valid(schemas, model, json.loads(ln))


def test_echo_text_units_and_image_summary(stack):
    out = ok(ibvs(stack, "echo", "state", "--once"))
    assert "stamp: " in out and "# time of the data, seconds, robot clock" in out
    assert "linear_velocity: {x: " in out and "m/s" in out
    assert "---" not in out  # one message
    out = ok(ibvs(stack, "echo", "camera/image", "-n", "3"))
    frames = [ln for ln in out.splitlines() if ln != "---"]
    assert len(frames) == 3 and all(ln.startswith("Image seq ") and "640x480 px mono8" in ln for ln in frames)
    assert len(out) < 1000  # a summary, never the pixels
    r = ibvs(stack, "echo", "no/such/key")
    assert r.returncode == 2 and "unknown key" in r.stderr and "camera/info" in r.stderr


# -- hz ------------------------------------------------------------------------------------------


def test_hz_text_and_json(stack, schemas):
    out = ok(ibvs(stack, "hz", "tags", "--duration", "2.5"))
    assert "average rate: " in out and " Hz" in out and "std dev: " in out and "total:" in out
    lines = ok(ibvs(stack, "hz", "imu", "--duration", "2", "--json")).splitlines()
    rep = valid(schemas, "RateReport", json.loads(lines[-1]))
    assert rep["key"] == "imu" and rep["type"] == "Imu" and rep["count"] > 10 and rep["malformed"] == 0
    assert rep["rate_hz"] > 0 and rep["min_s"] <= rep["mean_s"] <= rep["max_s"]
    assert abs(rep["rate_hz"] - 1.0 / rep["mean_s"]) < 1e-6 * rep["rate_hz"]
    assert rep["stamp_rate_hz"] > 0  # the sim clock's rate, from the stamps
    r = ibvs(stack, "hz", "sim/world", "--duration", "0.5")
    assert r.returncode == 2 and "ibvs echo sim/world" in r.stderr


# -- params --------------------------------------------------------------------------------------


def test_params_list_get_set_and_invalid_set(stack, schemas):
    out = ok(ibvs(stack, "params"))
    kp = next(ln for ln in out.splitlines() if ln.startswith("k/p "))
    assert "#" in kp  # with its description
    assert any(ln.startswith("v_max ") and "m/s" in ln for ln in out.splitlines())
    assert "[0, 100]" in kp  # its range, from the controller's descriptor
    full = valid(schemas, "ParamsResponse", json.loads(ok(ibvs(stack, "params", "list", "--json"))))
    before = full["params"]
    # descriptors come over the wire from the running controller, capped by its robot's limits
    desc = full["descriptors"]
    assert set(desc) == set(before)
    assert desc["k/p"]["type"] == "float" and "PID" in desc["k/p"]["description"]
    assert desc["law"]["choices"] and before["law"] in desc["law"]["choices"]
    from schemas import RobotInfo, RobotInfoRequest
    from services.common.cli_session import cli_node

    with cli_node(stack.settings, "test") as node:
        info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=10)
    assert desc["v_max"]["max"] == info.max_speed and desc["w_max"]["max"] == info.max_yaw_rate

    got = json.loads(ok(ibvs(stack, "params", "get", "k/p", "v_max", "--json")))
    valid(schemas, "ParamsResponse", got)
    assert got["params"] == {"k/p": before["k/p"], "v_max": before["v_max"]}

    # invalid: one key out of range in a set of two -> the controller's reason, exit 3, nothing changed
    r = ibvs(stack, "params", "set", "v_max=0.25", "k/p=-3")
    assert r.returncode == 3, (r.stdout, r.stderr)
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "k/p" in err[0] and "range" in err[0], r.stderr
    now = json.loads(ok(ibvs(stack, "params", "--json")))["params"]
    assert now == before

    r = ibvs(stack, "params", "get", "k/pp")
    assert r.returncode == 2 and "did you mean k/p" in r.stderr

    new_vmax = before["v_max"] * 0.5
    out = ok(ibvs(stack, "params", "set", f"v_max={new_vmax}"))
    assert f"v_max: {before['v_max']:g} -> {new_vmax:g}" in out
    back = valid(schemas, "ParamsResponse",
                 json.loads(ok(ibvs(stack, "params", "set", f"v_max={before['v_max']}", "--json"))))
    assert back["ok"] and back["params"]["v_max"] == before["v_max"]


# -- diag ----------------------------------------------------------------------------------------


def test_diag_text_and_json(stack, schemas):
    out = ok(ibvs(stack, "diag"))
    for svc in ("robot", "detector", "controller"):
        assert f"{svc}: up " in out
    assert "received" in out and "malformed" in out and "dropped" in out
    assert "latency_ms_p50" in out and " ms" in out  # the sim's own counters, with their unit
    lines = ok(ibvs(stack, "diag", "--json")).splitlines()
    diags = [valid(schemas, "Diagnostics", json.loads(ln)) for ln in lines]
    assert [d["service"] for d in diags] == ["controller", "detector", "robot"]
    det = next(d for d in diags if d["service"] == "detector")
    assert any(c["key"].endswith("/camera/image") and c["kind"] == "sub" and c["received"] > 0
               for c in det["channels"])
    one = ok(ibvs(stack, "diag", "robot", "--json")).splitlines()
    assert len(one) == 1 and json.loads(one[0])["service"] == "robot"


# -- the other --json outputs: the wire models ---------------------------------------------------


def test_state_world_tags_status_json_are_wire_models(stack, schemas, tmp_path):
    valid(schemas, "State", json.loads(ok(ibvs(stack, "state", "--json"))))
    valid(schemas, "WorldInfo", json.loads(ok(ibvs(stack, "world", "--json"))))
    snap = tmp_path / "snap.png"
    r = ibvs(stack, "tags", "--json", "--snapshot", str(snap))
    tags = valid(schemas, "TagDetections", json.loads(ok(r)))
    assert tags["detections"] and snap.stat().st_size > 0
    valid(schemas, "ServoStatus", json.loads(ok(ibvs(stack, "task", "status", "--json"))))
    r = ibvs(stack, "task", "cancel", "--json")  # nothing to cancel: exit 1, still the reply
    assert r.returncode == 1
    assert valid(schemas, "CancelResponse", json.loads(r.stdout))["ok"] is False
    out = ok(ibvs(stack, "state"))
    assert " m " in out and " deg " in out and " m/s " in out  # units on every number


def _send(stack: Stack, *args: str) -> subprocess.Popen:
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": stack.config.robot}
    # --timeout 900 sim s: a slow lockstep goal must not time out while a loaded box runs the test
    return subprocess.Popen(ibvs_cmd("task", "send", "--json", "--timeout", "900", *args),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=REPO)


def _read_until_feedback(proc: subprocess.Popen, n: int) -> list[dict]:
    assert proc.stdout is not None
    lines: list[dict] = []
    while sum(ln["type"] == "feedback" for ln in lines) < n:
        line = proc.stdout.readline()
        assert line, proc.stderr.read() if proc.stderr else ""
        lines.append(json.loads(line))
    return lines


def _rest(proc: subprocess.Popen, timeout: float = 60.0) -> str:
    """The rest of stdout after readline()s (communicate() would bypass the text buffer)."""
    assert proc.stdout is not None
    out = proc.stdout.read()
    proc.wait(timeout)
    return out


def _check_figures(res: dict, status: str) -> None:
    assert res["status"] == status
    assert res["iterations"] > 5, res  # was 0 before issue 13
    assert res["duration_s"] > 0.1, res  # was 0 s
    # one iteration per served camera frame after the acceptance frame (a frame the lockstep sim
    # skipped after a miss is not served): duration >= iterations periods
    frames = res["duration_s"] * RATE_HZ
    assert frames * 0.5 <= res["iterations"] <= frames + 1.01, res
    assert res["final_error"] > 1e-4, res  # mid-flight from the large displacement
    assert res["final_error_rotation"] >= 0.0


@pytest.fixture
def slow_servo(stack):
    """v_max 0.02 m/s: goals take minutes of sim time, so that they are still running when the
    test preempts or cancels them (a lockstep flight may run faster than the wall clock)."""
    v_max = json.loads(ok(ibvs(stack, "params", "get", "v_max", "--json")))["params"]["v_max"]
    ok(ibvs(stack, "params", "set", "v_max=0.02"))
    try:
        yield
    finally:
        ok(ibvs(stack, "params", "set", f"v_max={v_max}"))


def test_canceled_and_preempted_results_carry_real_figures(stack, schemas, slow_servo):
    assert ibvs(stack, "reset", "-0.9,-0.5,2.0,18").returncode == 0
    a = _send(stack, "--tag", "0")
    head = _read_until_feedback(a, 5)
    b = _send(stack, "--tag", "0", "--depth", "1.3")  # preempts a
    out_a = _rest(a)
    assert a.returncode == 5, out_a[-1000:]
    lines_a = head + [json.loads(ln) for ln in out_a.splitlines()]
    for ln in lines_a:
        valid(schemas, "GoalReply", ln)
    res_a = lines_a[-1]["result"]
    _check_figures(res_a, "PREEMPTED")
    assert res_a["message"].startswith("preempted by goal ")

    head_b = _read_until_feedback(b, 5)
    c = ibvs(stack, "task", "cancel", "--json")
    if c.returncode != 0:  # say how b ended
        b.kill()
        raise AssertionError((c.stdout, c.stderr, _rest(b)[-1500:]))
    assert valid(schemas, "CancelResponse", json.loads(c.stdout))["ok"] is True
    out_b = _rest(b)
    assert b.returncode == 6
    lines_b = head_b + [json.loads(ln) for ln in out_b.splitlines()]
    for ln in lines_b:
        valid(schemas, "GoalReply", ln)
    res_b = lines_b[-1]["result"]
    _check_figures(res_b, "CANCELED")
    # the last feedback before the cancel is at most the result's frame
    last_fb = [ln["feedback"] for ln in lines_b if ln["type"] == "feedback"][-1]
    assert last_fb["stamp"] - head_b[0]["accepted"]["stamp"] <= res_b["duration_s"] + 1e-9
    st = json.loads(ok(ibvs(stack, "task", "status", "--json")))
    assert st["last_result"]["status"] == "CANCELED"
    assert st["last_result"]["iterations"] == res_b["iterations"]


def test_send_json_rejected_is_a_goal_reply(stack, schemas, tmp_path):
    pose = tmp_path / "zero_q.yaml"
    pose.write_text("position: {x: 0.0, y: 0.0, z: 1.0}\norientation: {x: 0.0, y: 0.0, z: 0.0, w: 0.0}\n")
    r = ibvs(stack, "task", "send", "--tag", "0", "--pose-file", str(pose), "--json")
    assert r.returncode == 3
    (line,) = r.stdout.splitlines()
    rep = valid(schemas, "GoalReply", json.loads(line))
    assert rep["type"] == "result" and rep["result"]["status"] == "REJECTED"


# -- exit 7 and the hint, the same from every command --------------------------------------------

COMMANDS = [
    ["keys", "--duration", "0.3"], ["echo", "tags", "--timeout", "1"], ["hz", "tags", "--duration", "0.5"],
    ["params"], ["diag", "--timeout", "0.5"], ["tags", "--timeout", "1"], ["state", "--timeout", "1"],
    ["world"], ["task", "status"], ["task", "cancel"], ["reset", "0,0,1,0"],
    ["vehicle", "status", "--timeout", "1"],
]


def _run_all(argvs: list[list[str]], env: dict[str, str], cwd: Path,
             at_once: int = 3) -> list[subprocess.CompletedProcess]:
    """Run the commands a few side by side (each mostly waits for a timeout; more at once would
    starve their own connection on a 2-core box) and collect them."""
    done = []
    for i in range(0, len(argvs), at_once):
        batch = argvs[i:i + at_once]
        procs = [subprocess.Popen(ibvs_cmd(*a), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                  env=env, cwd=cwd) for a in batch]
        for a, p in zip(batch, procs, strict=True):
            out, err = p.communicate(timeout=120)
            done.append(subprocess.CompletedProcess(a, p.returncode, out, err))
    return done


def test_no_router_exit_7_and_the_hint(tmp_path):
    argvs = [[*a, "--endpoint", "tcp/127.0.0.1:9"] for a in
             [*COMMANDS, ["record", "never.mcap", "--duration", "1"]]]
    for r in _run_all(argvs, dict(os.environ), tmp_path):
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 7, (r.args, r.returncode, r.stderr)
        assert len(lines) == 1 and lines[0].startswith("ibvs: error: no zenoh router"), (r.args, r.stderr)
        assert NO_SERVER_HINT in lines[0], r.args


def test_no_service_exit_7_and_the_hint(stack, tmp_path):
    """A router but no such robot: the services are not there."""
    env = {**os.environ, "IBVS_ENDPOINT": stack.endpoint, "IBVS_ROBOT": "nobody"}
    for r in _run_all(COMMANDS, env, tmp_path):
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 7, (r.args, r.returncode, r.stderr)
        assert len(lines) == 1 and NO_SERVER_HINT in lines[0], (r.args, r.stderr)
        assert "running" in lines[0] or "nothing live" in lines[0], (r.args, lines[0])


# -- ibvs up from any folder, logs kept -------------------------------------------------------------


def test_up_from_a_folder_with_its_own_schemas_and_services(tmp_path, schemas):
    proj = tmp_path / "my_project"
    for pkg in ("schemas", "services"):
        (proj / pkg).mkdir(parents=True)
        (proj / pkg / "__init__.py").write_text(f"raise ImportError('the user\\'s own {pkg} package')\n")
    # and the JSON Schemas of ours written into the user's schemas/ folder, as a user would
    r = subprocess.run([str(IBVS), "schemas", "--out", "schemas"], capture_output=True, text=True, cwd=proj)
    assert r.returncode == 0 and (proj / "schemas" / "Goal.schema.json").exists(), r.stderr
    logs = tmp_path / "logs"
    proc = subprocess.Popen([str(IBVS), "up", "--endpoint", "tcp/127.0.0.1:0", "--mode", "lockstep",
                             "--robot", "anyfolder", "--log-dir", str(logs)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=proj)
    assert proc.stdout is not None
    ready: list[str] = []
    t = threading.Thread(target=lambda: ready.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(120)
    try:
        died = proc.stderr.read() if proc.poll() is not None else ""
        assert ready and ready[0].startswith("ready:"), (ready, died)
        assert f"logs in {logs}" in ready[0]
        endpoint = ready[0].split("router on ", 1)[1].split(";")[0]
        env = {**os.environ, "IBVS_ENDPOINT": endpoint, "IBVS_ROBOT": "anyfolder"}
        r = subprocess.run(ibvs_cmd("diag", "--json"), capture_output=True, text=True, env=env, cwd=REPO,
                           timeout=60)
        services = [json.loads(ln)["service"] for ln in r.stdout.splitlines()]
        assert services == ["controller", "detector", "robot", "supervisor"], r.stderr  # ibvs up supervises
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert f"logs kept in {logs}" in err
    for name in ("router", "sim", "detector", "controller"):
        text = (logs / f"{name}.log").read_text()
        assert "ImportError" not in text and "Traceback" not in text, text[-2000:]
    assert "ready: " in (logs / "sim.log").read_text()
    # ibvs demo too (a short goal timeout: only the stack start and the report matter here)
    r = subprocess.run([str(IBVS), "demo", "--scenario", "small", "--timeout", "0.5", "--json"],
                       capture_output=True, text=True, cwd=proj, timeout=180)
    assert r.returncode in (0, 4), (r.returncode, r.stdout[-2000:], r.stderr[-3000:])
    rep = valid(schemas, "DemoReport", json.loads(r.stdout))
    assert rep["scenario"] == "small" and rep["iterations"] > 0 and "ImportError" not in r.stderr


def test_up_default_log_dir_is_kept_after_a_clean_stop(tmp_path):
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # the default folder goes to the temporary directory
    proc = subprocess.Popen(ibvs_cmd("up", "--endpoint", "tcp/127.0.0.1:0", "--mode", "lockstep",
                                     "--robot", "logsdefault"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)
    assert proc.stdout is not None
    ready: list[str] = []
    t = threading.Thread(target=lambda: ready.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(120)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert ready and ready[0].startswith("ready:"), (ready, err)
    folder = Path(ready[0].split("logs in ", 1)[1].split(". Ctrl-C", 1)[0])
    assert folder.parent == tmp_path and folder.name.startswith("ibvs-up-")
    assert proc.returncode == 0 and f"logs kept in {folder}" in err
    assert "ready: " in (folder / "controller.log").read_text()
