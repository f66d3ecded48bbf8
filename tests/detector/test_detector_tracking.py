"""The detector service's window search (services/detector/tracking.py) on a simulated flight:
every tag it reports has exactly the full-frame search's corners, and the window is used."""

from __future__ import annotations

import math
import os
import threading
import time

import cv2
import numpy as np
import pytest
from ibvs_testing import simulator_or_skip

from schemas import Header, Twist, Vector3
from services.detector.detect import Detector, corners_array
from services.detector.tracking import REFRESH_NICE, TagTracker

cv2.setNumThreads(1)


@pytest.fixture(scope="module")
def flight():
    """Frames of two scripted episodes (translation, climb/descent, yaw): tags move, turn, grow,
    tag 18 comes into and out of view."""
    sim = simulator_or_skip()  # skips only without OpenGL (fails under CI)
    frames = []
    try:
        for start, (vx, vy, vz, wz) in [((-0.9, -0.5, 2.0, math.radians(18)), (0.25, 0.15, -0.2, 0.4)),
                                        ((0.3, 0.1, 1.2, 0.5), (0.3, 0.2, 0.0, -0.8))]:
            sim.reset(*start)
            fr = sim.frame()
            frames.append((fr.image.header, fr.pixels))
            for k in range(90):
                cmd = Twist(header=Header(stamp=sim.time, seq=k), linear=Vector3(x=vx, y=vy, z=vz),
                            angular=Vector3(z=wz))
                fr = sim.step_to_next_frame(cmd)
                frames.append((fr.image.header, fr.pixels))
    finally:
        sim.close()
    return frames


def test_tracked_tags_have_the_full_frame_corners(flight) -> None:
    full, tracker = Detector(), TagTracker(Detector())
    missed = 0
    for header, img in flight:
        want = {d.id: corners_array(d) for d in full.detect(img)}
        got = {d.id: corners_array(d) for d in tracker.detect(header, img)}
        assert set(got) <= set(want), header.seq
        for i, c in got.items():
            assert np.array_equal(c, want[i]), (header.seq, i)
        missed += len(set(want) - set(got))
    assert tracker.stats.window > 0.4 * len(flight)  # refresh 2: every other frame in a window
    assert tracker.stats.full >= 2 * 2  # each episode: the first frame and the next (new stamp step)
    assert missed <= 2 * tracker.refresh  # a tag coming into view waits at most one refresh


def test_same_frames_same_output(flight) -> None:
    """A pure function of the frames since the last discontinuity: the second episode gives the
    same detections after the first one as in a fresh tracker."""
    second = flight[91:]
    a = TagTracker(Detector())
    for header, img in flight[:91]:
        a.detect(header, img)
    outs_a = [a.detect(h, img) for h, img in second]
    b = TagTracker(Detector())
    outs_b = [b.detect(h, img) for h, img in second]
    assert outs_a == outs_b


def test_discontinuity_searches_the_whole_frame(flight) -> None:
    tracker = TagTracker(Detector())
    for header, img in flight[:5]:
        tracker.detect(header, img)
    full = tracker.stats.full
    h, img = flight[5]
    tracker.detect(h.model_copy(update={"seq": h.seq + 7}), img)  # frames skipped
    assert tracker.stats.full == full + 1


def test_roi_search_finds_the_same_quads(flight) -> None:
    det = Detector()
    _, img = flight[0]
    dets = det.detect(img)
    assert dets
    c = corners_array(dets[0])
    x0, y0 = np.floor(c.min(axis=0)).astype(int) - 20
    x1, y1 = np.ceil(c.max(axis=0)).astype(int) + 20
    inside = det.detect(img, (int(x0), int(y0), int(x1), int(y1)))
    assert [d.id for d in inside] == [dets[0].id]
    assert np.array_equal(corners_array(inside[0]), c)
    assert det.detect(img, (0, 0, 8, 8)) == []


def test_a_size_change_is_a_discontinuity(flight) -> None:
    tracker = TagTracker(Detector())
    for header, img in flight[:4]:
        tracker.detect(header, img)
    full = tracker.stats.full
    h, img = flight[4]
    tracker.detect(h, np.ascontiguousarray(img[: img.shape[0] // 2 * 2 : 2, ::2]))  # next seq, half size
    assert tracker.stats.full == full + 1


def test_a_tag_cut_by_the_window_side_is_searched_whole_again() -> None:
    """A turned tag that moved farther than the margin between two continuous frames: the window
    still finds it, with a corner on its side, off from the full frame's (0.03 px here; 6 px in a
    sweep's flight, when a reset did not show in the stamps). The tracker distrusts it and reports
    the full frame's corners."""
    from services.detector.synthetic import render
    from services.detector.tracking import at_window_side

    bg = np.full((480, 640), 140.0)
    tag = dict(id=3, size_px=60.0, yaw=0.5)
    a = render(np.random.default_rng(5), [dict(tag, center=(320.0, 200.0))], noise=0.0, bg=bg).image
    b = render(np.random.default_rng(5), [dict(tag, center=(320.0, 244.0))], noise=0.0, bg=bg).image
    tracker, full = TagTracker(Detector()), Detector()
    tracker.detect(Header(stamp=0.0, seq=0), a)
    tracker.detect(Header(stamp=1 / 30, seq=1), a)
    roi = tracker.window(640, 480)
    cut = full.detect(b, roi)
    want = full.detect(b)
    assert [d.id for d in cut] == [3] and at_window_side(cut, roi, 640, 480)
    assert not np.array_equal(corners_array(cut[0]), corners_array(want[0]))  # what the guard is for
    got = tracker.detect(Header(stamp=2 / 30, seq=2), b)
    assert tracker.stats.edge == 1 and tracker.stats.window == 0
    assert [corners_array(d).tolist() for d in got] == [corners_array(d).tolist() for d in want]


def _tag_7_appears() -> tuple[np.ndarray, np.ndarray]:
    """Two 640x480 frames: tag 3 alone, then tag 3 and tag 7 far from it (outside its window)."""
    from services.detector.synthetic import render

    rng = np.random.default_rng(5)
    bg = np.full((480, 640), 140.0)
    one = [dict(id=3, center=(120.0, 120.0), size_px=60.0)]
    two = one + [dict(id=7, center=(520.0, 380.0), size_px=60.0)]
    return render(rng, one, noise=0.0, bg=bg).image, render(rng, two, noise=0.0, bg=bg).image


def test_a_new_tag_outside_the_window_shows_up_within_2_frames() -> None:
    """Tag 3 stays in view; tag 7 appears far from it at frame k: it must be reported at frame
    k or k + 1, whatever k is."""
    a, b = _tag_7_appears()
    for k in range(2, 6):
        tracker = TagTracker(Detector())
        seen = None
        for i in range(k + 3):
            hdr = Header(stamp=i / 30.0, seq=i)
            ids = {d.id for d in tracker.detect(hdr, b if i >= k else a)}
            if 7 in ids and seen is None:
                seen = i
        assert seen is not None and seen - k <= 1, (k, seen)


def test_deferred_refresh_reports_the_same_corners_and_searches_off_the_frames_path(flight) -> None:
    """The service's mode (defer_refresh): every frame is searched in the window when it can be;
    the whole-frame refresh follows after the frame's tags went out; every tag reported has the
    full-frame search's corners, and the same frames give the same output whether or not the
    caller ran the refresh itself."""
    det = Detector()
    deferred = TagTracker(Detector(), defer_refresh=True)
    lazy = TagTracker(Detector(), defer_refresh=True)  # never calls finish_refresh: detect() does it
    plain = TagTracker(Detector())
    late = 0
    for header, img in flight:
        want = {d.id: corners_array(d) for d in det.detect(img)}
        got = deferred.detect(header, img)
        assert [(d.id, corners_array(d).tolist()) for d in got] == \
            [(d.id, corners_array(d).tolist()) for d in lazy.detect(header, img)]
        for d in got:
            assert np.array_equal(corners_array(d), want[d.id]), header.seq
        late += len(set(want) - {d.id for d in got})
        deferred.finish_refresh()
        plain.detect(header, img)
    assert deferred.stats.deferred > 0.3 * len(flight)  # refresh 2: every other frame, after the tags
    assert deferred.stats.window > plain.stats.window  # the refresh frames were windowed too
    assert late <= 2 * (deferred.refresh + 1)  # a tag coming into view: one frame later at most


def test_deferred_refresh_finds_a_new_tag_within_3_frames() -> None:
    """As the test above for the service's mode: tag 7 appears at frame k, reported by k + 2."""
    a, b = _tag_7_appears()
    for k in range(2, 6):
        tracker = TagTracker(Detector(), defer_refresh=True)
        seen = None
        for i in range(k + 4):
            ids = {d.id for d in tracker.detect(Header(stamp=i / 30.0, seq=i), b if i >= k else a)}
            tracker.finish_refresh()
            if 7 in ids and seen is None:
                seen = i
        assert seen is not None and seen - k <= 2, (k, seen)


def _background(**kw: object) -> TagTracker:
    return TagTracker(Detector(), defer_refresh=True, background=True, **kw)  # type: ignore[arg-type]


def test_background_refresh_reports_the_full_frame_corners_from_a_low_priority_thread(flight) -> None:
    """The lockstep service's mode (background): the tags are those of the refresh run in line,
    with the full-frame search's corners; its searches ran on the refresh thread at nice 19, with
    a detector of their own."""
    det, inline, background = Detector(), TagTracker(Detector(), defer_refresh=True), _background()
    assert background._locator is not background.detector
    seen: list[tuple[str, int]] = []
    locate = background._locator.locate

    def noted(image: np.ndarray) -> list:
        nice = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
        seen.append((threading.current_thread().name, nice))
        return locate(image)

    background._locator.locate = noted  # type: ignore[method-assign]
    late = 0
    try:
        for header, img in flight:
            want = {d.id: corners_array(d) for d in det.detect(img)}
            a = {d.id: corners_array(d) for d in inline.detect(header, img)}
            b = {d.id: corners_array(d) for d in background.detect(header, img)}
            for i, c in b.items():
                assert np.array_equal(c, want[i]), header.seq
                assert i not in a or np.array_equal(c, a[i])
            late += len(set(want) - set(b))
            inline.finish_refresh()
            background.finish_refresh()
    finally:
        background.close()
    assert background.stats.deferred > 0.3 * len(flight)
    assert len(seen) == background.stats.deferred
    assert {name.startswith("refresh") for name, _ in seen} == {True}
    assert {nice for _, nice in seen} == {REFRESH_NICE}
    assert late <= 2 * (background.refresh + 2)  # a tag coming into view: two frames later at most


def test_background_refresh_gives_the_same_tags_however_long_its_search_takes(flight) -> None:
    """Deterministic: frame k + 2 always waits for frame k's search, so a slow search changes
    nothing (lockstep flights stay bit for bit)."""
    fast, slow = _background(), _background()
    locate = slow._locator.locate

    def late(image: np.ndarray) -> list:
        time.sleep(0.02)  # longer than a frame's own search
        return locate(image)

    slow._locator.locate = late  # type: ignore[method-assign]
    try:
        for header, img in flight[:60]:
            a, b = fast.detect(header, img), slow.detect(header, img)
            assert [(d.id, corners_array(d).tolist()) for d in a] == \
                [(d.id, corners_array(d).tolist()) for d in b], header.seq
            fast.finish_refresh()
            slow.finish_refresh()
    finally:
        fast.close()
        slow.close()
    assert fast.stats == slow.stats


def test_background_refresh_finds_a_new_tag_within_4_frames() -> None:
    """As test_deferred_refresh_finds_a_new_tag_within_3_frames, one frame later: tag 7 appears
    at frame k, reported by k + 3."""
    a, b = _tag_7_appears()
    for k in range(2, 6):
        tracker = _background()
        seen = None
        try:
            for i in range(k + 5):
                ids = {d.id for d in tracker.detect(Header(stamp=i / 30.0, seq=i), b if i >= k else a)}
                tracker.finish_refresh()
                if 7 in ids and seen is None:
                    seen = i
        finally:
            tracker.close()
        assert seen is not None and seen - k <= 3, (k, seen)


def test_a_failed_background_refresh_is_counted_and_the_next_frame_searched_whole(flight) -> None:
    tracker = _background()

    def broken(image: np.ndarray) -> list:
        raise RuntimeError("a detector bug")

    tracker._locator.locate = broken  # type: ignore[method-assign]
    try:
        k = 0
        while tracker.stats.deferred == 0:  # up to the first refresh handed to the thread
            tracker.detect(*flight[k])
            tracker.finish_refresh()
            k += 1
        tracker.detect(*flight[k])  # the next frame does not wait for it
        full = tracker.stats.full
        got = tracker.detect(*flight[k + 1])  # this one does: it failed, so the frame is searched whole
    finally:
        tracker.close()
    assert tracker.stats.refresh_failed == 1
    assert tracker.stats.full == full + 1
    assert [d.id for d in got] == [d.id for d in Detector().detect(flight[k + 1][1])]


def test_background_needs_a_deferred_refresh() -> None:
    with pytest.raises(ValueError, match="deferred"):
        TagTracker(Detector(), background=True)
