"""The MAVLink driver's pure parts: URLs, frames and signs, the clock, modes, what the driver
knows of the vehicle; and pymavlink's own encode/decode round trip of every message it sends."""

from __future__ import annotations

import math

import pytest

from services.mavlink.autopilot import ARDUPILOT, PX4, px4_custom_mode, px4_mode
from services.mavlink.clock import BootClock
from services.mavlink.frames import (
    euler_to_quat,
    flu_frd,
    quat_to_euler,
    quat_to_mat,
    swap_frames,
    velocity_setpoint,
)
from services.mavlink.link import LinkError, mavlink, parse_url
from services.mavlink.vehicle import Vehicle


def test_urls() -> None:
    assert parse_url("udp://:14540").device == "udpin:0.0.0.0:14540"  # MAVSDK's spelling
    assert parse_url("udp://127.0.0.1:14540").device == "udpin:127.0.0.1:14540"
    assert parse_url("udp://127.0.0.1:14540", udp="udpout").device == "udpout:127.0.0.1:14540"
    assert parse_url("tcp://127.0.0.1:5760").device == "tcp:127.0.0.1:5760"
    s = parse_url("serial:///dev/ttyACM0:921600")
    assert (s.kind, s.host, s.port) == ("serial", "/dev/ttyACM0", 921600)
    assert parse_url("serial:///dev/ttyUSB0").port == 57600
    for bad in ("udp://127.0.0.1", "http://x:1", "udpout://:14540", "serial://", "udp://h:99999"):
        with pytest.raises(LinkError):
            parse_url(bad)


def _rot(q, v):
    r = quat_to_mat(q)
    return tuple(sum(r[i][j] * v[j] for j in range(3)) for i in range(3))


def test_frames_are_consistent() -> None:
    # the body faces north (ENU yaw +90 deg), right side down 0.1 rad, nose up 0.05 rad (FLU pitch
    # is about the LEFT axis: -0.05 is nose up): in NED / FRD that is yaw 0, roll +0.1, pitch +0.05
    q_enu = euler_to_quat(0.1, -0.05, math.pi / 2)
    q_ned = swap_frames(q_enu)
    roll, pitch, yaw = quat_to_euler(q_ned)
    assert yaw == pytest.approx(0.0, abs=1e-9)
    assert roll == pytest.approx(0.1, abs=1e-9) and pitch == pytest.approx(0.05, abs=1e-9)
    # an involution: back to the same rotation
    back = swap_frames(q_ned)
    assert all(abs(a - b) < 1e-12 for a, b in zip(back, q_enu, strict=True))
    # the body's forward axis is north in both: ENU (0, 1, 0), NED (1, 0, 0)
    q_level = euler_to_quat(0.0, 0.0, math.pi / 2)
    assert _rot(q_level, (1, 0, 0)) == pytest.approx((0, 1, 0), abs=1e-12)
    assert _rot(swap_frames(q_level), (1, 0, 0)) == pytest.approx((1, 0, 0), abs=1e-12)
    # FLU left is FRD -right, up is -down
    assert flu_frd((1.0, 2.0, 3.0)) == (1.0, -2.0, -3.0)


def test_velocity_setpoint_signs() -> None:
    # heading-frame FLU: forward 0.3, left 0.2, up 0.1, yaw left 0.5 -> FRD, yaw rate about down
    (vx, vy, vz), wz = velocity_setpoint((0.3, 0.2, 0.1), 0.5, "heading", None)
    assert (vx, vy, vz, wz) == (0.3, -0.2, -0.1, -0.5)
    # a body-frame command of a pitched-down body (nose down 0.2 rad): its forward axis points
    # forward-and-down, so 1 m/s body forward is cos(0.2) forward and sin(0.2) DOWN in heading
    q = euler_to_quat(0.0, 0.2, 1.0)
    (vx, vy, vz), _ = velocity_setpoint((1.0, 0.0, 0.0), 0.0, "body", q)
    assert (vx, vy, vz) == pytest.approx((math.cos(0.2), 0.0, math.sin(0.2)), abs=1e-12)


def test_boot_clock_takes_the_minimum_delay() -> None:
    c = BootClock(window_s=5.0)
    true_offset = 1000.0
    delays = [0.020, 0.003, 0.050, 0.010, 0.004]
    for i, d in enumerate(delays):
        dev = 10.0 + 0.01 * i
        c.update(dev, dev + true_offset + d)
    assert c.offset == pytest.approx(true_offset + 0.003)
    assert c.stamp(10.1, 10.1 + true_offset + 0.2) == pytest.approx(10.1 + true_offset + 0.003)
    # the fast sample leaves the window: the estimate follows the newer ones
    for i in range(10):
        dev = 20.0 + i
        c.update(dev, dev + true_offset + 0.008)
    assert c.offset == pytest.approx(true_offset + 0.008)
    # a reboot (device time goes back): a fresh estimate, counted
    c.update(0.5, 30.0 + true_offset)
    assert c.resets == 1 and c.offset == pytest.approx(30.0 + true_offset - 0.5)


def test_modes() -> None:
    assert px4_mode(px4_custom_mode(6)) == "OFFBOARD"
    assert px4_mode(px4_custom_mode(4, 3)) == "AUTO.LOITER"
    assert px4_mode(px4_custom_mode(4, 6)) == "AUTO.LAND"
    assert PX4.offboard_params() == (1.0, 6.0, 0.0) and ARDUPILOT.offboard_params() == (1.0, 4.0, 0.0)
    assert ARDUPILOT.mode_name(4) == "GUIDED"
    assert PX4.type_mask == 0x5C7 == 1479
    # the ceiling is the smallest axis limit (a bound on the norm), yaw from deg/s
    speed, yaw = PX4.limits({"MPC_XY_VEL_MAX": 12.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
                             "MC_YAWRATE_MAX": 90.0})
    assert speed == 1.5 and yaw == pytest.approx(math.pi / 2)
    speed, yaw = ARDUPILOT.limits({"WPNAV_SPEED": 500.0, "WPNAV_SPEED_UP": 250.0, "WPNAV_SPEED_DN": 150.0,
                                   "ATC_RATE_Y_MAX": 0.0})
    assert speed == 1.5 and yaw is None
    assert PX4.limits({"MPC_XY_VEL_MAX": 12.0}) == (None, None)


class Wire:
    """pymavlink's own encoder and a fresh parser: every message goes through real bytes."""

    def __init__(self, sysid: int = 1) -> None:
        self.enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.dec = mavlink.MAVLink(None)
        self.dec.robust_parsing = True

    def __call__(self, name: str, *args):
        msg = getattr(self.enc, f"{name}_encode")(*args)
        out = self.dec.parse_buffer(msg.pack(self.enc))
        self.enc.seq = (self.enc.seq + 1) % 256  # as MAVLink.send does
        assert out is not None and len(out) == 1
        return out[0]


def _hb(w: Wire, custom_mode: int, armed: bool = False):
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return w("heartbeat", mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, custom_mode,
             mavlink.MAV_STATE_STANDBY)


def test_vehicle_readiness_and_imu() -> None:
    v = Vehicle()
    w = Wire()
    now = 100.0
    assert v.not_ready(now) == "no heartbeat from an autopilot yet"
    assert v.precondition("arm", now) == "no heartbeat from an autopilot yet"
    v.handle(_hb(w, px4_custom_mode(3)), now)
    assert v.system_id == 1 and v.flavour is PX4 and v.mode == "POSCTL"
    assert "limits are not read" in v.not_ready(now)
    for name, val in (("MPC_XY_VEL_MAX", 2.0), ("MPC_Z_VEL_MAX_UP", 3.0), ("MPC_Z_VEL_MAX_DN", 1.5),
                      ("MC_YAWRATE_MAX", 180.0), ("COM_OF_LOSS_T", 1.0)):
        v.handle(w("param_value", name.encode(), val, mavlink.MAV_PARAM_TYPE_REAL32, 5, 0), now)
    assert v.limits() == (1.5, pytest.approx(math.pi))
    assert v.not_ready(now).startswith("no local position estimate")
    assert v.precondition("arm", now).startswith("no local position estimate")
    v.handle(w("local_position_ned", 1000, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0), now)
    assert v.precondition("arm", now) == ""
    assert v.precondition("offboard", now) == "not armed (`ibvs vehicle arm` first)"
    assert v.precondition("guided", now).startswith("this is px4")
    v.handle(_hb(w, px4_custom_mode(3), armed=True), now)
    assert v.precondition("offboard", now).startswith("the setpoint stream runs at 0 Hz")
    for i in range(20):
        v.note_setpoint(now - 0.05 * i)
    assert v.precondition("offboard", now) == ""
    assert v.not_ready(now) == "mode POSCTL, not OFFBOARD (`ibvs vehicle offboard`)"
    v.handle(_hb(w, px4_custom_mode(6), armed=True), now)
    assert v.not_ready(now) == ""
    # attitude: NED yaw 0 (north) is ENU yaw +90 deg; FRD rates -> FLU; boot ms -> our clock
    q_ned = euler_to_quat(0.0, 0.0, 0.0)
    v.handle(w("highres_imu", 0, 0.1, 0.2, -9.81, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0), now)
    imu = v.handle(w("attitude_quaternion", 5000, *q_ned, 0.01, 0.02, 0.03, [0, 0, 0, 0]), now + 0.004)
    assert imu is not None and imu.header.stamp == pytest.approx(now + 0.004)
    o = imu.orientation
    assert quat_to_euler((o.w, o.x, o.y, o.z))[2] == pytest.approx(math.pi / 2)
    av, la = imu.angular_velocity, imu.linear_acceleration
    assert (av.x, av.y, av.z) == pytest.approx((0.01, -0.02, -0.03))
    assert (la.x, la.y, la.z) == pytest.approx((0.1, -0.2, 9.81), rel=1e-6)  # at rest: +g along up
    assert v.drops == 0 and v.foreign == 0
    # link lost
    assert v.not_ready(now + 3.5).startswith("no heartbeat from the autopilot for > 3 s")


def test_foreign_garbage_unknown_and_gaps_are_counted() -> None:
    v = Vehicle(system_id=1)
    w1, w42 = Wire(1), Wire(42)
    v.handle(_hb(w42, px4_custom_mode(6), armed=True), 1.0)  # another PX4 on the link: not ours
    assert v.foreign == 1 and v.last_heartbeat is None
    v.handle(_hb(w1, px4_custom_mode(3)), 1.0)
    for _ in range(3):
        w1.enc.seq = (w1.enc.seq + 1) % 256  # three messages lost on the way
    v.handle(_hb(w1, px4_custom_mode(3)), 1.1)
    assert v.drops == 3
    dec = mavlink.MAVLink(None)
    dec.robust_parsing = True
    junk = dec.parse_buffer(b"garbage, not MAVLink")
    dec = mavlink.MAVLink(None)
    unknown = dec.parse_buffer(bytes([0xFD, 3, 0, 0, 9, 1, 1]) + (60000).to_bytes(3, "little") + b"abc\0\0")
    assert junk and unknown, (junk, unknown)
    for m in junk + unknown:
        assert v.handle(m, 1.2) is None
    assert v.bad >= 1 and v.unknown == 1
    assert v.mode == "POSCTL"  # nothing foreign changed what the driver knows


def test_round_trips_of_what_the_driver_sends() -> None:
    """pymavlink's encode/decode of the four messages the driver sends, with its arguments."""
    w = Wire(1)
    (vx, vy, vz), wz = velocity_setpoint((0.3, 0.2, -0.1), 0.4, "heading", None)
    m = w("set_position_target_local_ned", 1234, 1, 1, mavlink.MAV_FRAME_BODY_NED, PX4.type_mask,
          0, 0, 0, vx, vy, vz, 0, 0, 0, 0, wz)
    assert (m.coordinate_frame, m.type_mask) == (8, 0x5C7)
    assert (m.vx, m.vy, m.vz, m.yaw_rate) == pytest.approx((0.3, -0.2, 0.1, -0.4))
    m = w("command_long", 1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, *PX4.offboard_params(), 0, 0, 0, 0)
    assert (m.command, m.param1, m.param2) == (176, 1.0, 6.0)
    m = w("command_long", 1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert (m.command, m.param1) == (400, 1.0)
    m = w("command_long", 1, 1, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
    assert m.command == 21
    m = w("param_request_read", 1, 1, b"MPC_XY_VEL_MAX", -1)
    assert m.param_id == "MPC_XY_VEL_MAX" and m.param_index == -1
    m = w("heartbeat", mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
          mavlink.MAV_STATE_ACTIVE)
    assert (m.type, m.autopilot) == (18, 8)


def test_command_latency_out_of_range_stops_start_up() -> None:
    """``ibvs vehicle mavlink --command-latency S`` (robot/info's command_latency_s): 0 .. 1 s, else
    it stops before opening anything, with the reason."""
    import subprocess

    from ibvs_testing import ibvs_cmd

    r = subprocess.run(ibvs_cmd("vehicle", "mavlink", "--command-latency", "2"), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "--command-latency" in r.stderr, r.stderr
    assert "0<=x<=1" in r.stderr.replace(" ", ""), r.stderr
