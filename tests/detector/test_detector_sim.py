"""The detector on the simulator's MuJoCo frames: corners against the exact pinhole projection of
the tags' world corners (services/sim), so the sim, the detector and the controller agree on the
corner order and the pixel convention."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from ibvs_testing import simulator_or_skip

from services.detector.detect import Detector, corners_array, tag_yaw
from services.detector.synthetic import radial_bias

cv2.setNumThreads(1)


@pytest.fixture(scope="module")
def sim():
    s = simulator_or_skip()  # skips only without OpenGL (fails under CI)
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


def test_no_corner_bias_on_rendered_frames_at_any_depth(sim) -> None:
    """Issue 16: the tag neither grows nor shrinks in the detector's eyes, 0.5 to 2.5 m, axis-aligned
    (pixel locking) and turned (blur reaching the margin); measured max |cell| 0.014 px (the former
    squared-gradient centroid: -0.13 px at 2.5 m, +0.03 at 0.5 m)."""
    from services.sim.world import TAG_TOP_Z

    det = Detector()
    cells = []
    for z in (0.5, 1.5, 2.5):
        for yaw in (0.0, 30.0, 90.0):
            b = []
            for dx, dy in ((0.0, 0.0), (0.013, -0.007), (-0.021, 0.017)):
                sim.reset(dx, dy, TAG_TOP_Z + z - sim.camera.mount_z, math.radians(yaw))
                img = sim.render()
                p, R = sim.body_pose()
                (d,) = [d for d in det.detect(img) if d.id == 0]
                truth = sim.cam.project(np.array(sim.world.tag(0).corners_world()), R, p)
                b.append(radial_bias(corners_array(d), truth))
            cells.append(float(np.mean(b)))
    assert max(abs(c) for c in cells) < 0.03, cells
    assert abs(float(np.mean(cells))) < 0.02, cells


def test_noisy_rendered_frames_are_searched_blurred_and_detected(sim) -> None:
    """Camera noise sigma 0.1 (the sim's disturbed set): quads found on the blurred copy."""
    from services.sim.disturbances import add_noise

    det = Detector()
    rng = np.random.default_rng(3)
    sim.reset(0.0, 0.0, 1.5, 0.4)
    img = add_noise(sim.render(), 0.1, rng)
    p, R = sim.body_pose()
    (d,) = [d for d in det.detect(img) if d.id == 0]
    assert det._backend.denoised == 1
    truth = sim.cam.project(np.array(sim.world.tag(0).corners_world()), R, p)
    assert np.linalg.norm(corners_array(d) - truth, axis=1).max() < 1.0
