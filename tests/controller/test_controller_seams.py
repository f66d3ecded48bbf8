"""The feature and law seams (issue 15): feature sets, interaction matrices checked against
numerical Jacobians, the visp law, the math fixes (theta row, adaptive-gain norm, wrapped yaw
derivative), one source of gain defaults, cmd_vel's frame. Pure, no zenoh."""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from schemas import Goal, Pose, Quaternion, Vector3
from services.common.geometry import IDENTITY, matmul, matvec, rot_x, rot_y, rot_z, transpose, wrap_pi
from services.controller.camera import ControllerCamera
from services.controller.features import MOMENTS, desired_features, interaction_matrix
from services.controller.featureset import (
    Feature,
    FeatureSet,
    GoalRef,
    current_view,
    feature_set,
    feature_set_names,
)
from services.controller.law import GAIN_KEYS, ControlLaw, Gains
from services.controller.law_visp import E_J_E, VispLaw, c_V_e
from services.controller.laws import law_names, make_law
from services.controller.params import SPECS, ParamError, Params
from services.controller.pid import PID, AdaptiveGain
from services.controller.plant import R_BODY_CAM_DOWN, KinematicPlant, camera_info
from services.controller.points import POINTS
from services.controller.servo import Servo
from services.controller.tagimage import project_tag
from services.controller.validation import GoalInvalid, validate_goal

CAM = ControllerCamera.from_info(camera_info())
SIZE = 0.2
T_MOUNT = (0.0, 0.0, -0.035)


def _moved(R, t, v, w, dt):
    """Tag pose in the camera frame after the camera moved with twist (v, w) (in {C}) for dt."""
    dR = matmul(rot_z(w[2] * dt), matmul(rot_y(w[1] * dt), rot_x(w[0] * dt)))
    dRt = transpose(dR)
    tt = (t[0] - v[0] * dt, t[1] - v[1] * dt, t[2] - v[2] * dt)
    return matmul(dRt, R), matvec(dRt, tt)


def _ref(R_star=IDENTITY, t_star=(0.0, 0.0, 1.0)):
    d = desired_features(R_star, t_star, SIZE, CAM)
    return GoalRef(a_star=d.a_star, z_star=d.z_star, tag_size=SIZE)


def _numerical_L(fs: FeatureSet, R, t, ref, h=1e-5) -> np.ndarray:
    """Central differences of s over each camera twist axis; angle rows wrapped."""
    cols = []
    for j in range(6):
        v, w = [0.0] * 3, [0.0] * 3
        (v if j < 3 else w)[j % 3] = 1.0
        sp = fs.value(current_view(project_tag(*_moved(R, t, v, w, h), SIZE), ref), ref)
        sm = fs.value(current_view(project_tag(*_moved(R, t, v, w, -h), SIZE), ref), ref)
        cols.append(np.array(fs.error(sp, sm)) / (2 * h))
    return np.array(cols).T


def _poses(n=6, seed=3):
    rng = random.Random(seed)
    for _ in range(n):
        t = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.7, 2.5))
        yield rot_z(rng.uniform(-3, 3)), t


# -- the feature seam ------------------------------------------------------------------------------


def test_registry_names_and_units():
    assert {"moments", "points"} <= set(feature_set_names())
    assert feature_set("moments") is MOMENTS and MOMENTS.names == ("xn", "yn", "an", "theta")
    assert MOMENTS.units == ("m", "m", "m", "rad")
    assert POINTS.names == ("x_tl", "y_tl", "x_tr", "y_tr", "x_br", "y_br", "x_bl", "y_bl")
    assert len(POINTS) == 8 and set(POINTS.units) == {"1"}
    with pytest.raises(KeyError, match="known: moments, points"):
        feature_set("lines")


def test_moment_set_is_the_thesis_features_bit_for_bit():
    from services.controller.features import current_features, error

    ref = _ref(rot_z(0.3), (0.05, -0.1, 1.2))
    d = desired_features(rot_z(0.3), (0.05, -0.1, 1.2), SIZE, CAM)
    for R, t in _poses():
        pts = project_tag(R, t, SIZE)
        s_old, _ = current_features(pts, d.a_star, d.z_star)
        s = MOMENTS.value(current_view(pts, ref), ref)
        assert s == s_old.as_tuple()  # exactly: the default flights stay bit for bit
        assert MOMENTS.error(s, d.s_star.as_tuple()) == error(s_old, d.s_star)


def test_theta_row_has_its_wx_wy_terms():
    """The true row for a parallel, off-centre tag is (0, 0, 0, -xg/2, -yg/2, -1) (issue 15)."""
    theta = FeatureSet("theta", (MOMENTS.features[2],))
    ref = _ref()
    for R, t in _poses():
        view = current_view(project_tag(R, t, SIZE), ref)
        L = np.array(theta.interaction(view, ref, theta.value(view, ref)))
        assert L[0] == pytest.approx([0, 0, 0, -view.m.xg / 2, -view.m.yg / 2, -1.0], abs=1e-15)
        assert np.abs(_numerical_L(theta, R, t, ref) - L).max() < 1e-9
        assert abs(view.m.xg) + abs(view.m.yg) > 0.05  # off-centre: the terms are not zero here


def test_moment_set_interaction_against_a_numerical_jacobian():
    ref = _ref()
    for R, t in _poses():
        view = current_view(project_tag(R, t, SIZE), ref)
        s = MOMENTS.value(view, ref)
        L = np.array(MOMENTS.interaction(view, ref, s))
        assert view.depth == pytest.approx(t[2], rel=1e-12)  # depth from the tag's known size
        assert np.abs(_numerical_L(MOMENTS, R, t, ref) - L).max() < 2e-3  # ViSP's parallel model
        # the legacy 4x6 function is the same rows
        from services.controller.features import FeatureVector

        assert np.array(interaction_matrix(FeatureVector(*s), view.m, view.depth)) == pytest.approx(L)


def test_point_set_interaction_against_a_numerical_jacobian():
    """Chaumette & Hutchinson's point rows are exact for the true depth."""
    ref = _ref()
    for R, t in _poses():
        view = current_view(project_tag(R, t, SIZE), ref)
        L = np.array(POINTS.interaction(view, ref, POINTS.value(view, ref)))
        assert L.shape == (8, 6)
        assert np.abs(_numerical_L(POINTS, R, t, ref) - L).max() < 1e-7


def test_desired_point_interaction_uses_the_goal_depths():
    g = Goal(tag_id=0, pose=Pose(position=Vector3(x=0.1, z=1.4)), features="points")
    task = validate_goal(g, Params.load(profile="visp", environ={}), CAM)
    assert task.features is POINTS and task.view_star.corner_depths == pytest.approx((1.4,) * 4)
    pts = project_tag(IDENTITY, (0.1, 0.0, 1.4), SIZE)
    assert task.s_star == pytest.approx(tuple(c for p in pts for c in p), abs=1e-15)
    assert task.L_star[0][0] == pytest.approx(-1 / 1.4)


def test_a_new_feature_set_is_one_class_and_a_registration():
    from services.controller.featureset import FEATURE_SETS, register_feature_set

    class Centroid(Feature):
        names, units = ("xg", "yg"), ("1", "1")

        def value(self, view, ref):
            return (view.m.xg, view.m.yg)

        def interaction(self, view, ref, s):
            return tuple((-1 / view.depth, 0, s[0] / view.depth, 0, 0, 0) for _ in s)

    try:
        register_feature_set(FeatureSet("centroid", (Centroid(),)))
        task = validate_goal(Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), features="centroid"),
                             Params.load(profile="visp", environ={}), CAM)
        assert task.features.names == ("xg", "yg") and task.s_star == pytest.approx((0.0, 0.0), abs=1e-15)
    finally:
        FEATURE_SETS.unregister("centroid")


# -- goal selection --------------------------------------------------------------------------------


def test_goal_features_and_law_pairs():
    thesis = Params.load(profile="default", environ={})
    visp = Params.load(profile="visp", environ={})
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), features="points")
    with pytest.raises(GoalInvalid, match="drives only the feature set.*moments.*visp"):
        validate_goal(g, thesis, CAM)
    assert validate_goal(g, visp, CAM).law == "visp"
    with pytest.raises(GoalInvalid, match=r"unknown feature set 'lines' \(known: moments, points\)"):
        validate_goal(g.model_copy(update={"features": "lines"}), visp, CAM)
    assert validate_goal(Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0))), thesis, CAM).features is MOMENTS


def test_law_parameter_is_validated_against_the_registry():
    assert {"thesis", "visp"} <= set(law_names())
    p = Params()
    assert p["law"] == "thesis" and p["interaction"] == "current"
    with pytest.raises(ParamError, match="law: expected one of thesis, visp"):
        p.update({"law": "lqr"})
    with pytest.raises(ParamError, match="interaction"):
        p.update({"interaction": "both"})


# -- one source of defaults, PID state ---------------------------------------------------------


def test_gains_defaults_are_the_parameters():
    assert Gains() == Params().gains()
    for field, key in GAIN_KEYS.items():
        assert getattr(Gains(), field) == SPECS[key].default, field
    assert (Gains().i_max, Gains().i_zone) == (SPECS["k/i_max"].default, SPECS["k/i_zone"].default)
    assert "NOT used" in SPECS["depth"].help


def test_pid_state_is_handed_over_not_written_from_outside():
    old = PID(kp=1.0, ki=1.0, kd=1.0, i_zone=0.5)
    for e in (0.3, 0.2, 0.1):
        old.update(e, 0.1)
        old.commit()
    new = PID(kp=2.0, ki=1.0, kd=1.0, i_zone=0.5)
    new.take_state(old)
    assert new.integral == old.integral
    # no derivative kick: the derivative continues from old's last error
    assert new.update(0.1, 0.1) == pytest.approx(2.0 * 0.1 + (old.integral + 0.01) + 0.0)


def test_apply_params_keeps_the_integrals():
    servo, plant = _servo("default")
    for _ in range(60):
        out = servo.step(plant.detections(), plant.imu())
        tw = out.twist
        plant.advance((tw.linear.x, tw.linear.y, tw.linear.z), tw.angular.z, 1 / 30)
    law = servo.law
    assert isinstance(law, ControlLaw)
    law.pids[0].integral = 0.0123  # (a test may poke; the servo itself never does)
    servo.apply_params(Params.load(profile="default", environ={}))
    assert servo.law is not law and servo.law.pids[0].integral == 0.0123


# -- the math fixes ------------------------------------------------------------------------------


def test_yaw_derivative_of_the_wrapped_difference():
    """Across +-180 deg the true rate is small: no -125 rad/s kick (issue 15)."""
    dt = 1 / 30
    p = PID(kp=0.0, kd=1.0, wrap=wrap_pi)
    p.update(math.pi - 0.001, dt)
    p.commit()
    u = p.update(-math.pi + 0.0013, dt)  # +0.0023 rad in one frame, 0.069 rad/s
    assert u == pytest.approx(0.0023 / dt, rel=1e-6)
    raw = PID(kp=0.0, kd=1.0)
    raw.update(math.pi - 0.001, dt)
    raw.commit()
    assert raw.update(-math.pi + 0.0013, dt) < -180.0  # what the unwrapped difference gave
    assert ControlLaw(Gains()).pid_w.wrap is wrap_pi


def test_thesis_law_gain_is_at_the_translational_error_only():
    g = Gains(kp=1.0, ki=0.0, kd=0.0, v_max=10, w_max=10)
    cmd = ControlLaw(g).compute((0.01, -0.02, 0.005, 2.5), 0.0, R_BODY_CAM_DOWN, T_MOUNT)
    assert cmd.lambda_ == AdaptiveGain(g.lambda_zero, g.lambda_inf, g.lambda_slope)(0.02)


def test_visp_law_gain_is_at_the_infinity_norm_of_the_whole_velocity():
    """ViSP's rule: x = ||(L cVe eJe)^+ e||_inf, yaw included (here yaw dominates)."""
    g = Gains(v_max=10, w_max=10)
    ref = _ref()
    view = current_view(project_tag(rot_z(2.5), (0.01, -0.02, 1.005), SIZE), ref)
    s = MOMENTS.value(view, ref)
    e = MOMENTS.error(s, (0.0, 0.0, 1.0, 0.0))
    L = MOMENTS.interaction(view, ref, s)
    cmd = VispLaw(g).compute(e, 0.0, R_BODY_CAM_DOWN, T_MOUNT, L=lambda: L)
    u = np.linalg.pinv(np.array(L) @ c_V_e(R_BODY_CAM_DOWN, T_MOUNT) @ E_J_E) @ np.array(e)
    x = float(np.max(np.abs(u)))
    assert x == pytest.approx(abs(e[3]), rel=0.05)  # the yaw rate is the largest component
    assert cmd.lambda_ == pytest.approx(AdaptiveGain(g.lambda_zero, g.lambda_inf, g.lambda_slope)(x))
    assert cmd.lambda_ < AdaptiveGain(g.lambda_zero, g.lambda_inf, g.lambda_slope)(0.02)


def test_visp_law_matches_the_thesis_law_where_L_is_minus_identity():
    """Centred, parallel tag: (L cVe eJe)^+ e = -(body twist of e): v = lambda e, as eq. 4.4."""
    g = Gains(use_adapt_lambda=False, lambda_=0.5, v_max=10, w_max=10)
    L = ((-1.0, 0, 0, 0, -1.0, 0), (0, -1.0, 0, 1.0, 0, 0), (0, 0, -1.0, 0, 0, 0), (0, 0, 0, 0, 0, -1.0))
    e = (0.1, -0.2, 0.3, 0.4)
    v = VispLaw(g).compute(e, 0.0, R_BODY_CAM_DOWN, T_MOUNT, L=lambda: L)
    t = ControlLaw(Gains(kp=1.0, ki=0.0, kd=0.0, use_adapt_lambda=False, lambda_=0.5, lambda_w=0.5,
                         v_max=10, w_max=10)).compute(e, 0.0, R_BODY_CAM_DOWN, T_MOUNT)
    assert v.v_body == pytest.approx(t.v_body, abs=1e-12) and v.wz_body == pytest.approx(t.wz_body)
    assert v.v_cam == pytest.approx(t.v_cam, abs=1e-12)


@pytest.mark.parametrize("mode", ["current", "desired", "mean"])
def test_visp_interaction_modes(mode):
    g = Gains(use_adapt_lambda=False, lambda_=1.0, v_max=10, w_max=10)
    Lc = np.array(POINTS.interaction(*_points_view((0.1, 0.0, 1.5))))
    Ls = np.array(POINTS.interaction(*_points_view((0.0, 0.0, 1.0))))
    e = tuple(np.full(8, 0.01))
    cmd = VispLaw(g, mode).compute(e, 0.0, IDENTITY, (0.0, 0.0, 0.0), L=lambda: Lc, L_star=Ls)
    Lm = {"current": Lc, "desired": Ls, "mean": 0.5 * (Lc + Ls)}[mode]
    q = -np.linalg.pinv(Lm @ E_J_E) @ np.array(e)
    assert cmd.v_body == pytest.approx(tuple(q[:3])) and cmd.wz_body == pytest.approx(q[3])
    with pytest.raises(ValueError, match="interaction must be one of"):
        VispLaw(g, "both")


def _points_view(t):
    ref = _ref()
    view = current_view(project_tag(IDENTITY, t, SIZE), ref)
    return view, ref, POINTS.value(view, ref)


# -- the servo: both sets, both laws, the command's frame ------------------------------------------


def _servo(profile, features="moments", **plant_kw):
    params = Params.load(profile=profile, environ={})
    plant = KinematicPlant(**{"x": -0.6, "y": -0.3, "z": 1.8, "yaw": math.radians(25), **plant_kw})
    servo = Servo(params, ControllerCamera.from_info(plant.info))
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0), orientation=Quaternion()), features=features)
    servo.start(validate_goal(g, params, servo.camera))
    return servo, plant


@pytest.mark.parametrize("profile,features", [("visp", "moments"), ("visp", "points")])
def test_visp_law_flies_both_feature_sets_to_success(profile, features):
    servo, plant = _servo(profile, features, tilt=True)
    names = MOMENTS.names if features == "moments" else POINTS.names
    for _ in range(30 * 40):
        out = servo.step(plant.detections(), plant.imu())
        if out.outcome is not None:
            break
        assert out.feature_names == names and len(out.e) == len(names) and out.feature_set == features
        tw = out.twist
        plant.advance((tw.linear.x, tw.linear.y, tw.linear.z), tw.angular.z, 1 / 30)
    assert out.outcome is not None and out.outcome.status == "SUCCEEDED", out.phase
    assert abs(plant.x) < 0.005 and abs(plant.y) < 0.005


def test_cmd_vel_frame_is_the_frame_of_the_numbers():
    servo, plant = _servo("default", tilt=True)
    assert servo.step(plant.detections(), plant.imu()).twist.header.frame_id == "heading"
    assert servo.step(plant.detections(), None).twist.header.frame_id == "body"  # no IMU: no levelling
    p = Params.load(profile="default", environ={})
    p.update({"cmd_frame": "body"})
    servo.apply_params(p)
    assert servo.step(plant.detections(), plant.imu()).twist.header.frame_id == "body"
    servo2, plant2 = _servo("thesis")  # no attitude compensation: the body frame
    assert servo2.step(plant2.detections(), plant2.imu()).twist.header.frame_id == "body"


def test_make_law_unknown():
    with pytest.raises(KeyError, match="unknown control law 'lqr'"):
        make_law("lqr", Params())
