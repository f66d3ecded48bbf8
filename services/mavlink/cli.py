"""``ibvs vehicle ...``: the MAVLink vehicle driver and the operator's commands to it.

``ibvs vehicle mavlink --connect URL`` runs the driver; ``arm``, ``disarm``, ``offboard`` (PX4),
``guided`` (ArduPilot), ``land`` and ``status`` ask it over the bus (``vehicle/command``), so the
operator needs no MAVLink link of their own. Exit codes: 0 done, 1 refused or denied (the reason
printed), 7 no driver answers.
"""

from __future__ import annotations

import logging

import click

from schemas import MAX_COMMAND_LATENCY_S
from services.common.bus import BusError, BusSettings, CallError
from services.common.cli_options import bus_options, requester_name

log = logging.getLogger("ibvs.vehicle")


@click.group("vehicle")
def vehicle() -> None:
    """An autopilot as the robot's vehicle (MAVLink: PX4 offboard, ArduPilot guided)."""


@vehicle.command("mavlink")
@click.option("--connect", "url", default="udpin://127.0.0.1:14540", show_default=True,
              help="udp://[HOST]:PORT or udpin:// (listen; udp://:14540 is every address, as MAVSDK), "
                   "udpout://HOST:PORT, tcp://HOST:PORT, serial:///dev/ttyACM0[:BAUD].")
@click.option("--rate", "rate_hz", type=click.FloatRange(10.0, 100.0), default=20.0, show_default=True,
              help="Setpoints per s (PX4 leaves offboard below 2 Hz).")
@click.option("--max-speed", type=click.FloatRange(0.01, 20.0), default=1.0, show_default=True,
              help="Ceiling, m/s (norm); robot/info takes the smaller of it and the autopilot's limits.")
@click.option("--max-yaw-rate", type=click.FloatRange(0.01, 10.0), default=1.0, show_default=True,
              help="Ceiling, rad/s; robot/info takes the smaller of it and the autopilot's.")
@click.option("--watchdog", "watchdog_s", type=click.FloatRange(0.05, 5.0), default=0.5, show_default=True,
              help="s without a fresh cmd_vel before zero velocity is sent.")
@click.option("--command-latency", "command_latency_s", type=click.FloatRange(0.0, MAX_COMMAND_LATENCY_S),
              default=0.0, show_default=True, help="s from a frame's capture until its command acts "
              "(camera, companion, autopilot), if known: robot/info tells the controller, whose stop test "
              "looks that far.")
@click.option("--system-id", type=click.IntRange(1, 255), default=None,
              help="The vehicle's MAVLink system id (default: the first autopilot heard).")
@click.option("--source-system", type=click.IntRange(1, 255), default=1, show_default=True,
              help="Our own MAVLink system id (a companion usually shares the vehicle's).")
@bus_options
def mavlink_command(url: str, rate_hz: float, max_speed: float, max_yaw_rate: float, watchdog_s: float,
                    command_latency_s: float, system_id: int | None, source_system: int,
                    settings: BusSettings) -> None:
    """Run the MAVLink vehicle driver (Node 'vehicle'). It never arms or changes mode by itself."""
    from services.common.bus import Node
    from services.mavlink.driver import DriverConfig, MavlinkDriver
    from services.mavlink.link import LinkError, mavlink, open_link, parse_url

    try:
        spec = parse_url(url)
        conn = open_link(spec, source_system=source_system,
                         source_component=mavlink.MAV_COMP_ID_ONBOARD_COMPUTER)
    except LinkError as exc:
        raise click.BadParameter(str(exc), param_hint="--connect") from None
    cfg = DriverConfig(rate_hz=rate_hz, max_speed=max_speed, max_yaw_rate=max_yaw_rate, watchdog_s=watchdog_s,
                       command_latency_s=command_latency_s, system_id=system_id, name=f"mavlink {url}"[:64])
    log.info("MAVLink on %s", spec.device)
    try:
        with Node("vehicle", settings) as node:
            MavlinkDriver(node, conn, cfg).run()
    except BusError as exc:
        raise click.ClickException(str(exc)) from None
    finally:
        conn.close()


def _ask(action: str, settings: BusSettings, timeout: float) -> None:
    from schemas import VehicleCommandReply, VehicleCommandRequest
    from services.common.cli_errors import CliError, NoServer
    from services.common.cli_session import cli_node

    with cli_node(settings) as node:
        try:
            r = node.call(node.keys.vehicle_command,
                          VehicleCommandRequest(action=action, requester=requester_name("ibvs vehicle")),
                          VehicleCommandReply, timeout=timeout)
        except CallError as exc:
            if exc.no_server:
                raise NoServer(f"no reply on {node.keys.vehicle_command}: is `ibvs vehicle mavlink` "
                               f"running?") from None
            raise CliError(str(exc)) from None
    s = r.status
    if action == "status":
        age = "never" if s.heartbeat_age_s is None else f"{s.heartbeat_age_s:.1f} s ago"
        click.echo(f"autopilot {s.autopilot or '?'} (system {s.system_id}): heartbeat {age}, mode "
                   f"{s.mode or '?'}, {'ARMED' if s.armed else 'disarmed'}, position "
                   f"{'ok' if s.position_ok else 'none'}, setpoints {s.setpoint_hz:.0f} Hz; link: "
                   f"{s.received} received, {s.drops} lost, {s.foreign} foreign, {s.bad} bad")
        click.echo("ready for a goal" if not s.not_ready else f"not ready: {s.not_ready}")
        if not s.connected:
            raise CliError("no heartbeat from the autopilot", 1)
        return
    if not r.ok:
        raise CliError(r.message, 1)
    click.echo(f"{r.message} (mode {r.status.mode}, {'ARMED' if r.status.armed else 'disarmed'})")


def _operator(action: str, doc: str) -> None:
    @click.option("--timeout", type=float, default=6.0, show_default=True, help="Wall s to wait.")
    @bus_options
    def cmd(timeout: float, settings: BusSettings) -> None:
        _ask(action, settings, timeout)

    cmd.__doc__ = doc
    vehicle.command(action)(cmd)


_operator("status", "Heartbeat age, mode, armed, setpoint rate, link quality, readiness.")
_operator("arm", "Arm the vehicle (refused without heartbeat or position estimate).")
_operator("disarm", "Disarm the vehicle.")
_operator("offboard", "PX4: enter OFFBOARD (refused unless armed and the setpoint stream runs).")
_operator("guided", "ArduPilot: enter GUIDED (refused unless armed and the setpoint stream runs).")
_operator("land", "Land (MAV_CMD_NAV_LAND): the autopilot takes over.")

command = vehicle  # what ``ibvs`` loads (services.task_cli.cli.COMMANDS)
