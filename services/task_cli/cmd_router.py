"""``ibvs router``: a zenoh router in this process."""

from __future__ import annotations

import signal
import threading

import click

from services.common.bus import DEFAULT_ENDPOINT, ENV_ENDPOINT
from services.common.logs import setup_logging


@click.command("router")
@click.option("--endpoint", envvar=ENV_ENDPOINT, default=DEFAULT_ENDPOINT, show_default=True,
              help="Listen endpoint; port 0 picks a free port (the real one is printed).")
@click.option("--log-level", envvar="IBVS_LOG_LEVEL", default="INFO", show_default=True)
def command(endpoint: str, log_level: str) -> None:
    """Run a zenoh router; prints 'listening on <locator>' once ready."""
    setup_logging(log_level, "router")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    from services.common.router import run_router

    try:
        run_router(endpoint, stop)
    except Exception as exc:
        raise click.ClickException(f"router on {endpoint}: {exc}") from None
