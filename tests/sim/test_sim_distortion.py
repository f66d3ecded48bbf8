"""The sim's distorted camera (``ibvs sim --distortion``): a wider pinhole render remapped through
the lens. The detected corners are checked against the lens' projection of the tags' known world
corners (``SimCamera.project`` = pinhole + ``Lens.distort``, itself checked against
cv2.projectPoints in tests/common/test_lens.py)."""

from __future__ import annotations

import subprocess

import cv2
import numpy as np
import pytest

from services.detector.detect import Detector, corners_array
from tests.ibvs_testing import ibvs_cmd

cv2.setNumThreads(1)
LENS = (-0.3, 0.09, 0.0, 0.0, 0.0)  # plumb_bob, a wide-angle barrel lens
POSES = [(0.0, 0.0, 1.0, 0.0), (0.2, -0.1, 1.5, 0.7), (-0.3, 0.2, 2.0, -2.5), (0.1, 0.1, 0.8, 3.0),
         (0.5, 0.3, 1.0, 0.4)]


@pytest.fixture(scope="module")
def sim():
    try:
        from services.sim.camera import CameraConfig
        from services.sim.simulator import Simulator

        s = Simulator(camera=CameraConfig(distortion=LENS))
        s.render()
    except Exception as exc:  # no EGL/OSMesa here
        pytest.skip(f"simulator unavailable: {exc!r}")
    yield s
    s.close()


def test_the_published_camera_carries_the_lens_and_the_image_has_no_border(sim) -> None:
    info = sim.camera_info()
    assert (info.distortion_model, info.distortion) == ("plumb_bob", list(LENS))
    assert (info.width, info.height) == (640, 480) and info.cx == 319.5 and info.cy == 239.5
    assert abs(info.fx - 268.5119) < 1e-3  # the lens' focal length: --fov 100 deg as a pinhole
    rw, rh = sim.camera.render_size
    assert (rw, rh) == (820, 644)  # wider by what the lens' border undistorts to (+2 px), centred
    assert sim._renderer.lens_maps.outside == 0  # every distorted pixel sees the render: no black border
    sim.reset(0.0, 0.0, 1.0, 0.0)
    img = sim.render()
    assert img.shape == (480, 640) and img.dtype == np.uint8
    assert img[0].min() > 20 and img[-1].min() > 20 and img[:, 0].min() > 20 and img[:, -1].min() > 20


def test_detected_corners_match_the_lens_projection_of_the_tags(sim) -> None:
    """With the lens the detector fits the tag sides in the undistorted image: within 0.3 px of the
    projected truth (measured 0.10 max, 0.05 at yaw 0: pixel locking, as on the pinhole camera).
    Fitting straight lines to the curved sides instead is measurably worse (0.60 px max)."""
    err = {}
    for name, lens in (("lens", sim.cam.lens), ("raw", None)):
        det = Detector()
        det.set_lens(lens)
        worst = 0.0
        for x, y, z, yaw in POSES:
            sim.reset(x, y, z, yaw)
            img = sim.render()
            p, R = sim.body_pose()
            found = det.detect(img)
            assert found, (name, x, y, z, yaw)
            for d in found:
                truth = sim.cam.project(np.array(sim.world.tag(d.id).corners_world()), R, p)
                worst = max(worst, float(np.linalg.norm(corners_array(d) - truth, axis=1).max()))
        err[name] = worst
    assert err["lens"] < 0.3, err
    assert err["raw"] > 2.0 * err["lens"], err


def test_a_lens_that_folds_over_is_refused_before_anything_is_built() -> None:
    from services.sim.camera import CameraConfig

    with pytest.raises(ValueError, match="not invertible"):
        CameraConfig(distortion=(-0.3, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="takes 4 or 5"):
        CameraConfig(distortion=(-0.3, 0.0, 0.0))


def test_ibvs_sim_distortion_flag_errors_are_clear() -> None:
    r = subprocess.run(ibvs_cmd("sim", "--distortion", "barrel:-0.3"), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "unknown model 'barrel'" in r.stderr, r.stderr
