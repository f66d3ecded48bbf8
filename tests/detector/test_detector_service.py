"""``ibvs detector`` and ``ibvs tags`` as real processes against a real router."""

from __future__ import annotations

import re
import subprocess
import threading
import time
from pathlib import Path

import cv2
import msgpack
import numpy as np
import pytest
from ibvs_testing import REPO, ibvs_cmd

from schemas import Diagnostics, DiagnosticsRequest, Header, Image, TagDetections
from services.common.bus import BusSettings, Node
from services.detector.detect import Detector, tag_size_px, tag_yaw
from services.detector.synthetic import low_contrast_scene, render

RNG_SEED = 21
TAG_SPECS = [dict(id=8, center=(200.0, 220.0), size_px=110.0, yaw=0.3),
             dict(id=13, center=(450.0, 260.0), size_px=90.0, yaw=-2.5, tilt=(0.3, 0.0))]


@pytest.fixture(scope="module")
def tag_frame() -> np.ndarray:
    return render(np.random.default_rng(RNG_SEED), TAG_SPECS, noise=1.5).image


def _image(arr: np.ndarray, seq: int) -> Image:
    h, w = arr.shape
    return Image(header=Header(stamp=seq / 30.0, seq=seq, frame_id="camera_optical"), width=w, height=h,
                 data=arr.tobytes())


def _start_detector(spawn, node: Node, *args: str):
    proc = spawn("detector", "--log-level", "INFO", *args)
    spawn.wait_alive(node, "detector")
    return proc


def _wait_tags(sub, seq: int, timeout: float = 10.0) -> TagDetections | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = sub.recv(timeout=0.2)
        if msg is not None and msg.header.seq == seq:
            return msg
    return None


def test_one_tags_message_per_frame_and_bad_frames_survived(spawn, node: Node,
                                                            tag_frame: np.ndarray) -> None:
    tags = node.subscriber(node.keys.tags, TagDetections, depth=256)
    frames = node.publisher(node.keys.camera_image, Image, reliable=True)
    proc = _start_detector(spawn, node)
    empty = np.full((480, 640), 120, np.uint8)

    # The detector's subscriber may be declared just after its liveliness token: repeat the first
    # frame until it is answered.
    first = None
    for _ in range(100):
        frames.put(_image(empty, 0))
        first = tags.recv(timeout=0.2)
        if first is not None:
            break
    assert first is not None, spawn.log_of(proc)
    assert first.header.seq == 0 and first.detections == []
    time.sleep(0.3)
    tags.drain()

    # Lockstep-like: each frame is answered exactly once, with its own header.
    for seq in range(1, 9):
        arr = tag_frame if seq % 2 else empty
        frames.put(_image(arr, seq))
        out = _wait_tags(tags, seq)
        assert out is not None, spawn.log_of(proc)
        assert out.header.stamp == pytest.approx(seq / 30.0)
        assert out.image_width == 640 and out.image_height == 480
        assert sorted(d.id for d in out.detections) == ([8, 13] if seq % 2 else [])
    assert tags.drain() == []

    # Garbage, a short Image, a wrong encoding: dropped (no tags for them), the service lives on.
    assert node.session is not None
    key = node.keys.camera_image
    node.session.put(key, b"garbage")
    good = _image(empty, 100).model_dump()
    node.session.put(key, msgpack.packb({**good, "data": b"\0" * 1000}, use_bin_type=True))
    node.session.put(key, msgpack.packb({**good, "encoding": "rgb8"}, use_bin_type=True))
    node.session.put(key, msgpack.packb([1, 2, 3]))
    time.sleep(0.5)
    frames.put(_image(tag_frame, 101))
    out = _wait_tags(tags, 101)
    assert out is not None, spawn.log_of(proc)
    assert sorted(d.id for d in out.detections) == [8, 13]
    assert [m.header.seq for m in tags.drain()] == []
    assert proc.poll() is None
    assert "malformed" in spawn.log_of(proc)

    # A burst: frames never queue behind a detection. Each is either answered or counted skipped,
    # and the newest one is always answered.
    skipped0 = out.skipped_frames
    for seq in range(200, 240):
        frames.put(_image(tag_frame, seq))
    got: list[TagDetections] = []
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and not (got and got[-1].header.seq == 239):
        m = tags.recv(timeout=0.2)
        if m is not None:
            got.append(m)
    assert got and got[-1].header.seq == 239, spawn.log_of(proc)
    last = got[-1]
    answered = [m.header.seq for m in got]
    assert answered == sorted(set(answered))
    assert len(answered) + last.skipped_frames - skipped0 == 40


def _publish_loop(settings: BusSettings, frame: np.ndarray, stop: threading.Event) -> None:
    with Node("camera-stub", settings, liveliness=False, handle_signals=False, wait_s=10) as n:
        pub = n.publisher(n.keys.camera_image, Image, reliable=False)
        seq = 0
        while not stop.wait(0.05):
            pub.put(_image(frame, seq))
            seq += 1


def _run_tags(settings: BusSettings, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    env = {"IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
    import os

    return subprocess.run(ibvs_cmd("tags", *args), capture_output=True, text=True, cwd=REPO,
                          env={**os.environ, **env}, timeout=timeout)


@pytest.mark.parametrize(("args", "found"), [((), True), (("--no-faint",), False)], ids=["faint", "no-faint"])
def test_a_faint_tag_is_found_unless_no_faint(spawn, node: Node, args: tuple[str, ...], found: bool) -> None:
    """A tag of 26 gray levels in a frame of full contrast: the service's second search finds it,
    ``--no-faint`` does not search again (and logs the count at the end)."""
    rng = np.random.default_rng(11)
    one_search = Detector(faint=False)
    scene = next(sc for sc in (low_contrast_scene(rng, 0.10, 100.0, faint=True) for _ in range(20))
                 if not one_search.detect(sc.image))  # one that the first search misses
    tags = node.subscriber(node.keys.tags, TagDetections, depth=64)
    frames = node.publisher(node.keys.camera_image, Image, reliable=True)
    proc = _start_detector(spawn, node, "--no-track", *args)
    msg = None
    for seq in range(100):  # until the detector's subscriber is up
        frames.put(_image(scene.image, seq))
        msg = tags.recv(timeout=0.2)
        if msg is not None:
            break
    assert msg is not None, spawn.log_of(proc)
    assert [d.id for d in msg.detections] == ([scene.tags[0].id] if found else [])
    diag = node.call(node.keys.diag("detector"), DiagnosticsRequest(), Diagnostics, timeout=10)
    c = diag.counters
    assert c["frames_processed"] >= 1 and c["frames_dim"] == 0 and c["frames_noisy"] == 0, c
    assert (c["frames_faint"] >= 1) == found and c["frames_bad"] == 0 and c["frames_failed"] == 0, c
    # ready: the heap settled (bus.settle_heap), so a full collection skips what start-up made
    assert c["gc_frozen_objects"] > 10_000 and c["gc_full_collections"] >= 1, c
    spawn.stop_all()
    counts = re.findall(r"stopping: processed \d+ frames \(dim 0, noisy 0, faint (\d+)\)", spawn.log_of(proc))
    assert counts and (int(counts[-1]) > 0) == found, spawn.log_of(proc)


def test_ibvs_tags_json_table_and_snapshot(spawn, node: Node, settings: BusSettings, tag_frame: np.ndarray,
                                           tmp_path: Path) -> None:
    _start_detector(spawn, node)
    stop = threading.Event()
    cam = threading.Thread(target=_publish_loop, args=(settings, tag_frame, stop), daemon=True)
    cam.start()
    try:
        snap = tmp_path / "snap.png"
        res = _run_tags(settings, "--json", "--snapshot", str(snap), "--timeout", "15")
        assert res.returncode == 0, res.stderr
        out = TagDetections.model_validate_json(res.stdout)  # --json prints the wire model
        assert [d.id for d in out.detections] == [8, 13]
        t8 = out.detections[0]
        assert (t8.center.u, t8.center.v) == pytest.approx((200.0, 220.0), abs=1.0)
        assert tag_size_px(t8) == pytest.approx(110.0, rel=0.05)
        assert np.degrees(tag_yaw(t8)) == pytest.approx(np.degrees(0.3), abs=1.0)
        assert len(t8.corners) == 4
        img = cv2.imread(str(snap), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (480, 640, 3)
        b, g, r = (img[..., i].astype(int) for i in range(3))
        assert ((g > 150) & (r < 80) & (b < 80)).sum() > 200  # green outlines were drawn
        assert ((r > 200) & (g < 80)).sum() > 20  # red top edges

        res = _run_tags(settings, "--timeout", "15")
        assert res.returncode == 0, res.stderr
        lines = res.stdout.splitlines()
        assert "2 tag(s)" in lines[0]
        assert [ln.split()[0] for ln in lines[2:4]] == ["8", "13"]
    finally:
        stop.set()
        cam.join(10)


def test_ibvs_tags_without_a_detector_fails_cleanly(settings: BusSettings) -> None:
    res = _run_tags(settings, "--timeout", "1")
    assert res.returncode == 7  # like every command that cannot reach the stack
    assert "no tags message" in res.stderr and "ibvs up" in res.stderr
