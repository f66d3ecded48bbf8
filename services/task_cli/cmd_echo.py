"""``ibvs echo KEY``: decode and print one stream of the namespace with its schema, like
``ros2 topic echo``. Human-readable by default (every number with the unit of its field), one
wire-model JSON object per line with ``--json``."""

from __future__ import annotations

import time

import click

from services.common.bus import BusSettings, CallError
from services.common.cli_errors import EXIT_USAGE, CliError, NoServer
from services.common.cli_options import bus_options
from services.common.cli_session import cli_node
from services.task_cli.introspect import human, known_keys, owner_hint, resolve_key, to_json

GOAL_ONLY = ("servo/feedback", "servo/result")  # published only while a goal runs: wait for one


@click.command("echo")
@click.argument("key")
@click.option("--once", is_flag=True, help="Print one message and exit.")
@click.option("-n", "count", type=click.IntRange(min=1), default=None, help="Print N messages and exit.")
@click.option("--json", "as_json", is_flag=True,
              help="One JSON object per line: the message's wire model (see `ibvs schemas`); "
                   "bytes as base64.")
@click.option("--timeout", type=click.FloatRange(min=0.0), default=None,
              help="Exit 7 when no message arrives within this many wall seconds (0: wait forever). "
                   "Default 5, except for servo/feedback and servo/result (only while a goal runs): 0.")
@click.option("--period", type=click.FloatRange(min=0.05), default=1.0, show_default=True,
              help="For keys read by a query (sim/world, servo/status, servo/params, diag/<service>): "
                   "seconds between queries.")
@bus_options
def command(key: str, once: bool, count: int | None, as_json: bool, timeout: float | None, period: float,
            settings: BusSettings) -> None:
    """Print the messages on KEY (relative to ibvs/<robot>: `tags`, `camera/info`, `servo/feedback`).

    A camera frame prints as a one-line summary, never its bytes. Ctrl-C ends it (exit 0).
    """
    n = 1 if once else count
    spec = resolve_key(settings.keys, key)
    if spec.model is None:
        raise CliError(f"unknown key {key!r}: known keys are {', '.join(known_keys())} "
                       "(`ibvs keys` lists what is live)", EXIT_USAGE)
    model = spec.model
    if timeout is None:
        timeout = 0.0 if spec.rel in GOAL_ONLY else 5.0

    def show(msg: object) -> None:
        if as_json:
            click.echo(to_json(msg))  # type: ignore[arg-type]
        else:
            if shown:
                click.echo("---")
            click.echo(human(msg))  # type: ignore[arg-type]

    shown = 0
    with cli_node(settings) as node:
        try:
            if spec.request is not None:
                while n is None or shown < n:
                    try:
                        msg = node.call(spec.key, spec.request(), model, timeout=max(timeout, 1.0))
                    except CallError as exc:
                        if exc.no_server:
                            raise NoServer(f"no reply on {spec.key}: {owner_hint(spec.rel)}") from None
                        raise CliError(f"{spec.key}: {exc}") from None
                    show(msg)
                    shown += 1
                    if n is None or shown < n:
                        time.sleep(period)
                return
            # camera frames: latest only (a slow terminal skips frames rather than queueing them)
            sub = node.subscriber(spec.key, model, latest_only=spec.rel == "camera/image", depth=1024)
            deadline = time.monotonic() + timeout if timeout > 0 else None
            while n is None or shown < n:
                msg = sub.recv(timeout=0.2)
                if msg is None:
                    if shown == 0 and deadline is not None and time.monotonic() > deadline:
                        raise NoServer(f"no message on {spec.key} within {timeout:g} s: "
                                       f"{owner_hint(spec.rel)}")
                    continue
                show(msg)
                shown += 1
        except KeyboardInterrupt:
            return
