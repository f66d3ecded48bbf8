"""``ibvs view``: serve the web console and print its URL."""

from __future__ import annotations

import asyncio
import ipaddress
import logging

import click

from services.common.bus import BusSettings
from services.common.cli_options import bus_options

log = logging.getLogger("ibvs.view")


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@click.command("view")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on. Anything but loopback lets others drive the robot (no login yet).")
@click.option("--port", type=click.IntRange(0, 65535), default=8080, show_default=True,
              help="TCP port (0: a free one; the URL printed says which).")
@click.option("--max-fps", type=click.FloatRange(min=1.0), default=30.0, show_default=True,
              help="Camera frames encoded per wall second at most (the newest frame each time).")
@click.option("--jpeg-quality", type=click.IntRange(10, 100), default=80, show_default=True,
              help="JPEG quality of the camera picture.")
@bus_options
def command(host: str, port: int, max_fps: float, jpeg_quality: int, settings: BusSettings) -> None:
    """Web console: the live camera picture with the tags, click a tag, servo, watch the errors.

    Joins the zenoh bus like `ibvs task send` and serves one page at http://HOST:PORT/. It keeps
    running when the stack goes away (the page says "no stack") and picks it up when it returns.
    """
    if not is_loopback(host):
        click.echo(f"ibvs view: warning: listening on {host}, not loopback: there is no login yet, "
                   "anyone who reaches this port can send goals to the robot", err=True)
    from services.view.server import serve

    def ready(url: str) -> None:
        click.echo(f"ibvs view: open {url} (bus {settings.endpoint}, robot {settings.robot})")

    try:
        asyncio.run(serve(settings, host, port, max_fps=max_fps, jpeg_quality=jpeg_quality, on_ready=ready))
    except OSError as exc:
        raise click.ClickException(f"cannot listen on {host}:{port}: {exc.strerror or exc}") from None
