"""``ibvs health SERVICE``: is one service of the stack up and answering? (a container health check)

- a service (sim, detector, controller, ...): its liveliness token ``alive/<service>`` exists (it
  is declared once every subscriber and queryable is) AND ``diag/<service>`` answers with that
  service's :class:`~schemas.Diagnostics`;
- ``router``: a zenoh session opens to it (the zenoh handshake, not just a TCP port) and its admin
  space answers ``@/<zid>/router`` (its zid and locators).

Exit 0 healthy, 1 not (Docker's HEALTHCHECK contract: 0 healthy, 1 unhealthy), one line either way.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass

import click
import zenoh

from schemas import Diagnostics, DiagnosticsRequest
from services.common.bus import BusError, BusSettings, CallError, Node, call, wait_for_liveliness
from services.common.cli_errors import CliError
from services.common.cli_options import bus_options

EXIT_UNHEALTHY = 1


@dataclass(frozen=True)
class Health:
    ok: bool
    detail: str


def service_health(session: zenoh.Session, settings: BusSettings, service: str, deadline: float) -> Health:
    """Liveliness token and diag reply of ``service`` (robot namespace of ``settings``), both by
    ``deadline`` (time.monotonic())."""
    keys = settings.keys
    if not wait_for_liveliness(session, keys.alive(service), max(0.1, deadline - time.monotonic())):
        return Health(False, f"no liveliness token {keys.alive(service)}")
    try:
        d = call(session, keys.diag(service), DiagnosticsRequest(), Diagnostics,
                 timeout=max(0.2, deadline - time.monotonic()))
    except CallError as exc:
        return Health(False, f"{keys.diag(service)}: {exc.reason}")
    if d.service != service:
        return Health(False, f"{keys.diag(service)} answered for service {d.service!r}")
    return Health(True, f"{service}: alive, up {d.uptime_s:.0f} s, {len(d.channels)} channels")


def router_health(session: zenoh.Session, deadline: float) -> Health:
    """The router's admin space, reached through a client session, by ``deadline``."""
    for r in session.get("@/*/router", timeout=max(0.2, deadline - time.monotonic())):
        if r.ok is None:
            continue
        try:
            info = json.loads(r.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(info, dict) and "zid" in info:
            locs = ", ".join(str(x) for x in info.get("locators", []))
            return Health(True, f"router: {info.get('zid', '?')} listening on {locs or '?'}")
    return Health(False, "the router's admin space (@/*/router) did not answer")


@click.command("health")
@click.argument("service")
@click.option("--timeout", type=float, default=3.0, show_default=True,
              help="Wall s for it all: the router, the token and the reply (a container health check "
                   "gives it less than its own timeout, so that a failure says why).")
@bus_options
def command(service: str, timeout: float, settings: BusSettings) -> None:
    """Exit 0 when SERVICE is up and answers, 1 when not (a container health check).

    SERVICE is a service name (sim, detector, controller: its alive/<service> token and
    diag/<service> reply) or `router` (the router's zenoh admin space).
    """
    if timeout <= 0:
        raise click.BadParameter("--timeout must be > 0")
    t0 = time.monotonic()
    deadline = t0 + timeout
    try:
        node = Node("health", settings, liveliness=False, handle_signals=False, wait_s=timeout)
        node.__enter__()
    except BusError as exc:
        raise CliError(f"unhealthy: {exc}", EXIT_UNHEALTHY) from None
    try:
        assert node.session is not None
        h = (router_health(node.session, deadline) if service == "router"
             else service_health(node.session, settings, service, deadline))
    finally:
        node.close()
    if not h.ok:
        raise CliError(f"unhealthy: {h.detail} (within {time.monotonic() - t0:.1f} s)", EXIT_UNHEALTHY)
    click.echo(f"healthy: {h.detail}")
