"""End to end with no simulator: ``ibvs up --driver camera --source VIDEO --calibration FILE``, then
``ibvs tags``, ``ibvs record``, a goal the controller ABORTS naming the missing vehicle, a dry-run
controller that servos open loop, and ``ibvs replay`` of the recording (played back and compared)."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

from ibvs_testing import REPO, ibvs_cmd, stop_proc

from schemas import Feedback, Image, TagDetections
from services.common.bus import BusSettings, wait_for_liveliness
from services.task_cli.mcap_reader import read_recording
from services.task_cli.stack import Stack, StackConfig


def _ibvs(settings: BusSettings, *args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
    return subprocess.run(ibvs_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=REPO, env=env)


def _quick_stale(tmp_path) -> Path:
    """Controller parameters that abort a goal on stale input after 2 s instead of 5 (test time)."""
    p = tmp_path / "params.yaml"
    p.write_text("stale_timeout: 2.0\n")
    return p


def _up(tmp_path, *args: str) -> tuple[subprocess.Popen, BusSettings]:
    """``ibvs up ARGS`` until its ready line; the router's endpoint from it."""
    proc = subprocess.Popen(ibvs_cmd("up", "--endpoint", "tcp/127.0.0.1:0", "--log-dir", str(tmp_path / "up"),
                                     *args), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            cwd=REPO, start_new_session=True)
    assert proc.stdout is not None
    lines = []
    for line in proc.stdout:
        lines.append(line)
        if line.startswith("ready: router on "):
            endpoint = line.split("ready: router on ", 1)[1].split(";", 1)[0].strip()
            return proc, BusSettings(robot="uav", endpoint=endpoint)
        if proc.poll() is not None:
            break
    stop_proc(proc)
    raise AssertionError("ibvs up did not get ready:\n" + "".join(lines))


def test_camera_robot_without_a_simulator(tmp_path, video, calibration, node, spawn) -> None:
    up, settings = _up(tmp_path, "--driver", "camera", "--services", "robot,detector", "--source", str(video),
                       "--calibration", str(calibration), "--loop")
    try:
        r = _ibvs(settings, "tags", "--json", "--timeout", "20")
        assert r.returncode == 0, r.stderr
        seen = TagDetections.model_validate_json(r.stdout.strip().splitlines()[-1])
        assert 0 in [d.id for d in seen.detections] and (seen.image_width, seen.image_height) == (640, 480)

        # a controller with no vehicle: the goal is ABORTED naming it, never a hang
        with Stack(StackConfig(endpoint=settings.endpoint, start_router=False, services=("controller",),
                               params=_quick_stale(tmp_path), log_level="WARNING", log_dir=tmp_path / "ctl")):
            r = _ibvs(settings, "task", "send", "--tag", "0", "--depth", "1.0", "--json",
                      "--wall-timeout", "60")
            assert r.returncode == 4, (r.stdout, r.stderr)
            result = json.loads(r.stdout.strip().splitlines()[-1])["result"]
            assert result["status"] == "ABORTED" and "no vehicle on this robot" in result["message"], result

        # --dry-run: the same goal servos open loop, feedback flows, until its own timeout
        with Stack(StackConfig(endpoint=settings.endpoint, start_router=False, services=("controller",),
                               controller_args=("--dry-run",), log_level="WARNING",
                               log_dir=tmp_path / "dry")):
            rec_path = tmp_path / "desk.mcap"
            env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
            rec_log = (tmp_path / "record.log").open("w")
            # the recorder asks sim/world only of a robot whose robot/info offers it: a camera alone
            # has none, so the goal's servo/status (its Goal, for --compare) is asked at once
            recorder = subprocess.Popen(ibvs_cmd("record", str(rec_path), "--duration", "9", "--images",
                                                 "all", "--raw"), cwd=REPO, env=env,
                                        stdout=rec_log, stderr=subprocess.STDOUT)
            r = _ibvs(settings, "task", "send", "--tag", "0", "--depth", "1.0", "--json", "--timeout", "6",
                      "--wall-timeout", "60")
            assert recorder.wait(60) == 0, (tmp_path / "record.log").read_text()
            # no sim/world asked of a robot that has none: nothing unanswered in the summary
            assert "unanswered" not in (tmp_path / "record.log").read_text()
            lines = [json.loads(x) for x in r.stdout.strip().splitlines()]
            fbs = [Feedback.model_validate(x["feedback"]) for x in lines if x["type"] == "feedback"]
            assert len(fbs) >= 5 and sum(f.tag_visible for f in fbs) >= 5, (r.stdout[-2000:], r.stderr)
            assert any(f.command.linear.z != 0.0 or f.command.linear.x != 0.0 for f in fbs)
            assert lines[-1]["type"] == "result" and "timeout" in lines[-1]["result"]["message"], lines[-1]
    finally:
        assert stop_proc(up, 20) == 0
    rec = read_recording(rec_path)
    assert len(rec.get("camera/image")) >= 10 and len(rec.get("tags")) >= 10 and rec.get("camera/info")
    assert rec.get("servo/feedback") and not rec.get("state") and not rec.get("imu")  # no vehicle
    assert any(st.goal is not None for st in rec.messages("servo/status")), rec.counts()

    # today's detector on the recorded frames: what the recording holds
    r = subprocess.run(ibvs_cmd("replay", str(rec_path), "--compare", "--json"), capture_output=True,
                       text=True, timeout=120, cwd=REPO)
    assert r.returncode == 0, r.stderr
    cmp = json.loads(r.stdout)
    assert cmp["frames_with_tags"] >= 10 and cmp["only_recorded"] == 0 and cmp["only_today"] == 0, cmp
    assert cmp["corner_px"]["max"] < 0.01, cmp
    assert cmp["feedback_frames"] >= 3 and cmp["feedback_missed"] == 0, cmp  # the goal's features too
    assert set(cmp["features"]) == {"xn", "yn", "an", "theta"}
    assert all(f["max"] < 1e-4 for f in cmp["features"].values()), cmp["features"]

    # and played back as the camera (no vehicle), the frames as recorded
    frames = node.subscriber(node.keys.camera_image, Image, depth=512)
    proc = spawn("replay", str(rec_path), "--speed", "2")
    spawn.wait_alive(node, "camera")
    assert not wait_for_liveliness(node.session, node.keys.alive("vehicle"), 0.3)
    assert proc.wait(60) == 0, spawn.log_of(proc)
    got = [(m.header.seq, m.header.stamp) for m in frames.drain()]
    recorded = [(m.header.seq, m.header.stamp) for m in rec.messages("camera/image")]
    # DROP QoS: a loaded box may lose frames on the way; those that come are the recorded ones, in order
    assert len(got) >= 10 and set(got) <= set(recorded) and got == sorted(got), (got[:5], recorded[:5])
    assert f"{len(recorded)} frames" in spawn.log_of(proc)


def test_camera_gone_aborts_the_goal_naming_it(tmp_path, video, calibration) -> None:
    """The camera process ends under a running (dry-run) goal: the stale-input abort names the
    camera and its token, not a simulator."""
    cfg = StackConfig(driver="camera", driver_args=("--source", str(video), "--calibration", str(calibration),
                                                    "--loop"),
                      controller_args=("--dry-run",), params=_quick_stale(tmp_path), log_level="WARNING",
                      log_dir=tmp_path / "stack")
    with Stack(cfg) as stack:
        settings = stack.settings
        env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
        out = (tmp_path / "send.out").open("w")
        send = subprocess.Popen(ibvs_cmd("task", "send", "--tag", "0", "--depth", "1.0", "--json",
                                         "--timeout", "120", "--wall-timeout", "90"), cwd=REPO, env=env,
                                stdout=out, stderr=subprocess.STDOUT, text=True)
        try:
            deadline = time.monotonic() + 60
            while '"feedback"' not in (tmp_path / "send.out").read_text() and time.monotonic() < deadline:
                assert send.poll() is None, (tmp_path / "send.out").read_text()
                time.sleep(0.1)
            assert stop_proc(stack.child("camera").proc) == 0  # the camera goes away mid-goal
            assert send.wait(60) == 4, (tmp_path / "send.out").read_text()
        finally:
            stop_proc(send)
    result = json.loads((tmp_path / "send.out").read_text().strip().splitlines()[-1])["result"]
    # the controller ends the goal at once when the camera's token goes (abort_on_loss), naming it
    assert result["status"] == "ABORTED" and "camera went away" in result["message"], result
    assert "alive/camera was undeclared" in result["message"], result
