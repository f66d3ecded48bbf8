"""The simulator's MAVLink face: a stand-in autopilot that speaks to a GCS or companion the way
PX4 SITL does (``ibvs sim --mavlink URL``; docs/mavlink.md). Not PX4: only the messages the
driver and a common client (MAVSDK) need, each as the PX4 / MAVLink docs describe it.

- HEARTBEAT (1 Hz): MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, PX4 custom modes
  (https://docs.px4.io/main/en/flight_modes/; custom_mode = main << 16 | sub << 24).
- COMMAND_LONG / COMMAND_INT -> COMMAND_ACK (https://mavlink.io/en/services/command.html):
  MAV_CMD_COMPONENT_ARM_DISARM (disarm in the air refused unless forced, 21196, as PX4),
  MAV_CMD_DO_SET_MODE (OFFBOARD DENIED without a setpoint stream:
  https://docs.px4.io/main/en/flight_modes/offboard.html), MAV_CMD_NAV_LAND (AUTO.LAND),
  MAV_CMD_REQUEST_MESSAGE / REQUEST_AUTOPILOT_CAPABILITIES (AUTOPILOT_VERSION), SET_MESSAGE_INTERVAL
  (accepted; the rates below are fixed); anything else MAV_RESULT_UNSUPPORTED.
- SET_POSITION_TARGET_LOCAL_NED: velocity (+ yaw rate) in MAV_FRAME_BODY_NED (taken in the
  heading frame, yaw only, which the sim's velocity loop takes; see services/mavlink/frames.py)
  or MAV_FRAME_LOCAL_NED;
  obeyed in OFFBOARD only. Offboard loss: no setpoint for COM_OF_LOSS_T (1 s) -> the failsafe,
  AUTO.LOITER (hold; PX4's COM_OBL_RC_ACT with no RC). Setpoints never re-enter OFFBOARD.
- Telemetry (https://mavlink.io/en/messages/common.html): ATTITUDE_QUATERNION (50 Hz),
  ATTITUDE, HIGHRES_IMU (25 Hz), LOCAL_POSITION_NED (30 Hz), SYS_STATUS, EXTENDED_SYS_STATE (1 Hz),
  PARAM_VALUE on request (the limits the driver reads: https://docs.px4.io/main/en/advanced_config/
  parameter_reference.html), TIMESYNC answers (https://mavlink.io/en/services/timesync.html).

The autopilot's boot time (``time_boot_ms``) is the sim's clock. Simplification: the sim cannot
switch its motors off in the air, so a DISARMED stand-in hovers where it is (a vehicle on a
stand); AUTO.LAND descends at MPC_LAND_SPEED and disarms on touching down (``LAND_Z``).

Threads: one receiver per link (commands, setpoints, parameters: state under a lock); the sim's
main loop calls :meth:`Px4StandIn.tick` (applies the setpoint to the sim, sends the telemetry).
"""

from __future__ import annotations

import collections
import logging
import math
import threading
import time
from dataclasses import dataclass, field

from schemas import Header, Twist, Vector3
from services.mavlink.autopilot import (
    PX4_AUTO,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    PX4_MAIN,
    PX4_OFFBOARD,
    PX4_POSCTL,
    px4_custom_mode,
    px4_mode,
)
from services.mavlink.frames import flu_frd, swap_frames
from services.mavlink.link import mavlink

log = logging.getLogger("ibvs.sim.mavlink")

SYSTEM_ID, COMPONENT_ID = 1, mavlink.MAV_COMP_ID_AUTOPILOT1
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2: disarm even in the air
LAND_Z = 0.15  # m, body height at which AUTO.LAND counts as touched down
# The stand-in's parameters (PX4 names and units). The speeds are this airframe's: 2 m/s (the sim's
# own ceiling) horizontally, PX4's defaults vertically; 180 deg/s yaw rate (the sim's 3.14 rad/s).
PARAMS: dict[str, float] = {"MPC_XY_VEL_MAX": 2.0, "MPC_Z_VEL_MAX_UP": 3.0, "MPC_Z_VEL_MAX_DN": 1.5,
                            "MC_YAWRATE_MAX": 179.9, "COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 5.0,
                            "MPC_LAND_SPEED": 0.7, "COM_DISARM_LAND": 2.0}
# Telemetry rates: the controller wants an attitude within 50 ms of each frame (imu_max_age): 50 Hz
# gives one within 10 ms. Each message costs the sim's loop ~0.2 ms of Python (pymavlink's pack
# and the frame conversion), measured: 100 Hz attitude made the face ~10 % of a core.
ATTITUDE_Q_HZ, ATTITUDE_HZ, POSITION_HZ, STATUS_HZ = 50.0, 25.0, 30.0, 1.0


@dataclass
class _Setpoint:
    v_ned: tuple[float, float, float]  # m/s
    frame: int
    yaw_rate: float  # rad/s about down
    wall: float


@dataclass
class FaceStats:
    received: int = 0
    setpoints: int = 0
    setpoints_ignored: int = 0  # not for us, unsupported mask/frame, or not finite
    commands: int = 0
    denied: int = 0
    bad: int = 0  # garbage bytes (BAD_DATA)
    other: int = 0  # messages the stand-in does not handle (counted, ignored)
    failsafes: int = 0
    mode_log: list[str] = field(default_factory=list)
    # camera-to-setpoint latency, s: from a frame's publication to the first setpoint answering it
    latency_s: collections.deque[float] = field(default_factory=lambda: collections.deque(maxlen=4000))

    def latency_ms(self, q: float) -> float:
        xs = sorted(self.latency_s)
        if not xs:
            raise ValueError("no latency yet")  # skipped by Node.diagnostics
        return xs[min(len(xs) - 1, int(q * len(xs)))] * 1e3


class Px4StandIn:
    def __init__(self, links: list, params: dict[str, float] | None = None,
                 clock=time.monotonic) -> None:
        self.links = links
        self.params = dict(PARAMS if params is None else params)
        self.clock = clock
        self.stats = FaceStats()
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self.armed = False
        self.main_mode, self.sub_mode = PX4_POSCTL, 0
        self._sp: _Setpoint | None = None
        self._sp_times: collections.deque[float] = collections.deque(maxlen=64)
        self._next: dict[str, float] = {}
        self._boot_ms = 0
        self._z = 0.0  # body height, m (for landing, landed state, disarm refusal)
        self._yaw = 0.0  # rad, ENU (LOCAL_NED setpoints are rotated into the heading frame)
        self._landed_since: float | None = None
        self._frames: dict[int, float] = {}  # frame stamp (ms, CLOCK_MONOTONIC) -> wall published
        self._last_sp_ms = -1
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._rx, args=(c,), name=f"mavlink-face-{i}", daemon=True)
                         for i, c in enumerate(links)]

    # -- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        for c in self.links:
            try:
                c.close()
            except Exception:
                pass

    @property
    def mode(self) -> str:
        return px4_mode(px4_custom_mode(self.main_mode, self.sub_mode))

    def _set_mode(self, main: int, sub: int, why: str) -> None:
        if (main, sub) != (self.main_mode, self.sub_mode):
            self.main_mode, self.sub_mode = main, sub
            self.stats.mode_log.append(self.mode)
            log.info("mode %s (%s)", self.mode, why)

    # -- sending ----------------------------------------------------------------------------------
    def _send(self, fn: str, *args, conn=None) -> None:
        with self._send_lock:
            for c in ([conn] if conn is not None else self.links):
                try:
                    getattr(c.mav, fn)(*args)
                except OSError:  # udpin link with no peer yet, or a peer gone
                    pass

    def _ack(self, conn, command: int, result: int) -> None:
        self._send("command_ack_send", command, result, 0, 0, 0, 0, conn=conn)

    # -- receiving (one thread per link) ------------------------------------------------------------
    def _rx(self, conn) -> None:
        while not self._stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=0.2)
            except Exception:  # never let a bad packet end the link
                self.stats.bad += 1
                continue
            if msg is None:
                continue
            try:
                self._handle(conn, msg)
            except Exception:
                self.stats.bad += 1
                log.exception("stand-in: could not handle %s", msg.get_type())

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        return ts in (0, SYSTEM_ID)

    def _handle(self, conn, msg) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            self.stats.bad += 1
            return
        self.stats.received += 1
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            self._setpoint(msg)
        elif t in ("COMMAND_LONG", "COMMAND_INT"):
            if self._for_us(msg):
                self._command(conn, msg)
        elif t == "PARAM_REQUEST_READ" and self._for_us(msg):
            self._param_read(conn, msg)
        elif t == "PARAM_REQUEST_LIST" and self._for_us(msg):
            for i, name in enumerate(self.params):
                self._param_value(conn, name, i)
        elif t == "PARAM_SET" and self._for_us(msg):
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
            if name in self.params and math.isfinite(msg.param_value):
                self.params[name] = float(msg.param_value)
                self._param_value(conn, name, list(self.params).index(name))
        elif t == "TIMESYNC" and msg.tc1 == 0:  # a request: answer with our time (ns)
            self._send("timesync_send", self._boot_ms * 1_000_000, msg.ts1, conn=conn)
        elif t != "HEARTBEAT":
            self.stats.other += 1

    def _setpoint(self, msg) -> None:
        frames = (mavlink.MAV_FRAME_BODY_NED, mavlink.MAV_FRAME_LOCAL_NED)
        ok = (self._for_us(msg) and msg.coordinate_frame in frames
              and (msg.type_mask & 0b111) == 0b111  # positions ignored: velocity control only
              and (msg.type_mask & 0b111000) == 0  # velocities used
              and all(math.isfinite(v) for v in (msg.vx, msg.vy, msg.vz, msg.yaw_rate)))
        if not ok:
            self.stats.setpoints_ignored += 1
            return
        yr = 0.0 if msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else msg.yaw_rate
        now = self.clock()
        with self._lock:
            if msg.time_boot_ms != self._last_sp_ms:  # the driver stamps a setpoint with its frame's
                self._last_sp_ms = msg.time_boot_ms
                wall = self._frames.pop(msg.time_boot_ms, None)
                if wall is not None:
                    self.stats.latency_s.append(now - wall)
            self._sp = _Setpoint((msg.vx, msg.vy, msg.vz), msg.coordinate_frame, yr, now)
            self._sp_times.append(now)
            self.stats.setpoints += 1

    def _stream_ok(self, now: float) -> bool:
        """A setpoint came within COM_OF_LOSS_T: PX4 offers OFFBOARD only while its offboard
        signal is fresh (MAVSDK sends one setpoint, then starts offboard, then streams)."""
        return bool(self._sp_times) and now - self._sp_times[-1] <= self.params["COM_OF_LOSS_T"]

    def _command(self, conn, msg) -> None:
        c = msg.command
        self.stats.commands += 1
        result = mavlink.MAV_RESULT_ACCEPTED
        with self._lock:
            if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if msg.param1 >= 0.5:
                    if not self.armed:
                        log.info("armed")
                    self.armed = True
                    self._landed_since = None
                elif self._z > LAND_Z * 2 and self.armed and int(msg.param2) != FORCE_DISARM:
                    result = mavlink.MAV_RESULT_DENIED  # PX4: no disarm in the air without force
                else:
                    self.armed = False
                    log.info("disarmed")
            elif c == mavlink.MAV_CMD_DO_SET_MODE:
                main, sub = int(msg.param2), int(msg.param3)
                if not int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or main not in PX4_MAIN:
                    result = mavlink.MAV_RESULT_UNSUPPORTED
                elif main == PX4_OFFBOARD and not self._stream_ok(self.clock()):
                    result = mavlink.MAV_RESULT_DENIED
                    log.warning("OFFBOARD denied: no setpoint stream")
                elif main in (PX4_OFFBOARD, PX4_POSCTL) or (
                        main == PX4_AUTO and sub in (PX4_AUTO_LOITER, PX4_AUTO_LAND)):
                    self._set_mode(main, sub if main == PX4_AUTO else 0, f"commanded by system "
                                   f"{msg.get_srcSystem()}")
                else:
                    result = mavlink.MAV_RESULT_UNSUPPORTED  # modes the stand-in does not fly
            elif c == mavlink.MAV_CMD_NAV_LAND:
                self._set_mode(PX4_AUTO, PX4_AUTO_LAND, "NAV_LAND")
            elif c in (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, mavlink.MAV_CMD_REQUEST_MESSAGE):
                wanted = 148 if c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else int(msg.param1)
                result = (mavlink.MAV_RESULT_ACCEPTED if wanted == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
                          else mavlink.MAV_RESULT_UNSUPPORTED)
            elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                pass  # accepted; the stand-in's rates are fixed
            else:
                result = mavlink.MAV_RESULT_UNSUPPORTED
        if result == mavlink.MAV_RESULT_DENIED:
            self.stats.denied += 1
        self._ack(conn, c, result)
        if result == mavlink.MAV_RESULT_ACCEPTED and c in (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                                           mavlink.MAV_CMD_REQUEST_MESSAGE):
            self._autopilot_version(conn)

    def _autopilot_version(self, conn) -> None:
        m = mavlink
        caps = (m.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
        version = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "1.15.0 official": what the stand-in mimics
        self._send("autopilot_version_send", caps, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                   0, [0] * 18, conn=conn)

    def _param_read(self, conn, msg) -> None:
        name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode()
        names = list(self.params)
        if msg.param_index >= 0 and msg.param_index < len(names):
            name = names[msg.param_index]
        if name in self.params:
            self._param_value(conn, name, names.index(name))

    def _param_value(self, conn, name: str, index: int) -> None:
        self._send("param_value_send", name.encode(), self.params[name], mavlink.MAV_PARAM_TYPE_REAL32,
                   len(self.params), index, conn=conn)

    # -- the sim's loop (main thread) ---------------------------------------------------------------
    def note_frame(self, stamp_s: float, wall: float) -> None:
        """A camera frame stamped ``stamp_s`` (CLOCK_MONOTONIC) was published at ``wall``."""
        with self._lock:
            self._frames[int(round(stamp_s * 1000)) & 0xFFFFFFFF] = wall
            if len(self._frames) > 512:
                for k in sorted(self._frames)[:256]:
                    del self._frames[k]

    def command(self, now: float, z: float) -> tuple[tuple[float, float, float], float]:
        """What the vehicle flies now: (heading-frame FLU velocity, yaw rate about up). Runs PX4's
        offboard-loss failsafe and the landing."""
        with self._lock:
            self._z = z
            sp = self._sp
            if self.main_mode == PX4_OFFBOARD and self.armed:
                if sp is None or now - sp.wall > self.params["COM_OF_LOSS_T"]:
                    self.stats.failsafes += 1
                    log.warning("offboard setpoints lost for > %g s (COM_OF_LOSS_T): failsafe AUTO.LOITER",
                                self.params["COM_OF_LOSS_T"])
                    self._set_mode(PX4_AUTO, PX4_AUTO_LOITER, "offboard loss failsafe")
                    return (0.0, 0.0, 0.0), 0.0
                n, e, d = sp.v_ned
                if sp.frame == mavlink.MAV_FRAME_LOCAL_NED:  # NED world -> ENU -> the heading frame
                    c, s = math.cos(self._yaw), math.sin(self._yaw)
                    return (c * e + s * n, -s * e + c * n, -d), -sp.yaw_rate
                return flu_frd(sp.v_ned), -sp.yaw_rate
            if self.main_mode == PX4_AUTO and self.sub_mode == PX4_AUTO_LAND and self.armed:
                if z <= LAND_Z:
                    if self._landed_since is None:
                        self._landed_since = now
                    elif now - self._landed_since >= self.params["COM_DISARM_LAND"]:
                        self.armed = False
                        log.info("landed: disarmed (COM_DISARM_LAND)")
                    return (0.0, 0.0, 0.0), 0.0
                return (0.0, 0.0, -self.params["MPC_LAND_SPEED"]), 0.0
            return (0.0, 0.0, 0.0), 0.0  # POSCTL with centred sticks, LOITER, disarmed: hold

    def _due(self, name: str, hz: float, t: float) -> bool:
        if t + 1e-9 >= self._next.get(name, 0.0):
            self._next[name] = max(self._next.get(name, 0.0) + 1.0 / hz, t)
            return True
        return False

    def tick(self, sim) -> None:
        """Apply the setpoint to ``sim`` and send the telemetry that is due (sim time)."""
        t = sim.time
        self._boot_ms = int(t * 1000)
        p, _r = sim.body_pose()
        (vx, vy, vz), wz = self.command(self.clock(), float(p[2]))
        sim.command(Twist(header=Header(stamp=t, seq=0, frame_id="heading"), linear=Vector3(x=vx, y=vy, z=vz),
                          angular=Vector3(z=wz)))
        if self._due("att_q", ATTITUDE_Q_HZ, t):
            self._telemetry(sim, t)
        if self._due("status", STATUS_HZ, self.clock()):  # wall clock: a slow sim keeps its link up
            self._status()

    def _telemetry(self, sim, t: float) -> None:
        ms = self._boot_ms
        imu = sim.imu()
        o = imu.orientation
        q = swap_frames((o.w, o.x, o.y, o.z))  # body FLU -> ENU  =>  body FRD -> NED
        w = imu.angular_velocity
        rates = flu_frd((w.x, w.y, w.z))
        self._send("attitude_quaternion_send", ms, *q, *rates, [0.0, 0.0, 0.0, 0.0])
        from services.mavlink.frames import quat_to_euler

        roll, pitch, yaw = quat_to_euler(q)
        self._yaw = math.pi / 2 - yaw  # ENU yaw of the body, for LOCAL_NED setpoints
        if self._due("att", ATTITUDE_HZ, t):
            self._send("attitude_send", ms, roll, pitch, yaw, *rates)
            a = imu.linear_acceleration
            acc = flu_frd((a.x, a.y, a.z))
            self._send("highres_imu_send", int(t * 1e6), *acc, *rates, 0.0, 0.0, 0.0, 1013.25, 0.0, 0.0,
                       20.0, 0b111111, 0)
        if self._due("pos", POSITION_HZ, t):
            st = sim.state()
            pe, pn, pu = st.body.position.x, st.body.position.y, st.body.position.z
            ve, vn, vu = st.linear_velocity.x, st.linear_velocity.y, st.linear_velocity.z
            self._send("local_position_ned_send", ms, pn, pe, -pu, vn, ve, -vu)

    def _status(self) -> None:
        with self._lock:
            armed, main, sub, z = self.armed, self.main_mode, self.sub_mode, self._z
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        state = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        self._send("heartbeat_send", mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                   px4_custom_mode(main, sub), state)
        sensors = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE)
        self._send("sys_status_send", sensors, sensors, sensors, 200, 16000, -1, 90, 0, 0, 0, 0, 0, 0)
        air = armed and z > LAND_Z
        landed = mavlink.MAV_LANDED_STATE_IN_AIR if air else mavlink.MAV_LANDED_STATE_ON_GROUND
        self._send("extended_sys_state_send", mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
