"""``ibvs reset``, ``ibvs state``, ``ibvs world``: the simulator's services from the shell.

Only a simulated robot has them (``RobotInfo.provides``); on a real one each says so and exits 1
instead of waiting (docs/robot.md)."""

from __future__ import annotations

import math

import click

from schemas import State, WorldInfo, WorldRequest
from services.common.bus import BusSettings, CallError
from services.common.cli_errors import EXIT_USAGE, CliError, NoServer
from services.common.cli_options import bus_options
from services.common.cli_session import cli_node
from services.common.operator import Operator, OperatorInputError, reset_request


def missing(node, capability: str, what: str) -> CliError:
    """The error for ``what`` unanswered: the robot lacks ``capability`` (exit 1, the reason), or
    nothing serves it (exit 7, the hint)."""
    from services.robot.capabilities import capability_gap, query_robot_info

    info = query_robot_info(node.session, node.keys, timeout=1.0)
    if info is not None:
        gap = capability_gap(info, capability)
        if gap is not None:
            return CliError(gap, 1)
    return NoServer(f"{what}: is `ibvs sim` running?" + ("" if info is not None else
                    " (no vehicle answers robot/info either)"))


def parse_pose4(text: str) -> tuple[float, float, float, float]:
    """``X,Y,Z,YAW_DEG`` -> (x m, y m, z m, yaw DEGREES: the operator facade's unit)."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 4:
        raise CliError(f"expected X,Y,Z,YAW_DEG (4 numbers), got {text!r}", EXIT_USAGE)
    try:
        x, y, z, yaw_deg = (float(p) for p in parts)
    except ValueError:
        raise CliError(f"expected X,Y,Z,YAW_DEG as numbers, got {text!r}", EXIT_USAGE) from None
    if not all(math.isfinite(v) for v in (x, y, z, yaw_deg)):
        raise CliError(f"non-finite number in {text!r}", EXIT_USAGE)
    return x, y, z, yaw_deg


@click.command("reset", context_settings={"ignore_unknown_options": True})
@click.argument("pose", metavar="X,Y,Z,YAW_DEG")
@bus_options
def reset_command(pose: str, settings: BusSettings) -> None:
    """Put the simulated robot at a body pose in the world (m, deg), at rest."""
    x, y, z, yaw_deg = parse_pose4(pose)
    try:
        req = reset_request(x, y, z, yaw_deg)
    except OperatorInputError as exc:
        raise CliError(str(exc), EXIT_USAGE) from None
    with cli_node(settings) as node:
        try:
            r = Operator(node.session, node.keys).reset(req, timeout=10)  # type: ignore[arg-type]
        except CallError as exc:
            if exc.no_server:
                raise missing(node, "reset", f"no reply on {node.keys.sim_reset}") from None
            raise CliError(str(exc)) from None
    if not r.ok:
        raise CliError(f"reset refused: {r.message}", 1)
    click.echo(f"reset to ({x:g}, {y:g}, {z:g}) yaw {yaw_deg:g} deg at t={r.stamp:.3f} s "
               f"(episode {r.episode})")


@click.command("state")
@click.option("--json", "as_json", is_flag=True, help="Print the State message (see `ibvs schemas`).")
@click.option("--timeout", type=float, default=3.0, show_default=True, help="Wall s to wait.")
@bus_options
def state_command(as_json: bool, timeout: float, settings: BusSettings) -> None:
    """The latest ground-truth state (world frame)."""
    with cli_node(settings) as node:
        sub = node.subscriber(node.keys.state, State, latest_only=True)
        st = sub.recv(timeout=timeout)
        if st is None:
            raise missing(node, "state", f"no state on {node.keys.state} within {timeout:g} s")
    if as_json:
        click.echo(st.model_dump_json())
        return
    p, c = st.body.position, st.camera.position
    from services.common.frames import rpy_deg

    r, pi, y = rpy_deg(st.body.orientation)
    v = st.linear_velocity
    click.echo(f"t={st.header.stamp:.3f} s  body ({p.x:+.3f}, {p.y:+.3f}, {p.z:+.3f}) m  "
               f"rpy ({r:+.1f}, {pi:+.1f}, {y:+.1f}) deg  v ({v.x:+.3f}, {v.y:+.3f}, {v.z:+.3f}) m/s  "
               f"camera ({c.x:+.3f}, {c.y:+.3f}, {c.z:+.3f}) m")


@click.command("world")
@click.option("--json", "as_json", is_flag=True, help="Print the WorldInfo message (see `ibvs schemas`).")
@bus_options
def world_command(as_json: bool, settings: BusSettings) -> None:
    """The tags in the simulated world."""
    with cli_node(settings) as node:
        try:
            w = node.call(node.keys.sim_world, WorldRequest(), WorldInfo)
        except CallError as exc:
            if exc.no_server:
                raise missing(node, "world", f"no reply on {node.keys.sim_world}") from None
            raise CliError(f"{node.keys.sim_world}: {exc}") from None
    if as_json:
        click.echo(w.model_dump_json())
        return
    for t in w.tags:
        click.echo(f"tag {t.family} id {t.id}: size {t.size:g} m at ({t.position.x:+.3f}, "
                   f"{t.position.y:+.3f}, {t.position.z:+.3f}) m, yaw {math.degrees(t.yaw):+.1f} deg")
