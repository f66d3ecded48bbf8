"""``ibvs replay``: a recording (or a video) as the robot's camera, or compared with today's detector."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from services.common.bus import BusError, BusSettings
from services.common.cli_options import bus_options


@click.command("replay")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--calibration", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A video's calibration (required for a video); for a recording it replaces the "
                   "recorded camera/info.")
@click.option("--speed", type=float, default=1.0, show_default=True,
              help="Playback speed: 2 plays twice as fast as recorded.")
@click.option("--mount", default=None, metavar="X,Y,Z,ROLL,PITCH,YAW_DEG",
              help="A video's camera mount (see `ibvs camera --help`).")
@click.option("--compare", is_flag=True,
              help="Publish nothing: run today's detector and features on the recorded frames and "
                   "print how they differ from the recorded tags and feedback.")
@click.option("--json", "as_json", is_flag=True, help="With --compare: the figures as JSON.")
@click.option("--family", default="36h11", show_default=True, help="With --compare: the tag family.")
@bus_options
def command(settings: BusSettings, source: Path, calibration: Path | None, speed: float, mount: str | None,
            compare: bool, as_json: bool, family: str) -> None:
    """Play RECORDING.mcap (camera/image, camera/info, imu) or VIDEO --calibration FILE as the
    robot's camera (alive/camera; no vehicle) at the recorded speed x --speed."""
    if not (math.isfinite(speed) and speed > 0):
        raise click.BadParameter(f"{speed}: expected > 0", param_hint="--speed")
    if source.suffix.lower() != ".mcap":
        if compare:
            raise click.UsageError("--compare needs a recording (.mcap) with tags: a video holds frames only")
        from services.camera.cli import run_camera

        run_camera(settings, str(source), calibration, None, mount, False, 10.0, speed=speed)
        return
    from services.task_cli import replay
    from services.task_cli.mcap_reader import read_recording

    try:
        rec = read_recording(source)
    except Exception as exc:  # not MCAP, cut before its first chunk
        raise click.ClickException(f"{source}: cannot read it as a recording: {exc}") from None
    info = None
    if calibration is not None:
        from services.camera.calibration import CalibrationError, camera_info, load_calibration

        try:
            info = camera_info(load_calibration(calibration))
        except CalibrationError as exc:
            raise click.ClickException(str(exc)) from None
    if compare:
        summary = replay.compare(rec, info=info, family=family).summary()
        summary["recording"] = str(source)
        click.echo(json.dumps(summary, indent=2) if as_json else "\n".join(replay.format_comparison(summary)))
        return
    try:
        items = replay.playlist(rec)
    except ValueError as exc:
        raise click.ClickException(str(exc)) from None
    info = info or replay.recorded_info(rec)
    if info is None:
        raise click.ClickException(f"{source}: no camera/info recorded: give its --calibration FILE")
    from services.common.bus import Node

    try:
        with Node("camera", settings) as node:
            stats = replay.play(node, items, info, speed=speed)
            node.log.info("replayed %s: %d frames, %d imu, %d camera/info changes", source, stats.images,
                          stats.imu, stats.infos)
    except BusError as exc:
        raise click.ClickException(str(exc)) from None
