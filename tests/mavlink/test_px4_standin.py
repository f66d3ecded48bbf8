"""The stand-in PX4 (services/sim/mavlink_face.py) in process, over real loopback UDP, driven by a
GCS made of pymavlink: PX4's mode and arming rules, the offboard-loss failsafe on its own clock,
the telemetry's frames against the simulator's ground truth."""

from __future__ import annotations

import math
import time

import pytest
from ibvs_testing import wait_until
from mavlink_testing import free_port

from services.mavlink.autopilot import PX4_AUTO, PX4_AUTO_LOITER, PX4_OFFBOARD, PX4_POSCTL, px4_mode
from services.mavlink.frames import quat_to_euler, swap_frames
from services.mavlink.link import mavlink, open_link, parse_url
from services.sim.mavlink_face import Px4StandIn
from services.sim.simulator import Simulator


class Clock:
    t = 1000.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def rig():
    port = free_port()
    face_link = open_link(parse_url(f"udpin://127.0.0.1:{port}"), source_system=1, source_component=1)
    gcs = open_link(parse_url(f"udpout://127.0.0.1:{port}"), source_system=255, source_component=190)
    clock = Clock()
    face = Px4StandIn([face_link], clock=clock)
    face.start()
    sim = Simulator(render=False, start=(0.0, 0.0, 1.5, math.radians(30)))
    try:
        yield face, gcs, sim, clock
    finally:
        face.close()
        gcs.close()
        sim.close()


def recv(gcs, kind: str, timeout: float = 5.0, pred=lambda m: True):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = gcs.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and pred(m):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")


def latest(gcs) -> dict:
    """The newest queued message of each type (older ones were sent before the last steps)."""
    out = {}
    while (m := gcs.recv_match(blocking=True, timeout=0.1)) is not None:
        out[m.get_type()] = m
    return out


def command(gcs, cmd: int, *p: float) -> int:
    params = list(p) + [0.0] * (7 - len(p))
    gcs.mav.command_long_send(1, 1, cmd, 0, *params)
    return recv(gcs, "COMMAND_ACK", pred=lambda m: m.command == cmd).result


def set_mode(gcs, main: int, sub: int = 0) -> int:
    return command(gcs, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)


def setpoint(gcs, vx=0.0, vy=0.0, vz=0.0, yaw_rate=0.0) -> None:
    gcs.mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_BODY_NED, 0x5C7, 0, 0, 0,
                                               vx, vy, vz, 0, 0, 0, 0, yaw_rate)


def taken_setpoint(face, gcs, **kw: float) -> None:
    """A setpoint, returning once the face has taken it in. Its receive thread stamps each setpoint
    with the face's clock, which the test drives: advanced before the thread ran (a clean-clone CI
    run on the loaded box), the clock went past COM_OF_LOSS_T with setpoints still queued, and the
    failsafe fired 0.2 s early."""
    n = face.stats.received
    setpoint(gcs, **kw)
    assert wait_until(lambda: face.stats.received > n, 5.0, every=0.001), \
        "the stand-in never received the setpoint"


def settle(face, sim, seconds: float, clock: Clock, gcs=None, seen: dict | None = None) -> None:
    """Step the sim (and the face's clock) by ``seconds``, ticking the face at every imu sample;
    with ``gcs``, read what it received as it comes (the newest of each type into ``seen``), as
    faster than realtime the telemetry would overflow its socket."""
    end = sim.step_index + int(seconds / sim.dt)
    while sim.step_index < end:
        sim.advance(sim.step_index + sim.imu_every)
        clock.t += sim.imu_every * sim.dt
        face.tick(sim)
        if gcs is not None:
            while (m := gcs.recv_match(blocking=False)) is not None:
                seen[m.get_type()] = m


def test_px4_rules_and_failsafe(rig) -> None:
    face, gcs, sim, clock = rig
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    # the face's udpin link learns the GCS's address from this heartbeat, on its receive thread: a
    # heartbeat ticked out before that goes nowhere, and the test's clock would not send another
    deadline = time.monotonic() + 5.0
    while face.stats.received == 0:
        assert time.monotonic() < deadline, "the stand-in never received the GCS heartbeat"
        time.sleep(0.01)
    settle(face, sim, 0.05, clock)  # the first heartbeat goes out
    hb = recv(gcs, "HEARTBEAT", pred=lambda m: m.get_srcSystem() == 1)
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and hb.type == mavlink.MAV_TYPE_QUADROTOR
    assert px4_mode(hb.custom_mode) == "POSCTL" and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # AUTOPILOT_VERSION on request (MAVSDK asks for it), unknown commands unsupported
    assert command(gcs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION) == 0
    av = recv(gcs, "AUTOPILOT_VERSION")
    assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and av.flight_sw_version >> 24 == 1
    assert command(gcs, mavlink.MAV_CMD_NAV_TAKEOFF) == mavlink.MAV_RESULT_UNSUPPORTED
    # parameters
    gcs.mav.param_request_read_send(1, 1, b"MPC_XY_VEL_MAX", -1)
    pv = recv(gcs, "PARAM_VALUE", pred=lambda m: m.param_id == "MPC_XY_VEL_MAX")
    assert pv.param_value == 2.0
    # OFFBOARD before any setpoint: DENIED (PX4); arm; a setpoint; OFFBOARD accepted
    assert set_mode(gcs, PX4_OFFBOARD) == mavlink.MAV_RESULT_DENIED
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
    taken_setpoint(face, gcs)
    assert set_mode(gcs, PX4_OFFBOARD) == 0 and face.mode == "OFFBOARD" and face.armed
    # disarm in the air: DENIED without force
    assert command(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) == mavlink.MAV_RESULT_DENIED
    # body-NED forward 0.5 m/s: the body (yaw 30 deg ENU) moves along its heading
    p0, _ = sim.body_pose()
    now: dict = {}
    for _ in range(20):
        taken_setpoint(face, gcs, vx=0.5)
        settle(face, sim, 0.1, clock, gcs, now)
    time.sleep(0.2)
    now.update(latest(gcs))
    p1, _ = sim.body_pose()
    d = p1 - p0
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(30.0, abs=2.0)
    assert 0.7 < math.hypot(d[0], d[1]) < 1.0 and abs(d[2]) < 0.02
    # telemetry in NED/FRD: the attitude's yaw is 90 - 30 = 60 deg, LOCAL_POSITION_NED north = y
    att = now["ATTITUDE_QUATERNION"]
    yaw_ned = math.degrees(quat_to_euler((att.q1, att.q2, att.q3, att.q4))[2])
    assert yaw_ned == pytest.approx(60.0, abs=1.0)
    assert quat_to_euler(swap_frames((att.q1, att.q2, att.q3, att.q4)))[2] == pytest.approx(
        math.radians(30.0), abs=0.02)
    lp = now["LOCAL_POSITION_NED"]
    assert lp.y == pytest.approx(p1[0], abs=0.05) and lp.z == pytest.approx(-p1[2], abs=0.05)
    # setpoints stop: after COM_OF_LOSS_T (1 s of the face's clock) the failsafe holds
    settle(face, sim, 0.7, clock, gcs, {})  # 0.8 s since the last setpoint
    assert face.mode == "OFFBOARD"
    settle(face, sim, 0.5, clock, gcs, {})
    assert face.mode == "AUTO.LOITER" and face.stats.failsafes == 1
    settle(face, sim, 1.5, clock, gcs, {})
    v = sim.state().linear_velocity
    assert math.sqrt(v.x ** 2 + v.y ** 2 + v.z ** 2) < 0.05  # held
    # setpoints again: never back to OFFBOARD by themselves
    for _ in range(10):
        setpoint(gcs, vx=0.5)
        settle(face, sim, 0.05, clock, gcs, {})
    assert (face.main_mode, face.sub_mode) == (PX4_AUTO, PX4_AUTO_LOITER)
    # POSCTL and NAV_LAND as commanded
    assert set_mode(gcs, PX4_POSCTL) == 0 and face.mode == "POSCTL"
    assert command(gcs, mavlink.MAV_CMD_NAV_LAND) == 0 and face.mode == "AUTO.LAND"
    settle(face, sim, 5.0, clock, gcs, {})  # 1.5 m at MPC_LAND_SPEED 0.7 m/s, then COM_DISARM_LAND 2 s
    assert sim.body_pose()[0][2] < 0.2 and not face.armed
