"""The low-level controller, pure and on the physics (no rendering, no bus)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas import Header, Twist, Vector3
from services.sim.control import (
    GRAVITY,
    AttitudeTarget,
    ControllerGains,
    ControllerState,
    Mixer,
    attitude_loop,
    euler_zyx,
    velocity_loop,
)
from services.sim.model import QuadParams
from services.sim.simulator import Simulator


@pytest.fixture(scope="module")
def sim():
    s = Simulator(render=False)
    yield s
    s.close()


def twist(vx=0.0, vy=0.0, vz=0.0, wz=0.0, seq=0) -> Twist:
    return Twist(header=Header(stamp=0.0, seq=seq), linear=Vector3(x=vx, y=vy, z=vz), angular=Vector3(z=wz))


def heading_response(sim: Simulator, cmd: Twist, seconds: float) -> np.ndarray:
    """Rows (t, vx_heading, vy_heading, vz, wz_body), commanding ``cmd`` at every camera frame."""
    rows = []
    for _ in range(int(seconds / sim.dt)):
        if sim.is_frame_step():
            sim.command(cmd)
        sim.advance(sim.step_index + 1)
        qw, qx, qy, qz = sim.data.qpos[3:7].tolist()
        _, _, yaw = euler_zyx(qw, qx, qy, qz)
        v = sim.data.qvel.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        rows.append((sim.episode_time, c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2], v[5]))
    return np.array(rows)


def test_hover_holds_within_1cm_for_10s(sim):
    sim.reset(0.3, -0.2, 1.5, math.radians(40))
    err = 0.0
    for _ in range(int(10.0 / sim.dt)):
        if sim.is_frame_step():
            sim.command(twist())
        sim.advance(sim.step_index + 1)
        p = sim.data.qpos[0:3]
        err = max(err, float(np.linalg.norm(p - (0.3, -0.2, 1.5))))
    assert err < 0.01


@pytest.mark.parametrize("axis, kw, col", [
    ("x", {"vx": 0.2}, 1), ("y", {"vy": 0.2}, 2), ("z", {"vz": 0.2}, 3), ("yaw rate", {"wz": 0.2}, 4)])
def test_step_is_tracked_with_rise_under_1s_and_overshoot_under_10pct(sim, axis, kw, col):
    sim.reset(0.0, 0.0, 2.0, math.radians(25))  # yawed: the command is in the body heading frame
    a = heading_response(sim, twist(**kw), 4.0)
    t, y = a[:, 0], a[:, col]
    target = 0.2
    t10 = t[np.argmax(y >= 0.1 * target)]
    t90 = t[np.argmax(y >= 0.9 * target)]
    assert y.max() >= 0.9 * target, axis
    assert t90 - t10 < 1.0, axis
    assert (y.max() - target) / target < 0.10, axis
    assert abs(y[-1] - target) < 0.01, axis
    others = [c for c in (1, 2, 3, 4) if c != col]
    assert np.abs(a[:, others]).max() < 0.02, axis  # no cross-coupling


def test_tilt_limit():
    g = ControllerGains()
    st = ControllerState()
    tgt = velocity_loop((50.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0, 1.0, g, st, 0.002, 1.5)
    assert tgt.pitch == pytest.approx(g.tilt_max)
    tgt = velocity_loop((30.0, -30.0, 0.0), 0.0, (0.0, 0.0, 0.0), 1.0, 1.0, g, st, 0.002, 1.5)
    tilt = math.acos(math.cos(tgt.roll) * math.cos(tgt.pitch))
    assert tilt == pytest.approx(g.tilt_max, abs=1e-9)


def test_velocity_loop_hover_thrust_and_load_factor():
    g, st = ControllerGains(), ControllerState()
    tgt = velocity_loop((0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0, 1.0, g, st, 0.002, 1.5)
    assert (tgt.roll, tgt.pitch) == (0.0, 0.0)
    assert tgt.thrust == pytest.approx(1.5 * GRAVITY)
    tilted = velocity_loop((0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0), 0.0, math.cos(0.3), g, st, 0.002, 1.5)
    assert tilted.thrust == pytest.approx(1.5 * GRAVITY / math.cos(0.3))
    # yaw rate clamped to hector's limit
    assert velocity_loop((0, 0, 0), 9.0, (0, 0, 0), 0.0, 1.0, g, st, 0.002, 1.5).yaw_rate == g.yaw_rate_max


def test_mixer_inverts_the_allocation_and_clamps():
    quad = QuadParams()
    mix = Mixer.from_params(quad)
    f = mix(1.5 * GRAVITY, (0.0, 0.0, 0.0))
    assert f == pytest.approx([1.5 * GRAVITY / 4] * 4)
    f = mix(10.0, (0.1, -0.05, 0.01))
    pos, spin = quad.rotor_positions(), quad.rotor_spin()
    assert sum(f) == pytest.approx(10.0)
    assert sum(p[1] * fi for p, fi in zip(pos, f, strict=True)) == pytest.approx(0.1)
    assert sum(-p[0] * fi for p, fi in zip(pos, f, strict=True)) == pytest.approx(-0.05)
    assert sum(s * quad.drag_torque_coef * fi for s, fi in zip(spin, f, strict=True)) == pytest.approx(0.01)
    assert all(0.0 <= fi <= quad.rotor_max_thrust for fi in mix(200.0, (5.0, 0.0, 0.0)))


def test_attitude_loop_signs():
    g = ControllerGains()
    tx, ty, tz = attitude_loop(AttitudeTarget(roll=0.1, pitch=-0.1, yaw_rate=0.5, thrust=10.0), 0.0, 0.0,
                               (0.0, 0.0, 0.0), g, (0.01, 0.01, 0.02))
    assert tx > 0 and ty < 0 and tz > 0


def test_watchdog_zeroes_the_command_after_half_a_second(sim, caplog):
    sim.reset(0.0, 0.0, 2.0, 0.0)
    sim.command(twist(vx=0.5))
    caplog.set_level("WARNING", logger="ibvs.sim")
    sim.advance(int(0.45 / sim.dt))
    assert not sim.watchdog_active and sim.current_command[0] == 0.5
    sim.advance(int(0.55 / sim.dt))
    assert sim.watchdog_active and sim.current_command == (0.0, 0.0, 0.0, 0.0)
    sim.advance(int(3.0 / sim.dt))
    assert abs(sim.data.qvel[0]) < 0.01  # hovering again
    assert sum("watchdog" in r.message for r in caplog.records) == 1  # once per episode
    sim.command(twist())
    assert not sim.watchdog_active


def test_commands_beyond_the_limits_never_reach_the_physics(sim):
    sim.reset(0.0, 0.0, 2.0, 0.0)
    n0 = sim.stats.commands_rejected
    assert not sim.command(twist(vx=4.0, vy=4.0))
    assert not sim.command(twist(wz=-3.5))
    assert sim.stats.commands_rejected == n0 + 2
    assert sim.current_command == (0.0, 0.0, 0.0, 0.0)
    assert sim.command(twist(vx=1.0, wz=3.0))


def test_reset_rejects_invalid_poses_and_is_deterministic(sim):
    for bad in [(0, 0, -1.0, 0), (0, 0, 0.01, 0), (float("nan"), 0, 1, 0), (0, 0, 1, float("inf")),
                (100.0, 0, 1, 0)]:
        with pytest.raises(ValueError):
            sim.reset(*bad)
    runs = []
    for _ in range(2):
        t = sim.reset(0.1, 0.2, 1.3, 0.4)
        assert t == sim.time
        for k in range(30):
            sim.step_to_next_frame(twist(vx=0.1 * math.sin(k), wz=0.2))
        runs.append((sim.data.qpos.copy(), sim.data.qvel.copy()))
    assert (runs[0][0] == runs[1][0]).all() and (runs[0][1] == runs[1][1]).all()


def test_wind_pushes_and_gusts_are_reproducible():
    from services.sim.disturbances import Disturbances, Wind

    dist = Disturbances(wind=Wind(velocity=(2.0, 0.0, 0.0), gust_sigma=0.5))
    finals = []
    for _ in range(2):
        with Simulator(render=False, disturbances=dist, seed=7) as s:
            s.reset(0.0, 0.0, 2.0, 0.0)
            for _ in range(60):
                s.step_to_next_frame(twist())
            finals.append(s.data.qpos.copy())
    assert finals[0][0] > 0.02  # blown downwind (the loop holds velocity, not position; the observer lags)
    assert (finals[0] == finals[1]).all()
    with Simulator(render=False, disturbances=dist, seed=8) as s:
        s.reset(0.0, 0.0, 2.0, 0.0)
        for _ in range(60):
            s.step_to_next_frame(twist())
        assert (s.data.qpos != finals[0]).any()  # another seed, other gusts


@pytest.mark.parametrize("dob_tau", [0.0, ControllerGains().dob_tau])
def test_disturbance_observer_cancels_constant_wind(dob_tau):
    """A P-only velocity loop drifts downwind at ~c w / (kp m + c) ~ 0.022 m/s in a 0.3 m/s wind;
    the observer estimates the wind's acceleration and cancels it (zero drift)."""
    from services.sim.disturbances import Disturbances, Wind

    dist = Disturbances(wind=Wind(velocity=(0.3, -0.1, 0.0)))
    with Simulator(render=False, disturbances=dist, gains=ControllerGains(dob_tau=dob_tau)) as s:
        s.reset(0.0, 0.0, 2.0, 0.7)
        for _ in range(150):  # 5 s
            s.step_to_next_frame(twist())
        v = float(np.hypot(s.data.qvel[0], s.data.qvel[1]))
        st = s.controller.state
        if dob_tau == 0.0:
            assert v > 0.015
        else:
            assert v < 1e-3
            m = s.quad.mass
            assert st.d_x == pytest.approx(dist.wind.drag_coef * 0.3 / m, rel=0.05)
            assert st.d_y == pytest.approx(dist.wind.drag_coef * -0.1 / m, rel=0.05)


def test_disturbance_observer_is_zero_without_disturbance(sim):
    sim.reset(0.0, 0.0, 2.0, 0.3)
    peak = 0.0
    for k in range(60):
        sim.step_to_next_frame(twist(vx=0.2 * math.sin(0.3 * k), vz=0.1, wz=0.2))
        st = sim.controller.state
        peak = max(peak, abs(st.d_x), abs(st.d_y), abs(st.d_z))
    assert peak < 1e-6
