"""PID, adaptive gain, saturation, twist transform, the law, parameters (pure, no zenoh)."""

from __future__ import annotations

import math

import pytest

from services.common.geometry import IDENTITY, matrix_to_quat
from services.controller.law import ControlLaw, Gains, saturate, twist_cam_to_body
from services.controller.params import SPECS, THESIS_KEYS, ParamError, Params, env_name, load_file
from services.controller.pid import PID, AdaptiveGain
from services.controller.plant import R_BODY_CAM_DOWN


def test_pid_terms():
    p = PID(kp=2.0, ki=0.5, kd=0.1)
    assert p.update(1.0, 0.0) == pytest.approx(2.0)  # first sample: no I, no D
    p.commit()
    u = p.update(1.5, 0.1)  # I = 0.15, D = 5
    assert u == pytest.approx(2.0 * 1.5 + 0.5 * 0.15 + 0.1 * 5.0)
    p.commit()
    assert p.integral == pytest.approx(0.15)
    p.reset()
    assert p.integral == 0.0 and p.update(1.0, 0.1) == pytest.approx(2.0 + 0.05)


def test_pid_anti_windup_clamping():
    p = PID(kp=1.0, ki=1.0)
    for _ in range(100):
        p.update(1.0, 0.1)
        p.commit(saturated=True, e=1.0)  # saturated, pushing further: no integration
    assert p.integral == 0.0
    p.update(-1.0, 0.1)
    p.commit(saturated=True, e=-1.0)  # saturated but unwinding toward zero: allowed? |I| grows -> no
    assert p.integral == 0.0
    for _ in range(10):
        p.update(1.0, 0.1)
        p.commit(saturated=False, e=1.0)
    assert p.integral == pytest.approx(1.0)
    p.update(-1.0, 0.1)
    p.commit(saturated=True, e=-1.0)  # reduces |I|: always accepted
    assert p.integral == pytest.approx(0.9)


def test_pid_integral_bound_and_zone():
    p = PID(kp=0.0, ki=2.0, i_max=0.5)
    for _ in range(100):
        u = p.update(1.0, 0.1)
        p.commit()
    assert u == pytest.approx(0.5) and p.integral == pytest.approx(0.25)
    z = PID(kp=0.0, ki=1.0, i_zone=0.1)
    z.update(0.5, 0.1)
    z.commit()
    assert z.integral == 0.0
    z.update(0.05, 0.1)
    z.commit()
    assert z.integral == pytest.approx(0.005)


def test_adaptive_gain_is_vispa_formula():
    g = AdaptiveGain(1.2, 0.4, 5.0)  # thesis values
    assert g(0.0) == pytest.approx(1.2)
    assert g(1e6) == pytest.approx(0.4)
    h = 1e-7
    assert (g(h) - g(0.0)) / h == pytest.approx(-5.0, rel=1e-4)  # slope l0' at zero
    x = 0.1
    assert g(x) == pytest.approx((1.2 - 0.4) * math.exp(-5.0 * x / 0.8) + 0.4)
    assert g(0.05) > g(0.1) > g(1.0)


def test_saturation_scales_the_vector_and_clips_yaw():
    v, wz, sv, sw = saturate((0.3, -0.4, 0.0), 0.5, 0.2, 0.2)
    assert math.hypot(v[0], v[1]) == pytest.approx(0.2) and v[0] / v[1] == pytest.approx(-0.75)
    assert wz == pytest.approx(0.2) and sv and sw
    v, wz, sv, sw = saturate((0.1, 0.0, 0.05), -0.1, 0.2, 0.2)
    assert v == (0.1, 0.0, 0.05) and wz == -0.1 and not sv and not sw
    assert saturate((0.0, 0.0, 0.0), -3.0, 0.2, 0.2)[1] == -0.2


def test_twist_transform_downward_camera():
    t = (0.0, 0.0, -0.035)
    # camera +x (image right) = body -y; +y (image down) = body -x; +z (optical) = body -z
    v_b, w_b = twist_cam_to_body((1.0, 0.0, 0.0), (0.0, 0.0, 0.0), R_BODY_CAM_DOWN, t)
    assert v_b == pytest.approx((0.0, -1.0, 0.0))
    v_b, w_b = twist_cam_to_body((0.0, 1.0, 0.0), (0.0, 0.0, 0.0), R_BODY_CAM_DOWN, t)
    assert v_b == pytest.approx((-1.0, 0.0, 0.0))
    v_b, w_b = twist_cam_to_body((0.0, 0.0, 1.0), (0.0, 0.0, 1.0), R_BODY_CAM_DOWN, t)
    assert v_b == pytest.approx((0.0, 0.0, -1.0)) and w_b == pytest.approx((0.0, 0.0, -1.0))
    # a camera mounted off the yaw axis (0.1 m forward) spinning in place: the body origin moves
    # on a circle about it, v_B = v_C + w x (B - C) = t x w (thesis eq. 4.6)
    v_b, w_b = twist_cam_to_body((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), IDENTITY, (0.1, 0.0, 0.0))
    assert v_b == pytest.approx((0.0, -0.1, 0.0)) and w_b == pytest.approx((0.0, 0.0, 1.0))


def test_law_is_lambda_e_in_the_camera_frame():
    g = Gains(kp=1.0, ki=0.0, kd=0.0, use_adapt_lambda=False, lambda_=0.5, lambda_w=0.25, v_max=10, w_max=10)
    law = ControlLaw(g)
    cmd = law.compute((0.1, -0.2, 0.3, 0.4), 0.0, R_BODY_CAM_DOWN, (0.0, 0.0, -0.035))
    assert cmd.v_cam == pytest.approx((0.05, -0.1, 0.15))  # thesis eq. 4.4: v = lambda e
    assert cmd.wz_cam == pytest.approx(0.1)
    assert cmd.v_body == pytest.approx((0.1, -0.05, -0.15)) and cmd.wz_body == pytest.approx(-0.1)


def test_law_saturates_and_does_not_wind_up():
    g = Gains(
        kp=1.0,
        ki=1.0,
        kd=0.0,
        i_zone=math.inf,
        i_max=math.inf,
        use_adapt_lambda=False,
        lambda_=1.0,
        v_max=0.2,
        w_max=0.2,
    )
    law = ControlLaw(g)
    for _ in range(50):
        cmd = law.compute((1.0, 0.0, 0.0, 1.0), 0.1, R_BODY_CAM_DOWN, (0.0, 0.0, 0.0))
    assert math.dist(cmd.v_body, (0, 0, 0)) == pytest.approx(0.2) and abs(cmd.wz_body) == pytest.approx(0.2)
    assert cmd.saturated_linear and cmd.saturated_yaw
    assert law.pids[0].integral == pytest.approx(0.0) and law.pid_w.integral == pytest.approx(0.0)


def test_law_tilt_rotates_level_command_into_body():
    from services.common.geometry import rot_y

    g = Gains(kp=1.0, ki=0.0, kd=0.0, use_adapt_lambda=False, lambda_=1.0, v_max=10, w_max=10)
    R_tilt = rot_y(0.2)
    cmd = ControlLaw(g).compute((0.0, -0.1, 0.0, 0.0), 0.0, R_BODY_CAM_DOWN, (0, 0, 0), R_tilt)
    # level command: body +x 0.1; in the pitched body it has a z component, same norm
    assert cmd.v_body[0] == pytest.approx(0.1 * math.cos(0.2)) and cmd.v_body[2] == pytest.approx(
        0.1 * math.sin(0.2)
    )


# -- parameters ----------------------------------------------------------------------------------


def test_thesis_profile_has_the_thesis_values():
    p = Params.load(profile="thesis", environ={})
    expected = {
        "depth": 1.0,
        "use_adapt_lambda": True,
        "lambda/lambda": 1.0,
        "lambda/zero": 1.2,
        "lambda/inf": 0.4,
        "lambda/slope": 5.0,
        "lambda/w": 0.25,
        "tol/error/translation": 1e-5,
        "tol/error/rotation": 5e-3,
        "rate": 20.0,
        "k/p": 0.8,
        "k/i": 0.005,
        "k/d": 0.001,
        "v_max": 0.2,
        "w_max": 0.2,
    }
    assert {k: p[k] for k in expected} == expected
    assert set(THESIS_KEYS) <= set(load_file(Path_of("thesis")))


def Path_of(name):
    from services.controller.params import profile_path

    return profile_path(name)


def test_default_profile_loads_and_keeps_the_caps():
    p = Params.load(profile="default", environ={})
    assert p["v_max"] == 0.2 and p["w_max"] == 0.2 and p["use_adapt_lambda"]
    assert p["attitude_compensation"] is True


def test_unknown_profile_and_bad_file(tmp_path):
    with pytest.raises(ParamError, match="unknown profile"):
        Params.load(profile="nope", environ={})
    f = tmp_path / "p.yaml"
    f.write_text("k/p: fast\n")
    with pytest.raises(ParamError, match="k/p: expected a number"):
        Params.load(f, environ={})
    f.write_text("k/q: 1\n")
    with pytest.raises(ParamError, match="unknown parameter 'k/q'"):
        Params.load(f, environ={})
    f.write_text("k/p: 1.5\nrate: 50\n")
    p = Params.load(f, environ={})
    assert p["k/p"] == 1.5 and p["rate"] == 50.0


def test_env_overrides():
    assert env_name("lambda/zero") == "IBVS_CTRL_LAMBDA_ZERO"
    p = Params.load(
        profile="thesis", environ={"IBVS_CTRL_K_P": "1.25", "IBVS_CTRL_ATTITUDE_COMPENSATION": "true"}
    )
    assert p["k/p"] == 1.25 and p["attitude_compensation"] is True
    with pytest.raises(ParamError, match="IBVS_CTRL_K_Q: no such controller parameter"):
        Params.load(profile="thesis", environ={"IBVS_CTRL_K_Q": "1"})
    with pytest.raises(ParamError, match="IBVS_CTRL_V_MAX"):
        Params.load(profile="thesis", environ={"IBVS_CTRL_V_MAX": "-1"})


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("v_max", 0.0, "out of range"),
        ("v_max", float("nan"), "finite"),
        ("rate", "20", "expected a number"),
        ("use_adapt_lambda", 1, "true or false"),
        ("success_frames", 2.5, "integer"),
        ("cmd_frame", "world", "expected one of"),
        ("tag_sizes", {"x": 0.2}, "not an integer"),
        ("tag_sizes", {"3": -1.0}, "positive"),
        ("nonsense", 1.0, "unknown parameter"),
        ("lambda/inf", 5.0, "must not exceed lambda/zero"),
    ],
)
def test_runtime_set_rejects_with_reason(key, value, match):
    p = Params.load(profile="default", environ={})
    before = dict(p.values)
    with pytest.raises(ParamError, match=match):
        p.update({key: value})
    assert p.values == before  # nothing applied


def test_runtime_set_applies_and_sizes():
    p = Params()
    p.update({"k/p": 2, "tag_sizes": {"18": 0.15}})
    assert p["k/p"] == 2.0 and isinstance(p["k/p"], float)
    assert p.tag_size(18) == 0.15 and p.tag_size(0) == p["tag_size"]
    assert set(SPECS) == set(p.as_wire())


def test_quat_helper_for_mount():
    assert matrix_to_quat(IDENTITY) == (0.0, 0.0, 0.0, 1.0)


def test_pid_integral_delay_skips_a_passing_tail_but_integrates_a_steady_offset():
    p = PID(kp=0.0, ki=1.0, i_zone=0.05, i_delay=1.0)
    for e in [0.04 * math.exp(-k / 10) for k in range(25)]:  # an approach tail: 0.83 s in the zone
        p.update(e, 1 / 30)
        p.commit()
    assert p.integral == 0.0
    for _ in range(60):  # a steady 2 cm offset (wind) for 2 s: integrated after 1 s
        p.update(0.02, 1 / 30)
        p.commit()
    assert p.integral == pytest.approx(0.02 * (60 - 5) / 30, rel=0.05)
    p.update(0.2, 1 / 30)  # leaving the zone restarts the delay
    p.commit()
    before = p.integral
    p.update(0.02, 1 / 30)
    p.commit()
    assert p.integral == before
