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
            "tags": CameraConfig()}  # the default camera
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

    cam = CameraConfig(supersample=2, supersample_tags=True)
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
