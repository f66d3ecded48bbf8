"""``ibvs diag [SERVICE]``: every service's counters from its ``diag/<service>`` queryable."""

from __future__ import annotations

import click

from schemas import Diagnostics
from services.common.bus import BusSettings
from services.common.cli_errors import NoServer
from services.common.cli_options import bus_options
from services.common.cli_session import cli_node
from services.task_cli.cmd_keys import diagnostics_of_all
from services.task_cli.introspect import to_json


def _counter(name: str, v: float) -> str:
    """Counters carry their unit in the name (``latency_ms_p50``, ``sim_time_s``); others are counts."""
    text = f"{int(v)}" if float(v).is_integer() else f"{v:.4g}"
    for suffix, unit in (("_ms", "ms"), ("_s", "s"), ("_hz", "Hz"), ("_m", "m")):
        if name.endswith(suffix) or f"{suffix}_" in name:
            return f"{text} {unit}"
    return text


def table(d: Diagnostics, ns: str) -> list[str]:
    lines = [f"{d.service}: up {d.uptime_s:.1f} s (wall)"]
    if d.channels:
        lines.append(f"  {'key':<24} {'kind':<5} {'received':>9} {'malformed':>9} {'dropped':>8}  (counts)")
        for c in d.channels:
            key = c.key.removeprefix(ns + "/")
            lines.append(f"  {key:<24} {c.kind:<5} {c.received:>9} {c.malformed:>9} {c.dropped:>8}")
    for k, v in sorted(d.counters.items()):
        lines.append(f"  {k:<24} {_counter(k, v)}")
    return lines


@click.command("diag")
@click.argument("service", required=False)
@click.option("--json", "as_json", is_flag=True, help="One Diagnostics object per line (see `ibvs schemas`).")
@click.option("--timeout", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Wall seconds to wait for the replies.")
@bus_options
def command(service: str | None, as_json: bool, timeout: float, settings: BusSettings) -> None:
    """Counters of every service (or SERVICE): per key received / malformed / dropped, and the
    service's own (frame misses, latencies, ...). Exit 7 when no service answers."""
    with cli_node(settings) as node:
        assert node.session is not None
        diags = diagnostics_of_all(node.session, node.keys, service or "*", timeout=timeout)
    if not diags:
        who = f"`ibvs {service}`" if service else "any service"
        raise NoServer(f"no reply on {settings.keys.diag(service or '*')}: is {who} running?")
    for i, d in enumerate(diags):
        if as_json:
            click.echo(to_json(d))
        else:
            if i:
                click.echo("")
            click.echo("\n".join(table(d, settings.keys.ns)))
