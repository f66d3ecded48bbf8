"""``ibvs camera``: a real camera (or a video file, a stream, a folder of images) as the robot's
camera (docs/camera.md)."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import click

from services.common.bus import BusError, BusSettings
from services.common.cli_options import bus_options

log = logging.getLogger("ibvs.camera")

FIRST_FRAME_TIMEOUT_S = 10.0  # a file or folder that gives no frame within this is an error


def _rate(value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"{value}: expected a rate > 0 Hz", param_hint="--rate")
    return value


def run_camera(settings: BusSettings, source: str, calibration: Path | None, rate: float | None,
               mount: str | None, loop: bool, stats_period: float, speed: float = 1.0) -> int:
    """Open the source, check it against the calibration, serve it until it ends; the exit code.
    ``speed`` scales a file's own rate (``ibvs replay VIDEO``)."""
    import cv2

    from services.camera.calibration import HOW_TO_CALIBRATE, CalibrationError, camera_info, load_calibration
    from services.camera.calibration import parse_mount as parse_mount_text
    from services.camera.capture import Capture
    from services.camera.service import CameraService, ServiceConfig
    from services.camera.source import SourceError, classify, open_reader
    from services.common.bus import Node

    # one thread: a frame's conversion to gray is ~0.2 ms, and OpenCV's pool spins on the other
    # cores after it (as in the sim: services/sim/cli.py)
    cv2.setNumThreads(1)
    if calibration is None:
        raise click.UsageError(f"a camera needs its calibration (--calibration FILE): the controller "
                               f"cannot servo on a guessed focal length; {HOW_TO_CALIBRATE}")
    try:
        cal = load_calibration(calibration)
        mount_pose = parse_mount_text(mount) if mount is not None else None
    except (CalibrationError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    try:
        src = classify(source)
    except SourceError as exc:
        raise click.ClickException(str(exc)) from None
    if src.live and loop:
        log.warning("--loop is for files and folders; %s is live: ignored", src.text)
    rate_hz = rate
    if not src.live and rate is None:
        if src.kind == "folder":
            from services.camera.source import FOLDER_RATE_HZ
            rate_hz = FOLDER_RATE_HZ
        else:
            try:
                probe = open_reader(src)
            except SourceError as exc:
                raise click.ClickException(str(exc)) from None
            rate_hz = probe.fps or 30.0
            probe.close()
    if rate_hz is not None and speed != 1.0:
        rate_hz *= speed
    capture = Capture(src, rate_hz=rate_hz, loop=loop and not src.live,
                      check=lambda w, h: cal.size_error(w, h))
    state = {"info": None}

    def info():
        fps = capture.fps or rate_hz or 30.0
        if state["info"] is None or state["info"].rate_hz != fps:
            state["info"] = camera_info(cal, mount=mount_pose, rate_hz=fps)
        return state["info"]

    try:
        info()  # a calibration the wire refuses fails here, before anything starts
    except (CalibrationError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    log.info("camera %s (%s) with calibration %s: %dx%d px, fx %.1f fy %.1f, %s; %s", src.text, src.kind,
             calibration, cal.width, cal.height, cal.fx, cal.fy,
             f"{rate_hz:g} Hz" if rate_hz else "as the device delivers",
             "looping" if loop and not src.live else "once" if not src.live else "reopened when lost")
    try:
        with Node("camera", settings) as node:
            capture.start()
            try:
                if not src.live and not capture.wait_first(FIRST_FRAME_TIMEOUT_S) and not node.stopped:
                    raise click.ClickException(capture.error or f"{src.text}: no frame within "
                                               f"{FIRST_FRAME_TIMEOUT_S:g} s")
                if capture.state == "failed":
                    raise click.ClickException(capture.error or "capture failed")
                cfg = ServiceConfig(publish_rate_hz=rate, stats_period_s=max(0.1, stats_period))
                svc = CameraService(node, capture, info, cfg)
                code = svc.run()
            finally:
                capture.stop()
    except BusError as exc:
        raise click.ClickException(str(exc)) from None
    if code != 0:
        raise click.ClickException(capture.error or "capture failed")
    return code


@click.command("camera")
@click.option("--source", required=True, metavar="SRC",
              help="A V4L2 device (/dev/video0 or its index 0), a video file, an rtsp:// or http:// "
                   "URL, or a folder of images (read in name order).")
@click.option("--calibration", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="ROS camera_info YAML or OpenCV FileStorage YAML/XML (required: docs/camera.md says "
                   "how to make one).")
@click.option("--rate", type=float, default=None,
              help="Frames per second. Files: read at this pace [default: the file's own]; folders "
                   "[default: 10]; live sources: asked of the device and the most published "
                   "[default: as they come].")
@click.option("--mount", default=None, metavar="X,Y,Z,ROLL,PITCH,YAW_DEG",
              help="Camera optical frame in the body frame (m, deg; R = Rz Ry Rx) [default: the "
                   "calibration file's mount section, else the sim's downward mount "
                   "0,0,-0.035,180,0,-90].")
@click.option("--loop", is_flag=True,
              help="A file or folder starts over at its end (default: the camera stops there).")
@click.option("--stats-period", type=float, default=10.0, show_default=True,
              help="Wall s between stats log lines.")
@bus_options
def command(settings: BusSettings, source: str, calibration: Path | None, rate: float | None,
            mount: str | None, loop: bool, stats_period: float) -> None:
    """Publish a camera's frames (mono8, CLOCK_MONOTONIC stamps) and camera/info as the robot's camera."""
    run_camera(settings, source, calibration, _rate(rate), mount, loop, stats_period)
