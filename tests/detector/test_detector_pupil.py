"""The optional pupil-apriltags backend gives our ids, corner order and pixel convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.detector.detect import Detector, corners_array, pupil_available, tag_yaw
from services.detector.synthetic import match, random_scene, render

pytestmark = pytest.mark.skipif(not pupil_available(), reason="pupil-apriltags not installed")


@pytest.fixture(scope="module")
def pupil() -> Detector:
    return Detector(backend="pupil")


def test_pupil_matches_the_truth_and_opencv(pupil: Detector) -> None:
    rng = np.random.default_rng(99)
    ocv = Detector()
    errs: list[float] = []
    for _ in range(15):
        scene = random_scene(rng, size_range=(60.0, 200.0))
        found = pupil.detect(scene.image)
        m, e, false = match(scene.tags, found)
        assert (m, false) == (len(scene.tags), 0)
        errs += e
        theirs = {d.id: corners_array(d) for d in ocv.detect(scene.image)}
        for d in found:
            assert np.abs(corners_array(d) - theirs[d.id]).max() < 0.5
    assert float(np.median(errs)) < 0.2


@pytest.mark.parametrize("yaw_deg", [0, 100, -170])
def test_pupil_corner_order_over_the_full_circle(pupil: Detector, yaw_deg: float) -> None:
    rng = np.random.default_rng(4)
    yaw = math.radians(yaw_deg)
    scene = render(rng, [dict(id=77, center=(320.0, 240.0), size_px=140.0, yaw=yaw)], noise=1.0)
    (d,) = pupil.detect(scene.image)
    assert np.abs(corners_array(d) - scene.tags[0].corners).max() < 0.3
    assert abs((tag_yaw(d) - yaw + math.pi) % (2 * math.pi) - math.pi) < math.radians(1.0)
    assert d.decision_margin > 0 and d.hamming == 0


def test_pupil_small_images_are_padded_not_crashed(pupil: Detector) -> None:
    # pupil overflows its heap on images under ~72x72 px after decimation: we pad them
    assert pupil.detect(np.full((40, 30), 200, np.uint8)) == []
    big = render(np.random.default_rng(1), [dict(id=3, center=(60.0, 60.0), size_px=70.0)],
                 width=120, height=120, noise=1.0)
    (d,) = pupil.detect(big.image)
    assert d.id == 3


def test_one_pupil_detector_per_process() -> None:
    a = Detector(backend="pupil")
    b = Detector(backend="pupil")
    assert a._backend._pupil is b._backend._pupil
