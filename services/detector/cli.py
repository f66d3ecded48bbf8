"""``ibvs detector`` (the service) and ``ibvs tags`` (what the detector sees now)."""

from __future__ import annotations

import collections
import math
import threading
import time
from pathlib import Path

import click

from schemas import TAG_FAMILIES, Image, TagDetections
from services.common.bus import BusError, BusSettings
from services.common.cli_options import bus_options
from services.detector import backends


@click.command("detector")
@click.option("--family", type=click.Choice(TAG_FAMILIES), default="36h11", show_default=True,
              help="AprilTag family.")
@click.option("--backend", type=click.Choice(backends.names()), default="opencv", show_default=True,
              help="Detection library, from the backend registry with any installed plug-in (pupil needs "
                   "the 'pupil' extra: pip install 'aerial-ibvs[pupil]').")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
              help="Detection threads; 1 keeps the output a pure function of the image (lockstep).")
@click.option("--track/--no-track", default=True, show_default=True,
              help="Search a window around the previous frame's tags (same corners; see "
                   "services/detector/tracking.py), the whole frame when one was lost.")
@click.option("--defer-refresh/--no-defer-refresh", default=False, show_default=True,
              help="With --track: the periodic whole-frame search runs after the frame's tags are "
                   "published, off the loop's critical path, for one more window search per refresh "
                   "(a tag entering the view is reported one frame later). Lockstep stacks turn it on.")
@click.option("--refresh-thread/--no-refresh-thread", default=True, show_default=True,
              help="With --defer-refresh: that search runs on a thread of its own at the lowest priority "
                   "(nice 19), on the CPU the loop leaves idle, and places the window a frame later (a "
                   "tag entering the view: one more frame); the same corners, deterministic "
                   "(services/detector/tracking.py).")
@click.option("--faint/--no-faint", default=True, show_default=True,
              help="opencv backend: a frame in which no tag was found is searched again with a finer "
                   "threshold step (a faint tag: shadow or glare on it). Frames with no tag cost 1.8-3x "
                   "as much; frames with a tag are unchanged (docs/camera.md, 'Dim and noisy frames').")
@bus_options
def detector(settings: BusSettings, family: str, backend: str, threads: int, track: bool,
             defer_refresh: bool, refresh_thread: bool, faint: bool) -> None:
    """Detect AprilTags on every camera/image frame (latest only) and publish tags for each."""
    from services.detector.main import run

    try:
        run(settings, family=family, backend=backend, threads=threads, track=track,  # type: ignore[arg-type]
            defer_refresh=defer_refresh, refresh_thread=refresh_thread, faint=faint)
    except ValueError as exc:  # bad family/backend combination, pupil missing
        raise click.UsageError(str(exc)) from None
    except BusError as exc:
        raise click.ClickException(str(exc)) from None


def tag_rows(msg: TagDetections) -> list[tuple[int, str, float, float, float, float]]:
    """(id, family, centre u px, centre v px, size px, yaw deg) per tag, for the table."""
    from services.detector.detect import tag_size_px, tag_yaw

    return [(d.id, d.family, d.center.u, d.center.v, tag_size_px(d), math.degrees(tag_yaw(d)))
            for d in msg.detections]


@click.command("tags")
@click.option("--json", "as_json", is_flag=True,
              help="Print the TagDetections message (see `ibvs schemas`) instead of a table.")
@click.option("--snapshot", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the current frame with each tag outlined and labelled with its id (PNG).")
@click.option("--timeout", type=click.FloatRange(min=0.1), default=5.0, show_default=True,
              help="Seconds to wait for the detector's output.")
@bus_options
def tags(settings: BusSettings, as_json: bool, snapshot: Path | None, timeout: float) -> None:
    """Print the tags the detector sees now (id, centre, size in px); read the id to send a goal.

    Exit code 7 (like every command that cannot reach the stack) when no tags message arrives
    within --timeout.
    """
    from services.common.cli_errors import CliError, NoServer
    from services.common.cli_session import cli_node

    frames: collections.OrderedDict[int, Image] = collections.OrderedDict()
    lock = threading.Lock()

    def keep_frame(img: Image) -> None:  # zenoh's thread: only store, bounded
        with lock:
            frames[img.header.seq] = img
            while len(frames) > 8:
                frames.popitem(last=False)

    with cli_node(settings, "tags-cli") as node:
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
    if msg is None:
        raise NoServer(f"no tags message on {settings.keys.tags} within {timeout:g} s: "
                       "is `ibvs detector` running, and the camera (`ibvs sim`)?")
    if snapshot is not None:
        if frame is None:
            raise NoServer(f"no camera frame with seq {msg.header.seq} on {settings.keys.camera_image} "
                           f"within {timeout:g} s: is `ibvs sim` running?")
        try:
            _write_snapshot(snapshot, frame, msg)
        except ValueError as exc:
            raise CliError(str(exc)) from None
    if as_json:
        click.echo(msg.model_dump_json())
        if snapshot is not None:
            click.echo(f"snapshot: {snapshot}", err=True)
        return
    click.echo(f"frame seq {msg.header.seq} t={msg.header.stamp:.3f} s, "
               f"{msg.image_width}x{msg.image_height} px, {len(msg.detections)} tag(s), "
               f"detection {msg.processing_time_ms:.1f} ms")
    rows = tag_rows(msg)
    if rows:
        click.echo(f"{'id':>5}  {'centre u px':>11} {'centre v px':>11}  {'size px':>8}  {'yaw deg':>8}")
        for tid, _fam, u, v, size, yaw in rows:
            click.echo(f"{tid:>5}  {u:>11.1f} {v:>11.1f}  {size:>8.1f}  {yaw:>8.1f}")
    if snapshot is not None:
        click.echo(f"snapshot: {snapshot}")


# The names the ``ibvs`` group loads (services/task_cli/cli.py); the functions are named after
# the commands because the log lines carry the function's name.
command = detector
tags_command = tags


def _write_snapshot(path: Path, frame: Image, msg: TagDetections) -> None:
    import cv2

    from services.detector.main import BadFrame, frame_to_array
    from services.detector.snapshot import draw_snapshot

    try:
        img = draw_snapshot(frame_to_array(frame), msg.detections)
    except BadFrame as exc:
        raise ValueError(f"camera frame: {exc}") from None
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise ValueError(f"could not write {path}")
