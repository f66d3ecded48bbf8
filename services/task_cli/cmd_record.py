"""``ibvs record``, ``ibvs export``, ``ibvs plot``: the rosbag-to-figures pipeline of thesis ch. 6.

Exit codes: 0 ok, 1 recording/reading failed (e.g. a full disk), 2 usage error, 7 no router.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from services.common.bus import BusError, BusSettings, Node
from services.common.cli_options import bus_options

EXIT_FAILED = 1
EXIT_NO_ROUTER = 7


class _ImagesParam(click.ParamType):
    name = "every-N|all|none"

    def convert(self, value, param, ctx):  # type: ignore[no-untyped-def]
        from services.task_cli.record import ImagePolicy

        try:
            return ImagePolicy.parse(value)
        except ValueError as exc:
            self.fail(str(exc), param, ctx)


def _fail(msg: str, code: int) -> None:
    click.echo(f"ibvs: error: {msg}", err=True)
    sys.exit(code)


@click.command("record")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), default=None,
              help="Stop after this many wall-clock seconds (default: until Ctrl-C / SIGTERM).")
@click.option("--images", type=_ImagesParam(), default="every-10", show_default=True,
              help="Camera frames to keep: every-N (every N-th frame), all, or none.")
@click.option("--query-timeout", type=click.FloatRange(min=0.1), default=2.0, show_default=True,
              help="Seconds to wait for sim/world and servo/status replies.")
@click.option("--raw", is_flag=True,
              help="Write the exact msgpack wire copy (bit-exact replays) instead of Foxglove channels.")
@bus_options
def record_command(out: Path, duration: float | None, images: object, query_timeout: float, raw: bool,
                   settings: BusSettings) -> None:
    """Record every key of ibvs/<robot>/** to an MCAP file (zstd) that Foxglove decodes.

    \b
    Default: camera frames as foxglove.RawImage, tags as foxglove.ImageAnnotations, ground
    truth as foxglove.FrameTransforms + SceneUpdate, every message as json with its JSON
    Schema; log time = sim time, publish time = wall clock. --raw: the msgpack wire copy
    (log time = wall clock). `ibvs plot` and `ibvs export` read both.
    Also queries sim/world (once), servo/status (at start and per new goal) and the services'
    diagnostics (every 5 s) and writes the replies on their keys, so the file is
    self-contained. Stops on Ctrl-C, SIGTERM or after --duration, or at the first failed write
    (full disk: exit 1, the part written stays readable); prints the messages per channel.
    """
    from services.task_cli.record import Recorder

    try:
        node = Node("recorder", settings, wait_s=3.0).__enter__()
    except BusError as exc:  # exit 7 and the hint, as every command (services/common/cli_errors.py)
        from services.common.cli_errors import NoServer

        raise NoServer(str(exc)) from None
    try:
        try:
            rec = Recorder(node, settings.keys, out, images=images,  # type: ignore[arg-type]
                           fmt="raw" if raw else "foxglove", query_timeout=query_timeout).start()
        except OSError as exc:
            _fail(f"cannot write {out}: {exc}", EXIT_FAILED)
        node.ready()  # alive/recorder, once the subscriber is declared
        # Tests and scripts wait for this line: the subscriber is declared.
        click.echo(f"recording {settings.keys.all} -> {out}"
                   + (f" for {duration:g} s" if duration else " (Ctrl-C to stop)"), err=False)
        sys.stdout.flush()
        deadline = None if duration is None else time.monotonic() + duration
        _wait(node, rec, deadline)
        stats = rec.stop()
    finally:
        node.close()
    _print_summary(stats)
    if rec.failed is not None:
        _fail(f"writing {out} failed: {rec.failed.strerror or rec.failed}; recording stopped after "
              f"{stats.total} messages; what reached the disk stays readable (ibvs plot/export salvage it)",
              EXIT_FAILED)


def _wait(node: Node, rec: object, deadline: float | None) -> None:
    """Until SIGINT/SIGTERM or the deadline; a live message count on a terminal."""
    from contextlib import nullcontext

    from rich.console import Console

    from services.task_cli.record import Recorder

    assert isinstance(rec, Recorder)
    console = Console(stderr=True)
    live = console.status("recording ...") if console.is_terminal else nullcontext()
    with live as status:
        while not node.stopped and not rec.failed_event.is_set():
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            rec.failed_event.wait(0.2 if left is None else min(0.2, left))
            if status is not None:
                s = rec.stats
                status.update(f"recording: {s.total} messages, {s.wall_s:.0f} s"
                              + (f", {left:.0f} s left" if left is not None else ""))


def _print_summary(stats: object) -> None:
    from rich.console import Console
    from rich.table import Table

    from services.task_cli.record import RecordStats

    assert isinstance(stats, RecordStats)
    console = Console(width=100)
    # one line whatever the path's length (scripts and tests read it): no wrapping at the width
    console.print(f"{stats.path}: {stats.total} messages in {stats.wall_s:.1f} s", soft_wrap=True)
    table = Table()
    table.add_column("channel")
    table.add_column("messages", justify="right")
    for key, n in sorted(stats.messages.items()):
        table.add_row(key, str(n))
    for key, n in sorted(stats.unknown.items()):
        table.add_row(f"{key} (unknown key, skipped)", str(n))
    for key, n in sorted(stats.malformed.items()):
        table.add_row(f"{key} (malformed, skipped)", str(n))
    console.print(table)
    extras = []
    if stats.images_skipped:
        extras.append(f"{stats.images_skipped} camera frames thinned out")
    if stats.dropped:
        extras.append(f"{stats.dropped} messages dropped (writer too slow)")
    if stats.queries_failed:
        extras.append(f"{stats.queries_failed} sim/world or servo/status queries unanswered")
    if extras:
        console.print("; ".join(extras), soft_wrap=True)


def _read(path: Path, **kw: object):  # type: ignore[no-untyped-def]
    from services.task_cli.record import read_recording

    try:
        return read_recording(path, **kw)  # type: ignore[arg-type]
    except FileNotFoundError:
        _fail(f"{path}: no such file", EXIT_FAILED)
    except Exception as exc:  # a truncated or foreign file: one line, no traceback
        _fail(f"{path}: not a readable MCAP recording ({type(exc).__name__}: {exc})", EXIT_FAILED)


@click.command("export")
@click.argument("run", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--csv", "csv_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for the CSV files (created).")
@click.option("--ros2", "ros2_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="A rosbag2 folder to write (MCAP storage, cdr, metadata.yaml; must not exist): "
                   "the ROS 2 bridge's topics and standard types (docs/ros2.md).")
@click.option("--ros1", "ros1_bag", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A ROS 1 bag to write (FILE.bag, must not exist): the --ros2 bag converted by rosbags.")
@click.option("--compressed", type=click.Choice(["jpeg", "png"]), default=None,
              help="--ros2/--ros1: the camera as sensor_msgs/CompressedImage (camera/image_raw/compressed) "
                   "instead of raw images.")
@click.option("--quality", type=int, default=None,
              help="--compressed: JPEG quality 1-100 (default 80) or PNG level 0-9 (default 3).")
def export_command(run: Path, csv_dir: Path | None, ros2_dir: Path | None, ros1_bag: Path | None,
                   compressed: str | None, quality: int | None) -> None:
    """Export a recording to one CSV per channel (dotted column names) and/or a rosbag2.

    \b
    Images: header, width and height only (no pixels). Tag detections and world tags: one row
    per detection / tag, with the frame's fields repeated (n_detections = 0 and blank
    detection.* cells for a frame without detections).
    --ros2: sensor_msgs/Image, CameraInfo, Imu, nav_msgs/Odometry, geometry_msgs/TwistStamped,
    tf2_msgs/TFMessage, ibvs_interfaces/TagDetections and Servo feedback/result, as `ibvs ros2`.
    --ros1: the same topics and types in a ROS 1 bag (rosbag info, rqt_bag, the thesis' tools).
    """
    if csv_dir is None and ros2_dir is None and ros1_bag is None:
        raise click.UsageError("give --csv DIR, --ros2 DIR and/or --ros1 FILE.bag")
    if (compressed or quality is not None) and ros2_dir is None and ros1_bag is None:
        raise click.UsageError("--compressed/--quality are for --ros2 and --ros1")
    if quality is not None and compressed is None:
        raise click.UsageError("--quality is the --compressed images' quality: give --compressed too")
    if ros1_bag is not None and ros1_bag.suffix != ".bag":
        raise click.UsageError(f"--ros1 {ros1_bag}: a ROS 1 bag's name ends in .bag")
    if compressed is not None:
        from services.ros2.convert import compression

        try:
            compression(compressed, quality)
        except ValueError as exc:
            raise click.UsageError(str(exc)) from None
    rec = _read(run)
    if csv_dir is not None:
        from services.task_cli.record import export_csv

        files = export_csv(rec, csv_dir)
        for topic, path in files.items():
            click.echo(f"{path}  ({len(rec.topics[topic])} messages)")
    if ros2_dir is not None:
        _export_ros(rec, ros2_dir, 2, compressed, quality)
    if ros1_bag is not None:
        _export_ros(rec, ros1_bag, 1, compressed, quality)


def _export_ros(rec: object, out: Path, version: int, compressed: str | None, quality: int | None) -> None:
    from services.ros2.bag import write_bag, write_bag1

    if out.exists():
        _fail(f"{out} exists: a {'rosbag2 folder' if version == 2 else 'ROS 1 bag'} is written anew",
              EXIT_FAILED)
    items = sorted(((e.log_time_ns, rec.suffix(topic), e.msg) for topic, entries in rec  # type: ignore[attr-defined]
                    for e in entries), key=lambda x: x[0])
    robot = rec.namespace.rsplit("/", 1)[-1] or "uav"  # type: ignore[attr-defined]
    try:
        stats = (write_bag if version == 2 else write_bag1)(out, robot, items, compressed, quality)
    except OSError as exc:
        _fail(f"writing {out} failed: {exc}", EXIT_FAILED)
    for topic, n in sorted(stats.messages.items()):
        click.echo(f"{out}  {topic}  {stats.types[topic]}  ({n} messages)")


@click.command("plot")
@click.argument("run", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("-o", "--output", "output", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="PNG to write.")
@click.option("--title", default=None, help="Figure title (default: the recording's name).")
def plot_command(run: Path, output: Path, title: str | None) -> None:
    """Plot the thesis' Figure 6.1/6.2 panels from a recording (headless).

    \b
    (a) feature errors, (b) error norm (log), (c) commanded velocities (body), (d) camera position
    vs desired (world), (e) achieved velocities (ground truth, body), (f) roll/pitch/yaw; against
    sim time, t = 0 at goal acceptance when known.
    """
    from services.task_cli.plot import plot_recording

    rec = _read(run, decode_images=False)
    panels = plot_recording(rec, output, title=title)
    click.echo(f"{output}  (panels: {', '.join(panels) if panels else 'none: no data'})")
