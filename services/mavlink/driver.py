"""``ibvs vehicle mavlink``: an autopilot (PX4 offboard, ArduPilot guided) as the robot's vehicle.

The robot contract's vehicle (docs/robot.md, docs/mavlink.md): Node ``vehicle`` (``alive/vehicle``,
``diag/vehicle``) with a :class:`VehicleContract` (commander lock, ceiling, watchdog,
``robot/info``). Three threads around the pure :class:`~services.mavlink.vehicle.Vehicle`:

- receive: every MAVLink message -> :meth:`Vehicle.handle`; attitude -> ``imu`` (CLOCK_MONOTONIC
  stamps), COMMAND_ACK -> the operator command waiting for it;
- setpoints: SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED, velocity + yaw rate, at a
  steady ``rate_hz``, from :meth:`VehicleContract.command_for`: zero velocity whenever no command
  is fresh (or the link is down), never a stale setpoint held;
- main: ``robot/info`` (the autopilot's limits, readiness in ``not_ready``), our HEARTBEAT at 1 Hz
  (MAV_TYPE_ONBOARD_CONTROLLER), parameter reads until answered.

Safety: nothing here arms or changes mode by itself; ``vehicle/command`` (``ibvs vehicle arm``,
``offboard``, ``guided``, ``land``, ``disarm``) does, on the operator's request only, refused with a
reason when its preconditions fail.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

from schemas import Imu, RobotInfo, Twist, VehicleCommandReply, VehicleCommandRequest, clip
from services.common.bus import Node, RateLimitedLog
from services.mavlink.frames import velocity_setpoint
from services.mavlink.link import mavlink
from services.mavlink.vehicle import Vehicle
from services.robot.contract import VehicleContract

log = logging.getLogger("ibvs.vehicle")

ACK_TIMEOUT_S = 3.0
MAV_CMD = {"arm": mavlink.MAV_CMD_COMPONENT_ARM_DISARM, "disarm": mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
           "offboard": mavlink.MAV_CMD_DO_SET_MODE, "guided": mavlink.MAV_CMD_DO_SET_MODE,
           "land": mavlink.MAV_CMD_NAV_LAND}
RESULTS = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(mavlink).items() if k.startswith("MAV_RESULT_")
           and isinstance(v, int) and k != "MAV_RESULT_ENUM_END"}


@dataclass(frozen=True)
class DriverConfig:
    rate_hz: float = 20.0  # setpoints per s (PX4 leaves offboard below 2 Hz)
    max_speed: float = 1.0  # m/s: our own ceiling; robot/info is the smaller of it and the autopilot's
    max_yaw_rate: float = 1.0  # rad/s
    watchdog_s: float = 0.5  # s without a fresh cmd_vel -> zero velocity
    command_latency_s: float = 0.0  # s from a frame's capture until its command acts, if known (RobotInfo)
    system_id: int | None = None  # the vehicle's system id (None: the first autopilot heard)
    name: str = "mavlink vehicle"


class _Ack:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.result: int | None = None


class MavlinkDriver:
    def __init__(self, node: Node, conn, cfg: DriverConfig) -> None:
        self.node, self.conn, self.cfg = node, conn, cfg
        self.vehicle = Vehicle(system_id=cfg.system_id)
        self._base = RobotInfo(name=cfg.name, max_speed=cfg.max_speed, max_yaw_rate=cfg.max_yaw_rate,
                               kind="mavlink", clock="monotonic", provides=[], watchdog_s=cfg.watchdog_s,
                               command_latency_s=cfg.command_latency_s)
        self._vlock = threading.Lock()  # the Vehicle: receive thread writes, the others read
        self._send_lock = threading.Lock()  # pymavlink's sender (sequence numbers) is not thread-safe
        self._acks: dict[int, _Ack] = {}
        self.setpoints_sent = 0
        self.send_errors = 0
        self.commands_refused = 0
        self._warn = RateLimitedLog(log, 5.0)
        k = node.keys
        self.contract = VehicleContract(node, self._info(time.monotonic()))
        self.pub_imu = node.publisher(k.imu, Imu, express=False)
        node.serve(k.vehicle_command, VehicleCommandRequest, self._serve_command)
        v = self.vehicle
        c = node.counters
        for name in ("received", "drops", "foreign", "bad", "unknown", "heartbeats", "reconnects"):
            c[f"mavlink_{name}"] = lambda n=name: getattr(v, n)
        c["setpoints_sent"] = lambda: self.setpoints_sent
        c["setpoint_hz"] = lambda: v.setpoint_hz(time.monotonic())
        c["armed"] = lambda: float(v.armed)
        c["ready"] = lambda: float(not v.not_ready(time.monotonic()))
        c["commands_refused"] = lambda: self.commands_refused

        def hb_age() -> float:
            if v.last_heartbeat is None:
                raise ValueError("no heartbeat yet")  # skipped by Node.diagnostics
            return time.monotonic() - v.last_heartbeat

        c["heartbeat_age_s"] = hb_age

    # -- robot/info ---------------------------------------------------------------------------------
    def _info(self, now: float) -> RobotInfo:
        """The ceiling is never above what the autopilot allows; readiness in ``not_ready``."""
        with self._vlock:
            speed, yaw = self.vehicle.limits()
            why = self.vehicle.not_ready(now)
        b = self._base
        return b.model_copy(update={"max_speed": min(b.max_speed, speed or b.max_speed),
                                    "max_yaw_rate": min(b.max_yaw_rate, yaw or b.max_yaw_rate),
                                    "not_ready": clip(why)})

    # -- sending (any thread) -----------------------------------------------------------------------
    def _send(self, fn, *args) -> bool:
        try:
            with self._send_lock:
                fn(*args)
            return True
        except OSError as exc:  # no route yet (udpin before the first packet), cable out
            self.send_errors += 1
            self._warn.warning("MAVLink send failed: %s", exc)
            return False
        except Exception as exc:  # pymavlink's own failure: counted and logged, the link goes on
            self.send_errors += 1
            self._warn.warning("MAVLink send failed: %r", exc)
            return False

    def _target(self) -> tuple[int, int]:
        v = self.vehicle
        return v.system_id or 1, v.component_id

    def send_setpoint(self, cmd: Twist | None, now: float) -> None:
        with self._vlock:
            connected = self.vehicle.connected(now)
            q = self.vehicle.q_world_body()
            mask = self.vehicle.flavour.type_mask if self.vehicle.flavour else 0x5C7
        if cmd is None or not connected:
            (vx, vy, vz), wz = (0.0, 0.0, 0.0), 0.0
        else:
            lin = (cmd.linear.x, cmd.linear.y, cmd.linear.z)
            (vx, vy, vz), wz = velocity_setpoint(lin, cmd.angular.z, cmd.header.frame_id, q)
        sysid, comp = self._target()
        # time_boot_ms: the companion's time since boot (CLOCK_MONOTONIC, ms) of the camera frame
        # this setpoint answers (now, for a zero setpoint): the autopilot ignores it for offboard
        # setpoints; the stand-in measures the camera-to-setpoint latency by it
        stamp = cmd.header.stamp if cmd is not None and connected else now
        boot_ms = int(round(stamp * 1000)) & 0xFFFFFFFF
        if self._send(self.conn.mav.set_position_target_local_ned_send, boot_ms, sysid, comp,
                      mavlink.MAV_FRAME_BODY_NED, mask, 0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, 0.0, wz):
            self.setpoints_sent += 1
            with self._vlock:
                self.vehicle.note_setpoint(now)

    # -- operator commands (the Server's worker thread) ----------------------------------------------
    def _serve_command(self, req: VehicleCommandRequest) -> VehicleCommandReply:
        now = time.monotonic()
        with self._vlock:
            why = self.vehicle.precondition(req.action, now)
            status = self.vehicle.status(now)
        if req.action == "status":
            return VehicleCommandReply(ok=not why, message=why or "connected", status=status)
        who = req.requester or "an unnamed client"
        if why:
            self.commands_refused += 1
            log.warning("%s refused (asked by %s): %s", req.action, who, why)
            return VehicleCommandReply(ok=False, message=clip(f"{req.action} refused: {why}"), status=status)
        log.info("%s requested by %s", req.action, who)
        result = self._command(req.action)
        if result == mavlink.MAV_RESULT_ACCEPTED:
            self._await_heartbeat(req.action)
        with self._vlock:
            status = self.vehicle.status(time.monotonic())
        if result is None:
            msg = f"{req.action}: no COMMAND_ACK from the autopilot within {ACK_TIMEOUT_S:g} s"
        else:
            msg = f"{req.action}: {RESULTS.get(result, result)}"
        ok = result == mavlink.MAV_RESULT_ACCEPTED
        (log.info if ok else log.warning)("%s", msg)
        return VehicleCommandReply(ok=ok, message=clip(msg), status=status)

    def _await_heartbeat(self, action: str, timeout_s: float = 2.5) -> None:
        """After an ACK, until the autopilot's heartbeat shows the change (the reply then says
        the vehicle's state, not the one before the command)."""
        v = self.vehicle
        goal = {"arm": lambda: v.armed, "disarm": lambda: not v.armed,
                "offboard": lambda: v.flavour is not None and v.mode == v.flavour.offboard_mode,
                "guided": lambda: v.flavour is not None and v.mode == v.flavour.offboard_mode,
                "land": lambda: "LAND" in v.mode}[action]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.node.stopped:
            with self._vlock:
                if goal():
                    return
            time.sleep(0.05)

    def _command(self, action: str) -> int | None:
        cmd = MAV_CMD[action]
        p = [0.0] * 7
        if action == "arm":
            p[0] = 1.0
        elif action in ("offboard", "guided"):
            assert self.vehicle.flavour is not None
            p[0:3] = self.vehicle.flavour.offboard_params()
        ack = _Ack()
        self._acks[cmd] = ack
        sysid, comp = self._target()
        try:
            self._send(self.conn.mav.command_long_send, sysid, comp, cmd, 0, *p)
            ack.event.wait(ACK_TIMEOUT_S)
            return ack.result
        finally:
            if self._acks.get(cmd) is ack:
                del self._acks[cmd]

    # -- threads -------------------------------------------------------------------------------------
    def _receive(self) -> None:
        while not self.node.stopped:
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except Exception as exc:  # a serial port unplugged, a socket error: keep trying
                self._warn.warning("MAVLink receive failed: %r", exc)
                self.node.wait(0.2)
                continue
            if msg is None:
                continue
            now = time.monotonic()
            with self._vlock:
                was = self.vehicle.connected(now) if self.vehicle.last_heartbeat is not None else None
                try:
                    imu = self.vehicle.handle(msg, now)
                except Exception:  # a message we do not understand must never stop the link
                    self.vehicle.bad += 1
                    log.exception("could not handle %s", msg.get_type())
                    continue
                ours = msg.get_srcSystem() == self.vehicle.system_id
            if imu is not None:
                self.pub_imu.put(imu)
            if was is False and msg.get_type() == "HEARTBEAT" and ours:
                log.warning("heartbeat back: telemetry resumes (the mode is the autopilot's: nothing "
                            "is re-entered by this driver)")
            if ours and msg.get_type() == "COMMAND_ACK":
                ack = self._acks.get(msg.command)
                if ack is not None and msg.result != mavlink.MAV_RESULT_IN_PROGRESS:
                    ack.result = msg.result
                    ack.event.set()

    def _stream(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        nxt = time.monotonic()
        while not self.node.stopped:
            now = time.monotonic()
            self.send_setpoint(self.contract.command_for(now), now)
            nxt += period
            if nxt < now - period:  # descheduled for more than a period: no burst to catch up
                nxt = now
            if self.node.wait(max(0.0, nxt - time.monotonic())):
                break

    def run(self) -> None:
        threads = [threading.Thread(target=self._receive, name="mavlink-rx", daemon=True),
                   threading.Thread(target=self._stream, name="mavlink-setpoints", daemon=True)]
        for t in threads:
            t.start()
        self.node.ready()
        log.info("MAVLink vehicle driver: setpoints at %g Hz, ceiling %g m/s %g rad/s; it never arms or "
                 "changes mode by itself", self.cfg.rate_hz, self.cfg.max_speed, self.cfg.max_yaw_rate)
        next_hb = next_params = 0.0
        lost_logged = False
        while not self.node.stopped:
            now = time.monotonic()
            info = self._info(now)
            if info != self.contract.info:
                if info.not_ready != self.contract.info.not_ready:
                    log.info("vehicle %s", f"not ready: {info.not_ready}" if info.not_ready else "READY")
                self.contract.set_info(info)
            self.contract.periodic(now)
            with self._vlock:
                connected = self.vehicle.connected(now)
                missing = self.vehicle.missing_params() if connected else []
            if self.vehicle.last_heartbeat is not None and not connected and not lost_logged:
                log.warning("heartbeat lost: %s", info.not_ready)
            lost_logged = self.vehicle.last_heartbeat is not None and not connected
            if now >= next_hb:
                next_hb = now + 1.0
                self._send(self.conn.mav.heartbeat_send, mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                           mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE)
            if missing and now >= next_params:
                next_params = now + 1.0
                sysid, comp = self._target()
                for name in missing:
                    self._send(self.conn.mav.param_request_read_send, sysid, comp, name.encode(), -1)
            if self.node.wait(0.05):
                break
        for t in threads:
            t.join(1.0)
