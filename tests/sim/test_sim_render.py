"""The simulator's gray renderer gives mujoco.Renderer's image (RGB read back, RGB-to-gray)
bit for bit."""

from __future__ import annotations

import math

import cv2
import mujoco
import numpy as np
import pytest


@pytest.mark.parametrize("pose", [(-0.9, -0.5, 2.0, 18.0), (0.2, -0.1, 0.6, 170.0)])
def test_gray_renderer_matches_mujoco_renderer(pose) -> None:
    try:
        from services.sim.simulator import Simulator

        sim = Simulator()
        sim.render()
    except Exception as exc:  # no EGL/OSMesa here
        pytest.skip(f"simulator unavailable: {exc!r}")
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
