"""Sources and the capture thread on real files (services/camera/source.py, capture.py), no bus."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from camera_testing import write_video
from ibvs_testing import shared_path

from services.camera.capture import Capture
from services.camera.source import FolderReader, Source, SourceError, classify, open_reader, to_mono8
from services.detector.detect import Detector


def drain(cap: Capture) -> list:
    """Every frame taken until the capture is done."""
    out = []
    while True:
        got = cap.take(0.5)
        if got is not None:
            out.append(got)
        elif cap.done:
            return out


def test_classify_sources(tmp_path) -> None:
    assert classify("0").kind == "device" and classify("0").target == 0
    assert classify("/dev/video9").kind == "device"
    assert classify("rtsp://127.0.0.1:8554/cam").kind == "stream"
    assert classify("http://127.0.0.1:8080/video.mjpg").live
    assert classify(str(tmp_path)).kind == "folder"
    with pytest.raises(SourceError, match="no such file"):
        classify(str(tmp_path / "missing.mp4"))


def test_to_mono8_is_the_luma_of_every_layout() -> None:
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 2] = 200  # red
    gray = to_mono8(bgr)
    assert gray.shape == (4, 6) and gray.dtype == np.uint8 and gray.flags.c_contiguous
    assert int(gray[0, 0]) == int(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)[0, 0])
    assert to_mono8(np.dstack([bgr, np.full((4, 6), 255, np.uint8)]))[0, 0] == gray[0, 0]
    assert to_mono8(np.full((2, 2), 0x8180, np.uint16))[0, 0] == 0x81
    with pytest.raises(ValueError):
        to_mono8(np.zeros((2, 2), np.float32))


def test_video_frames_are_the_rendered_ones(flight) -> None:
    """MJPG is lossy: the decoded frames stay within a few grey levels of the rendered ones."""
    r = open_reader(classify(str(flight["video"])))
    assert r.fps == pytest.approx(30.0)
    got = []
    while (f := r.read()) is not None:
        got.append(to_mono8(f))
    r.close()
    assert len(got) == len(flight["frames"])
    assert np.median(np.abs(got[5].astype(int) - flight["frames"][5])) <= 2


def test_folder_in_name_order_skipping_unreadable(tmp_path, flight) -> None:
    for i in (2, 0, 1):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), flight["frames"][i])
    (tmp_path / "f15.png").write_bytes(b"not a png")
    (tmp_path / "notes.txt").write_text("ignored")
    r = FolderReader(tmp_path)
    assert [p.name for p in r.paths] == ["f0.png", "f1.png", "f15.png", "f2.png"]
    frames = [r.read() for _ in range(4)]
    assert frames[3] is None and r.unreadable == 1
    assert np.array_equal(to_mono8(frames[2]), flight["frames"][2])
    (tmp_path / "empty").mkdir()
    with pytest.raises(SourceError, match="no images"):
        FolderReader(tmp_path / "empty")


def test_corrupt_file_is_an_error_not_a_retry(tmp_path) -> None:
    bad = tmp_path / "clip.mp4"
    bad.write_bytes(np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes())
    with pytest.raises(SourceError, match="no video stream"):
        open_reader(classify(str(bad)))


def test_file_ends_or_loops(flight) -> None:
    n = len(flight["frames"])
    cap = Capture(classify(str(flight["video"])), rate_hz=400.0).start()
    seqs = [f.seq for f in drain(cap)]
    cap.stop()
    assert cap.state == "ended" and cap.counters.frames_read == n
    assert cap.counters.frames_dropped == n - len(seqs)  # every frame either taken or counted
    cap = Capture(classify(str(flight["video"])), rate_hz=400.0, loop=True).start()
    while cap.counters.loops < 2 and cap.state != "failed":
        cap.take(0.5)
    cap.stop()
    assert cap.state == "streaming" and cap.counters.frames_read >= 2 * n


def test_a_slow_consumer_gets_the_newest_frame(flight) -> None:
    cap = Capture(classify(str(flight["folder"])), rate_hz=200.0).start()
    assert cap.wait_first(10.0)
    deadline = time.monotonic() + 20
    while cap.counters.frames_read < 5 and time.monotonic() < deadline:
        time.sleep(0.01)  # nobody takes: frames overwrite each other
    got = cap.take(1.0)
    cap.stop()
    assert got is not None and got.seq >= 4
    assert cap.counters.frames_dropped >= got.seq  # every older frame was dropped, and counted
    assert abs(got.stamp - time.monotonic()) < 5.0  # CLOCK_MONOTONIC


def test_wrong_size_fails_the_capture(flight) -> None:
    cap = Capture(classify(str(flight["video"])), rate_hz=100.0,
                  check=lambda w, h: None if (w, h) == (800, 600) else f"{w}x{h} is not 800x600").start()
    assert not cap.wait_first(10.0)
    cap.stop()
    assert cap.state == "failed" and cap.error == "640x480 is not 800x600"


def test_missing_device_retries_with_backoff() -> None:
    cap = Capture(classify("/dev/video9"), backoff_s=0.05, backoff_max_s=0.2).start()
    deadline = time.monotonic() + 10
    while cap.counters.open_failures < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    cap.stop()
    assert cap.counters.open_failures >= 3 and cap.counters.reopens >= 2 and cap.state == "opening"


def test_a_stream_that_drops_is_reopened(flight) -> None:
    """A live source whose reads start failing (here a video file opened as a stream: FFmpeg's
    reads fail at its end, as when a camera is unplugged) is lost after 3 failed reads, then
    reopened with backoff, and streams again."""
    src = Source("stream", str(flight["video"]), "test-stream")
    cap = Capture(src, backoff_s=0.05, backoff_max_s=0.1).start()
    states = set()
    deadline = time.monotonic() + 30
    while cap.counters.reopens < 2 and time.monotonic() < deadline:
        cap.take(0.05)
        states.add(cap.state)
    cap.stop()
    n = len(flight["frames"])
    assert cap.counters.reopens >= 2 and cap.counters.read_errors >= 2 * 3, cap.counters
    assert cap.counters.losses >= 2 and cap.counters.frames_read >= 2 * n and "streaming" in states


def test_real_photos_through_a_video_and_a_folder(tmp_path) -> None:
    """Real photographs (pupil-labs' tag rotated -70..70 deg, 1056x792) written into an mp4v video:
    the camera's frames still hold the tag for the detector in every one."""
    d = shared_path("realdata", "pupil-labs")
    names = [f"test_image_rotation_{a}.png" for a in (-40, -20, 0, 20, 40)]
    photos = [cv2.imread(str(d / n)) for n in names]
    video = write_video(tmp_path / "real.mp4", photos, fps=10.0, fourcc="mp4v")
    folder = tmp_path / "photos"
    folder.mkdir()
    for n in names:
        (folder / n).write_bytes((d / n).read_bytes())
    det = Detector()
    direct = [len(det.detect(cv2.cvtColor(p, cv2.COLOR_BGR2GRAY))) for p in photos]
    assert all(n >= 1 for n in direct)
    seen = {}
    for src in (video, folder):
        cap = Capture(classify(str(src)), rate_hz=100.0).start()
        seen[src.name] = {f.seq: len(det.detect(f.image)) for f in drain(cap)}
        cap.stop()
        assert seen[src.name] and all(n >= 1 for n in seen[src.name].values()), seen
    # the folder's frames are the photos' luma exactly: the same detections (sorted: -20, -40, 0, 20, 40)
    order = sorted(range(len(names)), key=lambda i: names[i])
    assert all(seen["photos"][k] == direct[order[k]] for k in seen["photos"]), (seen, direct)
