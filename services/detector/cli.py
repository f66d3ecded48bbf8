"""``ibvs detector`` (the service) and ``ibvs tags`` (what the detector sees now)."""

from __future__ import annotations

import collections
import json
import threading
import time
from pathlib import Path

import click

from schemas import TAG_FAMILIES, Image, TagDetections
from services.common.bus import BusError, BusSettings, Node
from services.common.cli_options import bus_options


@click.command("detector")
@click.option("--family", type=click.Choice(TAG_FAMILIES), default="36h11", show_default=True,
              help="AprilTag family.")
@click.option("--backend", type=click.Choice(["opencv", "pupil"]), default="opencv", show_default=True,
              help="Detection library (pupil needs the 'pupil' extra: pip install 'aerial-ibvs[pupil]').")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="Detection threads; 1 keeps the output a pure function of the image (lockstep).")
@click.option("--track/--no-track", default=True, show_default=True,
              help="Search a window around the previous frame's tags (same corners; see "
                   "services/detector/tracking.py), the whole frame when one was lost.")
@bus_options
def detector(settings: BusSettings, family: str, backend: str, threads: int, track: bool) -> None:
    """Detect AprilTags on every camera/image frame (latest only) and publish tags for each."""
    from services.detector.main import run

    try:
        run(settings, family=family, backend=backend, threads=threads, track=track)  # type: ignore[arg-type]
    except ValueError as exc:  # bad family/backend combination, pupil missing
        raise click.UsageError(str(exc)) from None
    except BusError as exc:
        raise click.ClickException(str(exc)) from None


def tag_summary(msg: TagDetections) -> dict:
    """The JSON that ``ibvs tags --json`` prints."""
    from services.detector.detect import corners_array, tag_size_px, tag_yaw

    return {
        "stamp": msg.header.stamp, "seq": msg.header.seq,
        "image_width": msg.image_width, "image_height": msg.image_height,
        "processing_time_ms": round(msg.processing_time_ms, 3), "skipped_frames": msg.skipped_frames,
        "tags": [{
            "id": d.id, "family": d.family,
            "center": [round(d.center.u, 2), round(d.center.v, 2)],
            "size_px": round(tag_size_px(d), 2),
            "yaw_deg": round(tag_yaw(d) * 180.0 / 3.141592653589793, 2),
            "corners": [[round(float(u), 2), round(float(v), 2)] for u, v in corners_array(d)],
        } for d in msg.detections],
    }


@click.command("tags")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--snapshot", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the current frame with each tag outlined and labelled with its id (PNG).")
@click.option("--timeout", type=click.FloatRange(min=0.1), default=5.0, show_default=True,
              help="Seconds to wait for the detector's output.")
@bus_options
def tags(settings: BusSettings, as_json: bool, snapshot: Path | None, timeout: float) -> None:
    """Print the tags the detector sees now (id, centre, size in px); read the id to send a goal.

    Exit code 1 when no tags message arrives within --timeout (is the detector running?).
    """
    frames: collections.OrderedDict[int, Image] = collections.OrderedDict()
    lock = threading.Lock()

    def keep_frame(img: Image) -> None:  # zenoh's thread: only store, bounded
        with lock:
            frames[img.header.seq] = img
            while len(frames) > 8:
                frames.popitem(last=False)

    try:
        with Node("tags-cli", settings, liveliness=False, handle_signals=False, wait_s=timeout) as node:
            if snapshot is not None:
                node.subscriber(node.keys.camera_image, Image, on_message=keep_frame)
            sub = node.subscriber(node.keys.tags, TagDetections, latest_only=True)
            deadline = time.monotonic() + timeout
            msg: TagDetections | None = None
            frame: Image | None = None
            while time.monotonic() < deadline:
                new = sub.recv(timeout=max(0.01, min(0.1, deadline - time.monotonic())))
                if new is not None:
                    msg = new
                if msg is None:
                    continue
                if snapshot is None:
                    break
                with lock:
                    frame = frames.get(msg.header.seq)
                if frame is not None:
                    break
    except BusError as exc:
        raise click.ClickException(str(exc)) from None
    if msg is None:
        raise click.ClickException(f"no tags message on {settings.keys.tags} within {timeout:g} s "
                                   "(is `ibvs detector` running, and the camera?)")
    if snapshot is not None:
        if frame is None:
            raise click.ClickException(f"no camera frame with seq {msg.header.seq} on "
                                       f"{settings.keys.camera_image} within {timeout:g} s")
        _write_snapshot(snapshot, frame, msg)
    summary = tag_summary(msg)
    if as_json:
        if snapshot is not None:
            summary["snapshot"] = str(snapshot)
        click.echo(json.dumps(summary))
        return
    click.echo(f"frame seq {msg.header.seq} t={msg.header.stamp:.3f} s, "
               f"{msg.image_width}x{msg.image_height}, {len(msg.detections)} tag(s)")
    if summary["tags"]:
        click.echo(f"{'id':>5}  {'centre u':>9} {'centre v':>9}  {'size px':>8}  {'yaw deg':>8}")
        for t in summary["tags"]:
            click.echo(f"{t['id']:>5}  {t['center'][0]:>9.1f} {t['center'][1]:>9.1f}  {t['size_px']:>8.1f}  "
                       f"{t['yaw_deg']:>8.1f}")
    if snapshot is not None:
        click.echo(f"snapshot: {snapshot}")


# The names the ``ibvs`` group loads (services/task_cli/cli.py); the functions are named after
# the commands because the log lines carry the function's name.
command = detector
tags_command = tags


def _write_snapshot(path: Path, frame: Image, msg: TagDetections) -> None:
    import cv2

    from services.detector.detect import draw_detections
    from services.detector.main import BadFrame, frame_to_array

    try:
        img = draw_detections(frame_to_array(frame), msg.detections)
    except BadFrame as exc:
        raise click.ClickException(f"camera frame: {exc}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise click.ClickException(f"could not write {path}")
