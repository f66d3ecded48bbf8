"""The simulator's gray renderer gives mujoco.Renderer's image (RGB read back, RGB-to-gray)
bit for bit."""

from __future__ import annotations

import math

import cv2
import mujoco
import numpy as np
import pytest
from ibvs_testing import simulator_or_skip


@pytest.mark.parametrize("pose", [(-0.9, -0.5, 2.0, 18.0), (0.2, -0.1, 0.6, 170.0)])
def test_gray_renderer_matches_mujoco_renderer(pose) -> None:
    """The point-sampled camera's pixels are mujoco.Renderer's (the pixel-area camera is that
    camera's points, averaged: the tests below)."""
    from services.sim.camera import CameraConfig

    sim = simulator_or_skip(camera=CameraConfig(supersample=1))  # skips only without OpenGL (fails under CI)
    try:
        x, y, z, yaw = pose
        sim.reset(x, y, z, math.radians(yaw))
        got = sim.render()
        ref = mujoco.Renderer(sim.model, sim.camera.height, sim.camera.width)
        try:
            ref.update_scene(sim.data, camera=sim._cam_id, scene_option=sim._scene_opt)
            want = cv2.cvtColor(ref.render(), cv2.COLOR_RGB2GRAY)
        finally:
            ref.close()
        assert got.shape == (sim.camera.height, sim.camera.width) and got.dtype == np.uint8
        assert np.array_equal(got, want)
        assert got.min() < 60 and got.max() > 180  # a tag in view, not a blank buffer
    finally:
        sim.close()


def test_supersampled_camera_integrates_pixels_and_unlocks_axis_aligned_edges() -> None:
    """--supersample 2: the same picture geometry (size, intrinsics) from 2x2 points per pixel.
    A point-sampled edge of an axis-aligned tag locks to the pixel grid (the corner error swings
    with the sub-pixel position); pixel-area integration takes that away."""
    from services.detector.detect import Detector, corners_array
    from services.detector.synthetic import radial_bias
    from services.sim.camera import CameraConfig
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z

    with pytest.raises(ValueError, match="supersample"):
        CameraConfig(supersample=5)
    det = Detector()
    worst: dict[int, float] = {}
    infos = {}
    for s in (1, 2):
        with Simulator(camera=CameraConfig(supersample=s)) as sim:
            infos[s] = sim.cam.camera_info()
            corners_w = np.array(sim.world.tag(0).corners_world())
            errs = []
            for k in range(8):  # quarter-pixel steps of the tag in the picture, yaw 0
                dx = k * 0.25 / sim.cam.fx * 1.5 + 0.0003 * k
                sim.reset(dx, 0.6 * dx, TAG_TOP_Z + 1.5 - sim.camera.mount_z, 0.0)
                img = sim.render()
                assert img.shape == (480, 640) and img.dtype == np.uint8
                p, r = sim.body_pose()
                truth = sim.cam.project(corners_w, r, p)
                d0 = [d for d in det.detect(img) if d.id == 0]
                assert d0, f"supersample {s}: tag 0 not found at step {k}"
                errs.append(radial_bias(corners_array(d0[0]), truth))
            worst[s] = max(abs(e) for e in errs)
    assert infos[1] == infos[2]  # what the controller is told does not change
    assert worst[2] <= 0.025, worst
    assert worst[2] < 0.5 * worst[1], worst  # measured: 0.059 px point-sampled, 0.017 px at 2


def test_only_a_missing_opengl_skips() -> None:
    """The fixtures' skip rule: no EGL/OSMesa or an unusable MUJOCO_GL skips; a simulator bug fails."""
    from ibvs_testing import gl_missing

    assert gl_missing(RuntimeError("no OpenGL backend: set MUJOCO_GL=egl or osmesa"))
    assert gl_missing(RuntimeError("invalid value for environment variable MUJOCO_GL: bogus"))
    assert gl_missing(ImportError("Unable to load EGL library"))
    assert not gl_missing(ValueError("image 2000x2000 exceeds the model's offscreen buffer 640x480"))
    assert not gl_missing(KeyError("camera"))
    assert not gl_missing(RuntimeError("world: tag 3 overlaps tag 4"))


def test_tag_windows_supersampled_like_the_whole_frame() -> None:
    """supersample_tags: the tags' windows hold the pixels of the whole-frame 2x render (the corners
    the detector finds there agree), everything outside them is the point-sampled frame's."""
    from services.detector.detect import Detector, corners_array
    from services.sim.camera import CameraConfig
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z

    with pytest.raises(ValueError, match="pinhole"):
        CameraConfig(supersample=2, supersample_tags=True, distortion=(-0.2, 0.05, 0.0, 0.0))
    det = Detector()
    cams = {"ss1": CameraConfig(supersample=1), "ss2": CameraConfig(supersample=2, supersample_tags=False),
            "tags": CameraConfig(draw_tags=False)}  # GL's windows (the default camera draws them)
    sims = {k: Simulator(camera=c) for k, c in cams.items()}
    try:
        for z, yaw, dx in ((0.6, 0.3, 0.02), (1.5, 1.2, 0.25)):
            img = {}
            for k, sim in sims.items():
                sim.reset(dx, -0.5 * dx, TAG_TOP_Z + z - sim.camera.mount_z, yaw)
                img[k] = sim.render()
            windows = sims["tags"]._tag_windows([])
            assert windows
            inside = np.zeros(img["ss1"].shape, bool)
            for x0, y0, x1, y1 in windows:
                inside[max(0, y0):y1, max(0, x0):x1] = True
            assert np.array_equal(img["tags"][~inside], img["ss1"][~inside])
            diff = np.abs(img["tags"].astype(int) - img["ss2"].astype(int))[inside]
            assert (diff > 1).mean() < 1e-3  # measured: a few pixels on the tag box's sides
            assert not np.array_equal(img["tags"][inside], img["ss1"][inside])  # really supersampled
            got = {k: {d.id: corners_array(d) for d in det.detect(img[k])} for k in ("ss2", "tags")}
            assert 0 in got["tags"] and got["tags"].keys() == got["ss2"].keys()
            for i, c in got["tags"].items():
                assert np.abs(c - got["ss2"][i]).max() < 0.01, (z, yaw, i)
    finally:
        for sim in sims.values():
            sim.close()


def test_ground_only_frames_skip_the_point_sampled_pass_with_the_same_pixels() -> None:
    """supersample_tags: when the whole view is ground and tags, the point-sampled pass is not
    rendered (the ground's one gray level instead): the same pixels as with the pass, bit for bit;
    a view reaching the horizon, or a tag's sliver at the border, renders the pass."""
    import mujoco as mj

    from services.sim.camera import CameraConfig
    from services.sim.disturbances import Disturbances, TagHide
    from services.sim.render import _one_level_outside
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z

    cam = CameraConfig(supersample=2, supersample_tags=True, draw_tags=False)
    fast, full = Simulator(camera=cam), Simulator(camera=cam, skip_ground_pass=False)
    try:
        seen_ground = 0
        # (z, yaw, dx, roll, pitch): straight down at several depths, tilted, the horizon in view
        for z, yaw, dx, roll, pitch in ((1.0, 0.3, 0.0, 0.0, 0.0), (0.4, 1.0, 0.05, 0.1, -0.2),
                                        (2.5, 2.0, 0.6, -0.3, 0.25), (1.0, 0.0, 0.1, 0.75, 0.0),
                                        (3.0, 0.5, 1.0, 0.0, 0.7), (0.06, 0.0, 0.0, 0.0, 0.0)):
            q = np.zeros(4)
            mj.mju_euler2Quat(q, np.array([roll, pitch, yaw]), "xyz")
            imgs = []
            for sim in (fast, full):
                sim.reset(dx, -dx, TAG_TOP_Z + z, yaw)
                sim.data.qpos[3:7] = q
                imgs.append(sim.render())
            on_ground = fast._view_on_ground()
            seen_ground += on_ground
            assert np.array_equal(imgs[0], imgs[1]), (z, yaw, roll, pitch)
        assert fast._renderer.skipped_passes == seen_ground - 1  # the first one learnt the level
        assert 2 <= seen_ground <= 5  # the 0.75 rad roll sees the horizon
        assert full._renderer.skipped_passes == 0
    finally:
        fast.close()
        full.close()
    # a hidden tag (drawn transparent) is ground in both
    hide = Disturbances(hide=(TagHide(0, 0.0, 100.0),))
    fast, full = (Simulator(camera=cam, disturbances=hide, skip_ground_pass=skip) for skip in (True, False))
    try:
        for z in (1.0, 2.0):
            imgs = []
            for sim in (fast, full):
                sim.reset(0.1, 0.0, TAG_TOP_Z + z, 0.2)
                imgs.append(sim.render())
            assert np.array_equal(imgs[0], imgs[1])
        assert fast.hidden_tags() == [0] and fast._renderer.skipped_passes == 1
    finally:
        fast.close()
        full.close()
    img = np.full((6, 8), 115, np.uint8)
    img[1:3, 1:4] = 0
    assert _one_level_outside(img, [(1, 1, 4, 3)]) == 115
    img[5, 7] = 116  # a ground that is not one level: never skipped
    assert _one_level_outside(img, [(1, 1, 4, 3)]) is None


def _corner_errors(sim, det, tag_ids) -> dict[int, float]:
    """The largest corner error (px) of each tag the detector finds, against the true projection."""
    from services.detector.detect import corners_array

    img = sim.render()
    p, r = sim.body_pose()
    out = {}
    for d in det.detect(img):
        if d.id in tag_ids:
            truth = sim.cam.project(np.array(sim.world.tag(d.id).corners_world()), r, p)
            out[d.id] = float(np.linalg.norm(corners_array(d) - truth, axis=1).max())
    return out


@pytest.mark.parametrize("light,ground", [((0.4, 0.6), (0.45, 0.45, 0.45)), ((0.3, 0.5), (0.6, 0.5, 0.4)),
                                          ((0.2, 0.3), (0.9, 0.9, 0.9))])
def test_drawn_tags_have_gl_levels_and_pixels(light, ground) -> None:
    """draw_tags: a ground-and-tags view is drawn without GL (services/sim/tag_drawing.py) in the
    gray levels GL's lighting gives (measured on GL's point-sampled frame: the ground, the print's
    white and black), the same pixels outside the tags' windows, and within a few levels of GL's
    2x2-point windows inside them except on the edges."""
    from services.sim.camera import CameraConfig
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z, GroundSpec, LightSpec, World, load_world

    world = World(tags=load_world().tags, light=LightSpec(ambient=light[0], diffuse=light[1]),
                  ground=GroundSpec(rgb=ground))
    imgs, windows, drawn = {}, [], 0
    for name, cam in (("point", CameraConfig(supersample=1)), ("gl", CameraConfig(draw_tags=False)),
                      ("drawn", CameraConfig())):
        with Simulator(world=world, camera=cam) as sim:  # one GL context at a time
            sim.reset(0.02, 0.01, TAG_TOP_Z + 0.6 - sim.camera.mount_z, 0.3)
            imgs[name] = sim.render()
            if name == "drawn":
                windows, drawn = sim._tag_windows([]), sim.stats.drawn_frames
    assert drawn == 1 and windows
    vals, counts = np.unique(imgs["point"], return_counts=True)
    top3 = set(vals[np.argsort(counts)[-3:]].tolist())  # ground, white and black
    assert set(np.unique(imgs["drawn"]).tolist()) >= top3
    inside = np.zeros(imgs["gl"].shape, bool)
    for x0, y0, x1, y1 in windows:
        inside[max(0, y0):y1, max(0, x0):x1] = True
    assert np.array_equal(imgs["drawn"][~inside], imgs["gl"][~inside])
    diff = np.abs(imgs["drawn"].astype(int) - imgs["gl"].astype(int))[inside]
    # the edges differ, each camera its own filter (measured: 0.7 levels on average, 3.6 % over 8)
    assert diff.mean() < 1.5 and (diff > 8).mean() < 0.06


def test_drawn_tags_corners_as_accurate_as_gl() -> None:
    """The detector's corners on drawn tags are within 0.03 px of the truth at yaw 0 and 45 deg and
    0.6-2 m (GL's 2x2 points: up to 0.037 px at yaw 45, bench/render.py --accuracy); neighbouring
    tags whose windows overlap are both drawn whole; a view that reaches the horizon is GL's."""
    import mujoco as mj

    from services.detector.detect import Detector
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z, TagSpec, World

    det = Detector()
    # tag 1's face 1 cm from tag 0's: their 4 px margins overlap at any height here
    world = World(tags=[TagSpec(id=0, size=0.2, x=0.0, y=0.0), TagSpec(id=1, size=0.2, x=0.26, y=0.0)])
    with Simulator(world=world) as sim:
        for z, yaw_deg in ((0.6, 0.0), (1.0, 45.0), (2.0, 17.0), (2.0, 45.0)):
            sim.reset(0.13, 0.004, TAG_TOP_Z + z - sim.camera.mount_z, math.radians(yaw_deg))
            errs = _corner_errors(sim, det, {0, 1})
            assert errs.keys() == {0, 1}, (z, yaw_deg)
            assert max(errs.values()) < 0.03, (z, yaw_deg, errs)
            win = sim._tag_windows([])
            (a0, b0, a1, b1), (c0, d0, c1, d1) = win
            assert a0 < c1 and c0 < a1 and b0 < d1 and d0 < b1  # the windows overlap
        assert sim.stats.drawn_frames == 4
        q = np.zeros(4)
        mj.mju_euler2Quat(q, np.array([0.75, 0.0, 0.0]), "xyz")  # rolled: the horizon in view
        sim.reset(0.0, 0.0, TAG_TOP_Z + 1.0, 0.0)
        sim.data.qpos[3:7] = q
        sim.render()
        assert not sim._view_on_ground() and sim.stats.drawn_frames == 4


def test_a_dropped_simulator_leaves_the_next_ones_frames_alone() -> None:
    """A Simulator dropped without close() frees its GL objects in its own context: before, they
    were freed by id in the context current at collection time (the newer renderer's), whose next
    frame then came out garbled."""
    from services.sim.camera import CameraConfig
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z

    def frame(sim: Simulator) -> np.ndarray:
        sim.reset(0.02, 0.01, TAG_TOP_Z + 0.6 - sim.camera.mount_z, 0.3)
        return sim.render()

    cam = CameraConfig(supersample=1)  # GL renders every frame
    sim = Simulator(camera=cam)
    first = frame(sim)
    for _ in range(2):
        sim = Simulator(camera=cam)  # the previous one is collected right here, after the new one's GL
        assert np.array_equal(frame(sim), first)
    sim.close()
