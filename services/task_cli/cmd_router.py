"""``ibvs router``: a zenoh router in this process."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import click

from services.common.bus import DEFAULT_ENDPOINT, ENV_ENDPOINT
from services.common.logs import setup_logging
from services.common.signals import StopOnSignals


@click.command("router")
@click.option("--endpoint", envvar=ENV_ENDPOINT, default=DEFAULT_ENDPOINT, show_default=True,
              help="Listen endpoint; port 0 picks a free port (the real one is printed).")
@click.option("--role", type=click.Choice(["onboard", "ground"]), default=None,
              help="Split deployment (docs/deploy.md): onboard listens for the ground on --link, "
                   "ground connects to it; both authenticate and apply the access-control list.")
@click.option("--secrets", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="This host's folder made by `ibvs certs` (DIR/onboard or DIR/ground).")
@click.option("--link", default=None, metavar="tls/HOST:PORT",
              help="The host-to-host TLS endpoint (onboard: listen on it; ground: connect to it).")
@click.option("--users", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Closed bus on one host: check every session's user:password against this file "
                   "(made by `ibvs up`, services/common/credentials.py) and apply the services' "
                   "access list (docs/deploy.md, \"Who may do what\").")
@click.option("--insecure", is_flag=True, envvar="IBVS_INSECURE",
              help="Ignore --users: the old open bus, with a warning (env IBVS_INSECURE: what "
                   "docker-compose.yml's IBVS_INSECURE=1 sets).")
@click.option("--log-level", envvar="IBVS_LOG_LEVEL", default="INFO", show_default=True)
def command(endpoint: str, role: str | None, secrets: Path | None, link: str | None, users: Path | None,
            insecure: bool, log_level: str) -> None:
    """Run a zenoh router; prints 'listening on <locator>' once ready."""
    setup_logging(log_level, "router")
    if insecure and role is not None:
        raise click.UsageError("--insecure opens a single-host bus: a --role router always authenticates")
    if insecure:
        logging.getLogger("ibvs.router").warning(
            "insecure (IBVS_INSECURE): no users and no access list: the bus is open to every local "
            "user and process%s", f" ({users} ignored)" if users else "")
        users = None
    stop = threading.Event()
    StopOnSignals(stop).install()  # SIGINT/SIGTERM: no lock taken in a signal handler (signals.py)
    from services.common.router import run_router
    from services.common.security import SecurityError

    try:
        if role is not None and users is not None:
            raise SecurityError("--users is for a single-host router: a --role router's users "
                                "are in --secrets")
        run_router(endpoint, stop, role=role, secrets=secrets, link=link, users=users)
    except SecurityError as exc:
        raise click.UsageError(str(exc)) from None
    except Exception as exc:
        raise click.ClickException(f"router on {endpoint}: {exc}") from None
