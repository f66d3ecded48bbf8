"""``ibvs camera`` as a process on a real router: frames and camera/info on the bus, diag counters,
the token by role, and every way a source can be wrong or go away."""

from __future__ import annotations

import re
import subprocess
import time

import numpy as np
from ibvs_testing import REPO, ibvs_cmd

from schemas import CameraInfo, CameraInfoRequest, Diagnostics, DiagnosticsRequest, Image
from services.camera.source import classify, open_reader, to_mono8
from services.common.bus import CallError, wait_for_liveliness


def _diag(node, timeout: float = 5.0) -> dict[str, float]:
    return node.call(node.keys.diag("camera"), DiagnosticsRequest(), Diagnostics, timeout=timeout).counters


def _wait(pred, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.1)
    return False


def _run(settings, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    import os

    env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
    return subprocess.run(ibvs_cmd("camera", *args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, env=env)


def test_a_file_is_published_once_then_the_camera_ends(node, spawn, video, calibration) -> None:
    frames = node.subscriber(node.keys.camera_image, Image, depth=256)
    proc = spawn("camera", "--source", str(video), "--calibration", str(calibration))
    assert proc.wait(60) == 0, spawn.log_of(proc)
    log = spawn.log_of(proc)
    assert "end of file after 48 frames: the camera stops (--loop replays it)" in log, log
    m = re.search(r"stats: ended, frames read=(\d+) published=(\d+) dropped=(\d+)", log)
    assert m is not None, log  # every frame read is published or counted as dropped (newest wins)
    assert int(m.group(1)) == 48 and int(m.group(2)) + int(m.group(3)) == 48, m.group(0)
    got = frames.drain()
    assert len(got) >= 10, len(got)  # DROP congestion control loses some on the way on a loaded box
    seqs, stamps = [m.header.seq for m in got], [m.header.stamp for m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs) and max(seqs) <= 47
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
    assert abs(stamps[-1] - time.monotonic()) < 60  # the capture's CLOCK_MONOTONIC, not the file's
    r = open_reader(classify(str(video)))
    decoded = [to_mono8(r.read()) for _ in range(48)]
    r.close()
    m = got[-1]
    assert (m.width, m.height, m.encoding, m.header.frame_id) == (640, 480, "mono8", "camera_optical")
    assert np.array_equal(np.frombuffer(m.data, np.uint8).reshape(480, 640), decoded[m.header.seq])


def test_looping_file_serves_info_and_counts(node, spawn, video, calibration, flight) -> None:
    proc = spawn("camera", "--source", str(video), "--calibration", str(calibration), "--loop",
                 "--rate", "120")
    spawn.wait_alive(node, "camera")
    info = node.call(node.keys.camera_info, CameraInfoRequest(), CameraInfo)
    sim = flight["info"]
    assert (info.width, info.height, info.fx, info.cx, info.cy) == (sim.width, sim.height, sim.fx, sim.cx,
                                                                     sim.cy)
    assert info.rate_hz == 120.0  # the default mount: the sim's
    assert np.allclose(info.mount.orientation.as_list(), sim.mount.orientation.as_list(), atol=1e-12)
    assert _wait(lambda: _diag(node).get("loops", 0) >= 1), spawn.log_of(proc)
    d = _diag(node)
    assert d["frames_read"] >= 48 and d["frames_published"] >= 1 and d["streaming"] == 1.0
    assert d["read_errors"] == 0 and d["reopens"] == 0
    assert "end of file: looping" in spawn.log_of(proc)
    assert not wait_for_liveliness(node.session, node.keys.alive("vehicle"), 0.3)  # a camera, not a vehicle
    proc.terminate()
    assert proc.wait(20) == 0


def test_a_missing_device_is_retried_and_counted(node, spawn, calibration) -> None:
    proc = spawn("camera", "--source", "/dev/video9", "--calibration", str(calibration))

    def failed_opens() -> float:
        try:
            return _diag(node, 1.0).get("open_failures", 0)
        except CallError:
            return 0

    assert _wait(lambda: failed_opens() >= 3, 60), spawn.log_of(proc)
    log = spawn.log_of(proc)
    assert "/dev/video9: OpenCV cannot open /dev/video9: retrying in" in log, log
    assert _diag(node)["reopens"] >= 2 and proc.poll() is None
    # no frames, no token: the controller's stale abort names the camera
    assert not wait_for_liveliness(node.session, node.keys.alive("camera"), 0.3)


def test_bad_sources_and_calibrations_are_clear_errors(settings, tmp_path, video, flight) -> None:
    from camera_testing import write_opencv_calibration

    wrong = write_opencv_calibration(tmp_path / "wrong.yml", flight["info"], width=800)
    r = _run(settings, "--source", str(video), "--calibration", str(wrong))
    assert r.returncode == 1 and "is for 800x480 px but the stream is 640x480 px" in r.stderr, r.stderr
    corrupt = tmp_path / "clip.mp4"
    corrupt.write_bytes(np.random.default_rng(1).integers(0, 256, 50000, dtype=np.uint8).tobytes())
    cal = tmp_path / "ok.yml"
    write_opencv_calibration(cal, flight["info"])
    r = _run(settings, "--source", str(corrupt), "--calibration", str(cal))
    assert r.returncode == 1 and "finds no video stream in this file" in r.stderr, r.stderr
    r = _run(settings, "--source", str(video))
    assert r.returncode == 2 and "camera_calibration" in r.stderr and "calibrateCamera" in r.stderr, r.stderr
    r = _run(settings, "--source", str(tmp_path / "nope.avi"), "--calibration", str(cal))
    assert r.returncode == 1 and "no such file or folder" in r.stderr, r.stderr
