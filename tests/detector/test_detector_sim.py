"""The detector on the simulator's MuJoCo frames: corners against the exact pinhole projection of
the tags' world corners (services/sim), so the sim, the detector and the controller agree on the
corner order and the pixel convention."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.detector.detect import Detector, corners_array, tag_yaw

cv2.setNumThreads(1)


@pytest.fixture(scope="module")
def sim():
    try:
        from services.sim.simulator import Simulator

        s = Simulator()
        s.render()
    except Exception as exc:  # no EGL/OSMesa here, or the sim is not built
        pytest.skip(f"simulator unavailable: {exc!r}")
    yield s
    s.close()


POSES = [(0.0, 0.0, 1.0, 0.0), (0.2, -0.1, 1.5, 0.7), (-0.3, 0.2, 2.0, -2.5), (0.1, 0.1, 0.8, 3.0)]


@pytest.mark.parametrize("pose", POSES)
def test_sim_frames_corners_match_the_projection(sim, pose) -> None:
    sim.reset(*pose)
    img = sim.render()
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    p, R = sim.body_pose()
    found = Detector().detect(img)
    assert found, "no tag seen"
    for d in found:
        truth = sim.cam.project(np.array(sim.world.tag(d.id).corners_world()), R, p)
        err = np.linalg.norm(corners_array(d) - truth, axis=1)
        assert err.max() < 0.5, (d.id, err)  # measured: 0.04 px median, 0.17 max
        t = truth[1] - truth[0]
        dyaw = (tag_yaw(d) - math.atan2(t[1], t[0]) + math.pi) % (2 * math.pi) - math.pi
        assert abs(dyaw) < math.radians(0.5)
