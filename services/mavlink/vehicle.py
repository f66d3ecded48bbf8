"""What the driver knows of its vehicle, as a pure object: fed MAVLink messages with their receipt
time, asked for the readiness, the limits, the status. No socket and no bus here (tests feed it).

The vehicle is the first system whose HEARTBEAT comes from an autopilot (MAV_AUTOPILOT_PX4 or
ARDUPILOTMEGA) or the one ``system_id`` names; everything from another system (a GCS, a second
vehicle) is counted as ``foreign`` and ignored, garbage (``BAD_DATA``) as ``bad``, unknown message
ids as ``unknown``. Lost messages are counted from the sequence numbers' gaps (``drops``).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field

from schemas import Header, Imu, Quaternion, Vector3, VehicleStatus
from services.mavlink.autopilot import ARDUPILOT, PX4, Flavour
from services.mavlink.clock import BootClock
from services.mavlink.frames import flu_frd, swap_frames
from services.mavlink.link import mavlink

HEARTBEAT_TIMEOUT_S = 3.0  # PX4 and ArduPilot send 1 Hz; MAVSDK too declares a link lost after 3 s
POSITION_TIMEOUT_S = 0.5  # LOCAL_POSITION_NED streams at >= 10 Hz when the estimator has one


@dataclass
class Vehicle:
    system_id: int | None = None  # None: the first autopilot heard
    heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S
    clock: BootClock = field(default_factory=BootClock)
    flavour: Flavour | None = None
    component_id: int = 1
    autopilot_id: int = 0
    custom_mode: int = 0
    base_mode: int = 0
    last_heartbeat: float | None = None
    last_position: float | None = None
    params: dict[str, float] = field(default_factory=dict)
    received: int = 0
    foreign: int = 0
    bad: int = 0
    unknown: int = 0
    drops: int = 0
    heartbeats: int = 0
    reconnects: int = 0
    _seq: dict[int, int] = field(default_factory=dict)  # component -> last seq
    _q_ned: tuple[float, float, float, float] | None = None  # (w, x, y, z) body FRD -> NED
    _rates_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    _accel_frd: tuple[float, float, float] = (0.0, 0.0, -9.81)
    _imu_seq: int = 0
    setpoints: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=256))

    # -- input ---------------------------------------------------------------------------------------
    def handle(self, msg, now: float) -> Imu | None:
        """One received message at ``now`` (companion monotonic s). Returns an :class:`Imu` to
        publish when the message carries the attitude (ATTITUDE_QUATERNION, or ATTITUDE when no
        quaternion ever came)."""
        t = msg.get_type()
        if t == "BAD_DATA":
            self.bad += 1
            return None
        if t.startswith("UNKNOWN"):  # a message id outside the common dialect (pymavlink gives no header)
            self.unknown += 1
            return None
        src = msg.get_srcSystem()
        if t == "HEARTBEAT" and self.system_id is None and msg.autopilot in (
                mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA):
            self.system_id = src
        if src != self.system_id:
            self.foreign += 1
            return None
        self._count_seq(msg)
        self.received += 1
        if t == "HEARTBEAT":
            return self._heartbeat(msg, now)
        if t == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if math.isfinite(msg.param_value):
                self.params[name.rstrip("\x00")] = float(msg.param_value)
            return None
        if t == "LOCAL_POSITION_NED":
            self.last_position = now
            return None
        if t == "HIGHRES_IMU":
            vals = (msg.xacc, msg.yacc, msg.zacc)
            if all(math.isfinite(v) for v in vals):
                self._accel_frd = vals
            return None
        if t == "ATTITUDE_QUATERNION":
            q = (msg.q1, msg.q2, msg.q3, msg.q4)
            rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            if not all(math.isfinite(v) for v in q + rates) or sum(v * v for v in q) < 0.5:
                self.bad += 1
                return None
            self._q_ned, self._rates_frd = q, rates
            return self._imu(msg.time_boot_ms, now)
        if t == "ATTITUDE" and self._q_ned is None:  # an autopilot that streams no quaternion
            from services.mavlink.frames import euler_to_quat

            vals = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            if not all(math.isfinite(v) for v in vals):
                self.bad += 1
                return None
            q = euler_to_quat(msg.roll, msg.pitch, msg.yaw)
            self._rates_frd = vals[3:]
            return self._imu(msg.time_boot_ms, now, q)
        return None

    def _count_seq(self, msg) -> None:
        comp, seq = msg.get_srcComponent(), msg.get_seq()
        last = self._seq.get(comp)
        if last is not None:
            self.drops += (seq - last - 1) % 256
        self._seq[comp] = seq

    def _heartbeat(self, msg, now: float) -> None:
        if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:  # a camera or gimbal of the vehicle
            return None
        self.flavour = PX4 if msg.autopilot == mavlink.MAV_AUTOPILOT_PX4 else ARDUPILOT
        self.autopilot_id = msg.autopilot
        self.component_id = msg.get_srcComponent()
        self.custom_mode, self.base_mode = msg.custom_mode, msg.base_mode
        if self.last_heartbeat is not None and now - self.last_heartbeat > self.heartbeat_timeout_s:
            self.reconnects += 1
        self.last_heartbeat = now
        self.heartbeats += 1
        return None

    def _imu(self, time_boot_ms: int, now: float, q_ned=None) -> Imu:
        stamp = self.clock.stamp(time_boot_ms / 1000.0, now)
        w, x, y, z = swap_frames(q_ned or self._q_ned)
        wx, wy, wz = flu_frd(self._rates_frd)
        ax, ay, az = flu_frd(self._accel_frd)
        self._imu_seq += 1
        return Imu(header=Header(stamp=stamp, seq=self._imu_seq, frame_id="body"),
                   orientation=Quaternion(x=x, y=y, z=z, w=w), angular_velocity=Vector3(x=wx, y=wy, z=wz),
                   linear_acceleration=Vector3(x=ax, y=ay, z=az))

    def note_setpoint(self, now: float) -> None:
        self.setpoints.append(now)

    # -- questions -----------------------------------------------------------------------------------
    def connected(self, now: float) -> bool:
        return self.last_heartbeat is not None and now - self.last_heartbeat <= self.heartbeat_timeout_s

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return self.flavour.mode_name(self.custom_mode) if self.flavour else ""

    def position_ok(self, now: float) -> bool:
        return self.last_position is not None and now - self.last_position <= POSITION_TIMEOUT_S

    def setpoint_hz(self, now: float) -> float:
        return float(sum(1 for t in self.setpoints if now - t <= 1.0))

    def q_world_body(self) -> tuple[float, float, float, float] | None:
        """The latest attitude, body FLU -> world ENU (w, x, y, z), or None."""
        return None if self._q_ned is None else swap_frames(self._q_ned)

    def missing_params(self) -> list[str]:
        return [p for p in (self.flavour.params if self.flavour else ()) if p not in self.params]

    def limits(self) -> tuple[float | None, float | None]:
        return self.flavour.limits(self.params) if self.flavour else (None, None)

    def _link(self, now: float) -> str:
        if self.last_heartbeat is None:
            return "no heartbeat from an autopilot yet"
        if not self.connected(now):
            return f"no heartbeat from the autopilot for > {self.heartbeat_timeout_s:g} s (link lost)"
        return ""

    def precondition(self, action: str, now: float) -> str:
        """Why the operator command ``action`` is refused now ('' when it may be sent)."""
        why = self._link(now)
        if why or action in ("status", "disarm", "land"):
            return why
        fl = self.flavour
        assert fl is not None
        if action in ("offboard", "guided") and action != fl.offboard_action:
            return f"this is {fl.name}: its velocity mode is entered by `ibvs vehicle {fl.offboard_action}`"
        if not self.position_ok(now):
            return "no local position estimate (LOCAL_POSITION_NED) from the autopilot"
        if action == "arm":
            return ""
        if not self.armed:
            return "not armed (`ibvs vehicle arm` first)"
        if self.setpoint_hz(now) < 10.0:
            return (f"the setpoint stream runs at {self.setpoint_hz(now):.0f} Hz, not >= 10 Hz: "
                    f"{fl.offboard_mode} needs it first")
        return ""

    def not_ready(self, now: float) -> str:
        """Why a goal cannot be flown now ('' when it can): the RobotInfo field."""
        why = self._link(now)
        if why:
            return why
        fl = self.flavour
        assert fl is not None
        if self.missing_params():
            return f"the autopilot's limits are not read yet ({', '.join(self.missing_params())})"
        if not self.position_ok(now):
            return "no local position estimate (LOCAL_POSITION_NED) from the autopilot"
        if not self.armed:
            return "not armed (`ibvs vehicle arm`)"
        if self.mode != fl.offboard_mode:
            return f"mode {self.mode}, not {fl.offboard_mode} (`ibvs vehicle {fl.offboard_action}`)"
        return ""

    def status(self, now: float) -> VehicleStatus:
        fl = self.flavour
        return VehicleStatus(
            connected=self.connected(now),
            heartbeat_age_s=None if self.last_heartbeat is None else max(0.0, now - self.last_heartbeat),
            autopilot=fl.name if fl else (str(self.autopilot_id) if self.autopilot_id else ""),
            system_id=self.system_id or 0, mode=self.mode, armed=self.armed,
            position_ok=self.position_ok(now), setpoint_hz=self.setpoint_hz(now), received=self.received,
            drops=self.drops, foreign=self.foreign, bad=self.bad + self.unknown,
            not_ready=self.not_ready(now))
