"""``ibvs keys``: what is live in the namespace, like ``ros2 topic list -v`` plus the services.

- streams: every sample seen on ``ibvs/<robot>/**`` during ``--duration`` (key, model, rate, last stamp);
- queryables: what the router's admin space lists under ``@/<router>/router/queryable/ibvs/<robot>/**``
  (every process's, ``servo/goal`` included; ``ibvs router`` enables the admin space), named after
  the service whose ``diag/<service>`` reply lists it as a ``serve`` channel;
- liveliness: the ``alive/<service>`` tokens (which services are up).
"""

from __future__ import annotations

import threading
import time

import click
import zenoh

from schemas import DecodeError, Diagnostics, Keys, decode
from schemas.tools import KeyEntry
from services.common.bus import BusSettings
from services.common.cli_errors import NoServer
from services.common.cli_options import bus_options
from services.common.cli_session import cli_node
from services.task_cli.introspect import model_for_sample, raw_stamp


def diagnostics_of_all(session: zenoh.Session, keys: Keys, service: str = "*",
                       timeout: float = 2.0) -> list[Diagnostics]:
    """Every ``diag/<service>`` reply (``*``: all services), sorted by service."""
    out: list[Diagnostics] = []
    for r in session.get(keys.diag(service), consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
        if r.ok is None:
            continue
        try:
            out.append(decode(r.ok.payload.to_bytes(), Diagnostics))
        except DecodeError:
            continue
    return sorted(out, key=lambda d: d.service)


def alive_services(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> list[str]:
    prefix = keys.alive("")
    replies = session.liveliness().get(keys.alive("*"), timeout=timeout)
    names = {str(r.ok.key_expr)[len(prefix):] for r in replies if r.ok is not None}
    return sorted(names)


def router_queryables(session: zenoh.Session, keys: Keys, timeout: float = 1.0) -> set[str]:
    """Absolute keys of the queryables the router knows under ``ibvs/<robot>/`` (empty when its
    admin space is off)."""
    out = set()
    for r in session.get(f"@/*/router/queryable/{keys.ns}/**", timeout=timeout):
        if r.ok is not None:
            k = str(r.ok.key_expr)
            i = k.find(f"/router/queryable/{keys.ns}/")
            if i >= 0:
                out.add(k[i + len("/router/queryable/"):])
    return out


def collect(session: zenoh.Session, keys: Keys, duration_s: float) -> list[KeyEntry]:
    seen: dict[str, list] = {}  # key -> [count, t_first, t_last, last payload]
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:  # zenoh's thread: only record
        now = time.monotonic()
        key = str(sample.key_expr)
        with lock:
            e = seen.setdefault(key, [0, now, now, b""])
            e[0] += 1
            e[2] = now
            e[3] = sample.payload

    sub = session.declare_subscriber(keys.all, on_sample)
    time.sleep(duration_s)
    sub.undeclare()
    ns = keys.ns + "/"
    entries: list[KeyEntry] = []
    with lock:
        items = sorted(seen.items())
    for key, (n, t0, t1, payload) in items:
        model = model_for_sample(keys, key)
        stamp = raw_stamp(payload.to_bytes()) if payload else None
        entries.append(KeyEntry(key=key.removeprefix(ns), kind="stream",
                                type=model.__name__ if model else None,
                                count=n, rate_hz=(n - 1) / (t1 - t0) if n > 1 and t1 > t0 else None,
                                last_stamp=stamp if stamp is not None and stamp >= 0 else None))
    served: dict[str, str | None] = {}
    for d in diagnostics_of_all(session, keys):
        for ch in d.channels:
            if ch.kind == "serve":
                served[ch.key] = d.service
    for key in router_queryables(session, keys):
        served.setdefault(key, None)
    if keys.servo_goal in served and served[keys.servo_goal] is None and keys.servo_cancel in served:
        served[keys.servo_goal] = served[keys.servo_cancel]  # the goal stream's inbox is no diag channel
    for key, svc in sorted(served.items(), key=lambda kv: (kv[1] or "~", kv[0])):
        entries.append(KeyEntry(key=key.removeprefix(ns), kind="queryable", service=svc))
    for svc in alive_services(session, keys):
        entries.append(KeyEntry(key=keys.alive(svc).removeprefix(ns), kind="liveliness", service=svc))
    return entries


@click.command("keys")
@click.option("--duration", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Wall seconds to listen for streams.")
@click.option("--json", "as_json", is_flag=True,
              help="One JSON list of KeyEntry objects (see `ibvs schemas`).")
@bus_options
def command(duration: float, as_json: bool, settings: BusSettings) -> None:
    """The live keys of ibvs/<robot>: streams seen, queryables answering, services up.
    Exit 7 when nothing at all is there."""
    with cli_node(settings) as node:
        assert node.session is not None
        entries = collect(node.session, node.keys, duration)
    if not entries:
        raise NoServer(f"nothing live under {settings.keys.ns}/ in {duration:g} s")
    if as_json:
        click.echo("[" + ", ".join(e.model_dump_json() for e in entries) + "]")
        return
    ns = settings.keys.ns
    streams = [e for e in entries if e.kind == "stream"]
    click.echo(f"streams under {ns}/ ({duration:g} s):")
    click.echo(f"  {'key':<18} {'type':<15} {'rate':>11} {'count':>6}  {'last stamp':>12}")
    for e in streams:
        rate = f"{e.rate_hz:.1f} Hz" if e.rate_hz is not None else "-"
        stamp = f"{e.last_stamp:.3f} s" if e.last_stamp is not None else "-"
        click.echo(f"  {e.key:<18} {e.type or '?':<15} {rate:>11} {e.count:>6}  {stamp:>12}")
    if not streams:
        click.echo("  (none)")
    click.echo("queryables:")
    for e in entries:
        if e.kind == "queryable":
            click.echo(f"  {e.key:<18} served by {e.service or '? (not in any diag reply)'}")
    alive = [e.service for e in entries if e.kind == "liveliness"]
    click.echo(f"services up (alive/<service>): {', '.join(a or '?' for a in alive) if alive else 'none'}")
