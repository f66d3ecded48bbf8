"""Features, interaction matrices, attitude compensation (pure, no zenoh)."""

from __future__ import annotations

import math
import random

import pytest

from services.common.geometry import (
    IDENTITY,
    matmul,
    matrix_to_quat,
    matvec,
    quat_to_matrix,
    rot_x,
    rot_y,
    rot_z,
    transpose,
    wrap_pi,
)
from services.controller.attitude import level_points, leveling_rotation
from services.controller.camera import ControllerCamera
from services.controller.features import (
    current_features,
    desired_features,
    error,
    interaction_matrix,
    polygon_moments,
    project_tag,
    tag_yaw,
)
from services.controller.plant import R_BODY_CAM_DOWN, camera_info

CAM = ControllerCamera.from_info(camera_info())
SIZE = 0.2


def s_of(R, t, a_star, z_star):
    s, _ = current_features(project_tag(R, t, SIZE), a_star, z_star)
    return s


def star(R=IDENTITY, t=(0.0, 0.0, 1.0)):
    return desired_features(R, t, SIZE, CAM)


def test_intrinsics_of_the_sim_camera():
    assert CAM.fx == pytest.approx(268.5, abs=0.1)
    assert (CAM.cx, CAM.cy) == (319.5, 239.5)


@pytest.mark.parametrize("z", [0.5, 1.0, 2.7])
@pytest.mark.parametrize("x,y", [(0.0, 0.0), (0.3, -0.2), (-0.25, 0.1)])
def test_parallel_tag_an_is_depth_and_xn_yn_metric_offsets(x, y, z):
    d = star()
    s = s_of(rot_z(0.4), (x, y, z), d.a_star, d.z_star)
    assert s.an == pytest.approx(z, abs=1e-12)
    assert s.xn == pytest.approx(x, abs=1e-12)
    assert s.yn == pytest.approx(y, abs=1e-12)
    assert s.theta == pytest.approx(0.4, abs=1e-12)


def test_desired_features_of_the_thesis_goal():
    d = star()
    assert d.s_star.as_tuple() == pytest.approx((0.0, 0.0, 1.0, 0.0), abs=1e-12)
    assert d.a_star == pytest.approx(SIZE * SIZE, rel=1e-12)
    (u0, v0), (u1, v1), (u2, v2), (u3, v3) = d.corners_px
    # TL is up-left in the image, TR up-right, BR down-right, BL down-left
    assert u0 < u1 and v0 == pytest.approx(v1) and u2 > u3 and v2 > v0 and u3 == pytest.approx(u0)


def test_area_orientation_does_not_matter():
    pts = project_tag(rot_z(0.3), (0.1, 0.05, 1.2), SIZE)
    m_cw = polygon_moments(pts)
    m_ccw = polygon_moments(pts[::-1])
    assert m_cw.orientation == 1.0 and m_ccw.orientation == -1.0
    for a, b in zip(
        (m_cw.m00, m_cw.xg, m_cw.yg, m_cw.mu20, m_cw.mu02, m_cw.mu11),
        (m_ccw.m00, m_ccw.xg, m_ccw.yg, m_ccw.mu20, m_ccw.mu02, m_ccw.mu11),
        strict=True,
    ):
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15)
    # a square of side 1: m00 = 1, mu20 = mu02 = 1/12, mu11 = 0
    sq = polygon_moments([(0, 0), (1, 0), (1, 1), (0, 1)])
    assert (sq.m00, sq.xg, sq.yg) == pytest.approx((1.0, 0.5, 0.5))
    assert (sq.mu20, sq.mu02, sq.mu11) == pytest.approx((1 / 12, 1 / 12, 0.0), abs=1e-15)


def test_degenerate_polygon_raises():
    with pytest.raises(ValueError):
        polygon_moments([(0.1, 0.1)] * 4)


def test_yaw_over_the_full_circle():
    for deg in range(-179, 181, 7):
        a = math.radians(deg)
        th = tag_yaw(project_tag(rot_z(a), (0.05, -0.02, 1.0), SIZE))
        assert wrap_pi(th - a) == pytest.approx(0.0, abs=1e-9), deg


def test_yaw_error_is_wrapped():
    d = star(rot_z(math.radians(-179)))
    s = s_of(rot_z(math.radians(179)), (0.0, 0.0, 1.0), d.a_star, d.z_star)
    e = error(s, d.s_star)
    assert e[3] == pytest.approx(math.radians(-2), abs=1e-9)
    assert wrap_pi(math.pi) == pytest.approx(math.pi) and wrap_pi(-math.pi) == pytest.approx(math.pi)


def _moved(R, t, v, w, dt):
    """Tag pose in the camera frame after the camera moved with twist (v, w) (in {C}) for dt."""
    dR = matmul(rot_z(w[2] * dt), matmul(rot_y(w[1] * dt), rot_x(w[0] * dt)))
    dRt = transpose(dR)
    tt = (t[0] - v[0] * dt, t[1] - v[1] * dt, t[2] - v[2] * dt)
    return matmul(dRt, R), matvec(dRt, tt)


@pytest.mark.parametrize("pose", [((0.0, 0.0, 1.0), 0.0), ((0.3, -0.2, 1.7), 0.6), ((-0.1, 0.25, 0.8), -2.5)])
def test_finite_difference_parallel_case_is_minus_identity(pose):
    """Moving the camera by v changes s by -v dt (translation), theta by -wz dt (thesis eq. 4.3).
    wz also turns (xn, yn) about the optical axis: the wz column is (yn, -xn, 0, -1) (ViSP),
    which is -I4's only off-diagonal part and vanishes when the tag is centred."""
    t, yaw = pose
    R = rot_z(yaw)
    d = star()
    dt = 1e-6
    s0 = s_of(R, t, d.a_star, d.z_star)
    for axis in range(4):
        v = [0.0, 0.0, 0.0]
        w = [0.0, 0.0, 0.0]
        if axis < 3:
            v[axis] = 1.0
        else:
            w[2] = 1.0
        R1, t1 = _moved(R, t, v, w, dt)
        s1 = s_of(R1, t1, d.a_star, d.z_star)
        ds = [(b - a) / dt for a, b in zip(s0.as_tuple(), s1.as_tuple(), strict=True)]
        ds[3] = wrap_pi(s1.theta - s0.theta) / dt
        expected = [0.0, 0.0, 0.0, 0.0]
        expected[axis] = -1.0
        if axis == 3:
            expected[0], expected[1] = s0.yn, -s0.xn
        assert ds == pytest.approx(expected, abs=1e-4), (axis, ds)


def test_finite_difference_matches_the_full_interaction_matrix():
    """The wx, wy columns of L_s (what a tilting quadrotor injects), checked numerically."""
    rng = random.Random(3)
    d = star()
    dt = 1e-6
    for _ in range(5):
        t = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.7, 2.5))
        R = rot_z(rng.uniform(-3, 3))
        s0, m0 = current_features(project_tag(R, t, SIZE), d.a_star, d.z_star)
        L = interaction_matrix(s0, m0, t[2])
        for j in range(5):  # vx, vy, vz, wx, wy (theta's wx/wy terms are not modelled)
            v = [0.0] * 3
            w = [0.0] * 3
            (v if j < 3 else w)[j % 3] = 1.0
            R1, t1 = _moved(R, t, v, w, dt)
            s1 = s_of(R1, t1, d.a_star, d.z_star)
            for i in range(3):
                fd = (s1.as_tuple()[i] - s0.as_tuple()[i]) / dt
                assert fd == pytest.approx(L[i][j], abs=2e-3), (i, j, fd, L[i][j])


@pytest.mark.parametrize("roll,pitch", [(0.2, 0.0), (0.0, -0.25), (0.15, 0.1), (-0.3, -0.2)])
def test_attitude_compensation_cancels_pure_roll_and_pitch(roll, pitch):
    """A camera on a tilted body sees the tag elsewhere; levelled, it sees what a level camera
    at the same optical centre sees."""
    d = star()
    t_level = (0.12, -0.07, 1.3)  # tag in the level camera
    R_level = rot_z(0.5)
    R_tilt = matmul(rot_y(pitch), rot_x(roll))
    # camera rotation level -> tilted (in camera coordinates): R_c_level = R_bc^T R_tilt^T R_bc
    R_tc_lc = matmul(matmul(transpose(R_BODY_CAM_DOWN), transpose(R_tilt)), R_BODY_CAM_DOWN)
    R_tilted = matmul(R_tc_lc, R_level)
    t_tilted = matvec(R_tc_lc, t_level)
    pts_tilted = project_tag(R_tilted, t_tilted, SIZE)
    s_raw, _ = current_features(pts_tilted, d.a_star, d.z_star)
    s_ref = s_of(R_level, t_level, d.a_star, d.z_star)
    assert abs(s_raw.xn - s_ref.xn) + abs(s_raw.yn - s_ref.yn) > 0.05  # the tilt matters
    q_world_body = matrix_to_quat(matmul(rot_z(1.1), R_tilt))  # any heading
    lev = leveling_rotation(q_world_body, R_BODY_CAM_DOWN)
    s_lev, _ = current_features(level_points(pts_tilted, lev.R_v_c), d.a_star, d.z_star)
    assert s_lev.as_tuple() == pytest.approx(s_ref.as_tuple(), abs=1e-9)


def test_quaternion_round_trip():
    rng = random.Random(1)
    for _ in range(50):
        R = matmul(
            rot_z(rng.uniform(-3, 3)), matmul(rot_y(rng.uniform(-1.5, 1.5)), rot_x(rng.uniform(-3, 3)))
        )
        R2 = quat_to_matrix(*matrix_to_quat(R))
        for i in range(3):
            assert R2[i] == pytest.approx(R[i], abs=1e-12)
