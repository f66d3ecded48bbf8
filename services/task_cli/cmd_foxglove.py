"""``ibvs foxglove``: the robot, live, in Foxglove (a Foxglove WebSocket server on the bus).

Exit codes: 0 stopped by Ctrl-C/SIGTERM, 1 the port cannot be bound, 7 no router.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from services.common.bus import BusError, BusSettings, Node
from services.common.cli_options import bus_options
from services.common.logs import exit_without_finalizing

EXIT_FAILED = 1
EXIT_NO_ROUTER = 7


@click.command("foxglove")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to listen on.")
@click.option("--port", type=click.IntRange(0, 65535), default=8765, show_default=True,
              help="WebSocket port (0: a free one, printed).")
@click.option("--backlog", type=click.IntRange(min=1), default=32, show_default=True,
              help="Messages queued per client before the oldest is dropped (slow clients get the "
                   "newest data).")
@click.option("--write-layout", "layout_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the Foxglove layout for this robot (camera, 3D, Figure 6.1 plots, parameters, "
                   "services) to this file and exit.")
@click.option("--features", default="moments", show_default=True,
              help="With --write-layout: the feature set whose errors plot (a) shows ('moments', 'points').")
@bus_options
def command(host: str, port: int, backlog: int, layout_file: Path | None, features: str,
            settings: BusSettings) -> None:
    """Serve ibvs/<robot> to Foxglove: open ws://HOST:PORT in Foxglove (or Lichtblick).

    \b
    Channels as in `ibvs record` (camera image + calibration + tag annotations, transforms and
    3D scene, every message as json); log time = sim time. Services: <ns>/servo/goal
    {tag_id, depth, x, y, yaw (deg)}, <ns>/servo/cancel, <ns>/sim/reset. Parameters panel: the
    controller's servo/params (validated by the controller). Listens to a key only while a
    client watches a channel made from it.
    """
    if layout_file is not None:
        from services.controller.featureset import feature_set_names
        from services.foxglove.layout import layout_json

        if features not in feature_set_names():
            raise click.BadParameter(f"{features!r}: one of {', '.join(feature_set_names())}",
                                     param_hint="--features")
        layout_file.write_text(layout_json(settings.keys.ns, features))
        click.echo(f"{layout_file}: Foxglove layout for {settings.keys.ns} (Foxglove: Layouts, Import)")
        return
    from services.foxglove.live import FoxgloveBridge

    try:
        node = Node("foxglove", settings, wait_s=3.0).__enter__()
    except BusError as exc:
        click.echo(f"ibvs: error: {exc}", err=True)
        sys.exit(EXIT_NO_ROUTER)
    try:
        try:
            bridge = FoxgloveBridge(node, host, port, backlog=backlog).start()
        except Exception as exc:  # the SDK raises RuntimeError for a port in use
            click.echo(f"ibvs: error: cannot serve on {host}:{port}: {exc}", err=True)
            sys.exit(EXIT_FAILED)
        node.ready()
        # Tests and scripts wait for this line.
        click.echo(f"foxglove server on ws://{host}:{bridge.port} ({settings.keys.all}); Ctrl-C to stop")
        sys.stdout.flush()
        try:
            while not node.stopped:
                node.wait(0.5)
        finally:
            bridge.close()
    finally:
        node.close()
    # The SDK's runtime threads outlive stop(); a log record from one of them during interpreter
    # finalization aborts the process (SIGABRT after "Shutdown complete"), so skip finalization.
    exit_without_finalizing(0)
