"""Lens models (services/common/lens.py) against OpenCV, CameraInfo's distortion validation, and
the controller camera's one place where raw corners become undistorted normalized points."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from schemas import CameraInfo, Header, Point2, Pose, decode, encode
from services.common.lens import Lens, parse_distortion
from services.controller.camera import ControllerCamera
from services.controller.features import desired_features

F = 268.5  # the sim's 640x480 / 100 deg focal length, px
LENSES = {
    "plumb_bob": Lens(F, F, 319.5, 239.5, "plumb_bob", (-0.3, 0.09, 0.0, 0.0, 0.0)),
    "plumb_bob_tangential": Lens(F, F + 1.0, 321.0, 238.0, "plumb_bob", (-0.28, 0.07, 0.001, -0.0005)),
    "rational_polynomial": Lens(F, F, 319.5, 239.5, "rational_polynomial",
                                (-0.3, 0.09, 0.001, -0.001, 0.0, 0.05, 0.0, 0.0)),
    "equidistant": Lens(350.0, 350.0, 319.5, 239.5, "equidistant", (-0.05, 0.01, 0.002, -0.001)),
}


def grid(step: float = 8.0) -> np.ndarray:
    u, v = np.meshgrid(np.arange(-0.5, 640.0, step), np.arange(-0.5, 480.0, step))
    return np.column_stack([u.ravel(), v.ravel()])


def opencv_project(lens: Lens, xy: np.ndarray) -> np.ndarray:
    P = np.column_stack([xy, np.ones(len(xy))]).reshape(-1, 1, 3)
    D = np.array(lens.coeffs)
    if lens.model == "equidistant":
        uv, _ = cv2.fisheye.projectPoints(P, np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), lens.K, D)
    else:
        uv, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), lens.K, D)
    return uv.reshape(-1, 2)


@pytest.mark.parametrize("name", sorted(LENSES))
def test_undistort_then_opencv_projection_comes_back_over_the_whole_image(name) -> None:
    lens = LENSES[name]
    uv = grid()
    xy = lens.undistort(uv)
    assert np.abs(opencv_project(lens, xy) - uv).max() < 1e-6  # px
    assert np.abs(lens.distort(xy) - opencv_project(lens, xy)).max() < 1e-9  # our forward model = OpenCV's
    assert np.hypot(xy[:, 0], xy[:, 1]).max() > 1.5  # strong: the corners are far out


def test_opencv_alone_leaves_an_error_that_the_newton_polish_removes() -> None:
    """Why the module polishes: OpenCV's undistortion is not converged near the border (its
    default 5 iterations are 194 px off in the corner; 200 leave 2.9e-4 px at the edges)."""
    lens = LENSES["plumb_bob"]
    D = np.array(lens.coeffs)
    corner = np.array([[-0.5, -0.5]])
    five = cv2.undistortPoints(corner.reshape(-1, 1, 2), lens.K, D).reshape(-1, 2)
    assert np.abs(opencv_project(lens, five) - corner).max() > 10.0
    uv = np.array([[-0.5, 105.5], [639.5, 373.5]])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    raw = cv2.undistortPoints(uv.reshape(-1, 1, 2), lens.K, D, criteria=crit).reshape(-1, 2)
    assert np.abs(opencv_project(lens, raw) - uv).max() > 1e-4
    pts = np.vstack([uv, corner])
    assert np.abs(opencv_project(lens, lens.undistort(pts)) - pts).max() < 1e-6


def test_zero_distortion_is_the_plain_affine_map() -> None:
    lens = Lens(300.0, 310.0, 320.0, 240.0, "plumb_bob", (0.0, 0.0, 0.0, 0.0, 0.0))
    assert lens.is_pinhole
    uv = grid(37.0)
    xy = lens.undistort(uv)
    assert np.array_equal(xy[:, 0], (uv[:, 0] - 320.0) / 300.0)
    assert np.array_equal(xy[:, 1], (uv[:, 1] - 240.0) / 310.0)


def test_a_folding_lens_is_refused() -> None:
    """k1 = -0.3 without k2 folds over at r = 1.05, inside the image's r = 1.49: no inverse."""
    bad = Lens(F, F, 319.5, 239.5, "plumb_bob", (-0.3, 0.0, 0.0, 0.0, 0.0))
    assert "not invertible" in bad.problem(640, 480)
    assert LENSES["plumb_bob"].problem(640, 480) is None


def test_parse_distortion() -> None:
    assert parse_distortion("plumb_bob:-0.3,0.09,0,0,0") == ("plumb_bob", (-0.3, 0.09, 0.0, 0.0, 0.0))
    assert parse_distortion("equidistant:0.1,0,0,0") == ("equidistant", (0.1, 0.0, 0.0, 0.0))
    for text, why in (("barrel:-0.3", "unknown model"), ("plumb_bob:-0.3,0.1", "takes 4 or 5"),
                      ("equidistant:1,2,3,4,5", "takes 4"), ("plumb_bob:a,b,c,d", "numbers"),
                      ("rational_polynomial:1,2,3,4,5", "takes 8"), ("plumb_bob:nan,0,0,0", "finite")):
        with pytest.raises(ValueError, match=why):
            parse_distortion(text)


def info(**kw) -> CameraInfo:
    return CameraInfo(header=Header(stamp=0.0, seq=0), width=640, height=480, fx=F, fy=F, cx=319.5, cy=239.5,
                      mount=Pose(), **kw)


def test_camera_info_distortion_model_and_counts() -> None:
    old = info()  # what every existing message and recording holds: plumb_bob, five zeros
    assert old.distortion_model == "plumb_bob" and old.distortion == [0.0] * 5
    assert decode(encode(old), CameraInfo) == old
    legacy = {k: v for k, v in old.model_dump().items() if k != "distortion_model"}
    assert CameraInfo.model_validate(legacy).distortion_model == "plumb_bob"  # a recording from before
    for model, n in (("plumb_bob", 4), ("plumb_bob", 5), ("rational_polynomial", 8), ("equidistant", 4),
                     ("equidistant", 0)):
        assert len(info(distortion_model=model, distortion=[0.01] * n).distortion) == n
    for model, n in (("plumb_bob", 3), ("plumb_bob", 8), ("rational_polynomial", 5), ("equidistant", 5)):
        with pytest.raises(ValidationError, match=f"distortion model {model} takes"):
            info(distortion_model=model, distortion=[0.01] * n)
    with pytest.raises(ValidationError):
        info(distortion_model="fisheye", distortion=[0.0] * 4)  # OpenCV's word, not the model's name


def test_controller_camera_undistorts_at_one_place_and_refuses_a_folding_lens() -> None:
    ci = info(distortion_model="plumb_bob", distortion=[-0.3, 0.09, 0.0, 0.0, 0.0])
    cam = ControllerCamera.from_info(ci)
    assert cam.distorted and ControllerCamera.check(ci) is None
    xy = np.array([[0.4, -0.3], [-1.1, 0.8], [0.0, 0.0], [1.2, 0.7]])
    raw = LENSES["plumb_bob"].distort(xy)
    got = cam.normalize_points([Point2(u=float(u), v=float(v)) for u, v in raw])
    assert np.abs(np.array(got) - xy).max() < 1e-9
    assert np.abs(np.array(cam.to_pixel(1.2, 0.7)) - raw[3]).max() < 1e-9
    ignored = ControllerCamera.from_info(ci, ignore_distortion=True)
    assert not ignored.distorted and ignored == cam.without_distortion()
    assert ignored.normalize_points([Point2(u=100.0, v=50.0)]) == [((100.0 - 319.5) / F, (50.0 - 239.5) / F)]
    why = ControllerCamera.check(info(distortion=[-0.3, 0.0, 0.0, 0.0, 0.0]))
    assert why is not None and "not invertible" in why


def test_desired_corners_shown_to_clients_are_raw_pixels() -> None:
    """The goal's corners (feedback, overlays) go through the lens, the features stay undistorted."""
    ci = info(distortion_model="plumb_bob", distortion=[-0.3, 0.09, 0.0, 0.0, 0.0])
    cam, pin = ControllerCamera.from_info(ci), ControllerCamera.from_info(info())
    c, s = math.cos(0.3), math.sin(0.3)
    R = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
    d, d0 = desired_features(R, (0.3, 0.2, 1.0), 0.2, cam), desired_features(R, (0.3, 0.2, 1.0), 0.2, pin)
    assert d.s_star == d0.s_star and d.corners_norm == d0.corners_norm
    assert np.abs(np.array(d.corners_px) - LENSES["plumb_bob"].distort(np.array(d.corners_norm))).max() < 1e-9
    assert np.abs(np.array(d.corners_px) - np.array(d0.corners_px)).max() > 2.0  # px: the lens shows
