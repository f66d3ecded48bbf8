"""``ibvs record`` / ``ibvs export`` / ``ibvs plot`` against a real router.

A synthetic flight (the thesis' large-displacement case, exponentially converging) is published
on every channel of ``topic_models()``; the test itself serves ``sim/world`` and ``servo/status``.
"""

from __future__ import annotations

import csv
import math
import struct
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.reader import make_reader
from record_testing import (
    GOAL,
    GOAL_ID,
    RATE_HZ,
    T_ACCEPT,
    WORLD,
    Flight,
    publish_flight,
    serve_world_and_status,
    wait_line,
)

from schemas import (
    GoalAccepted,
    Header,
    Pose,
    State,
    Twist,
    Vector3,
    encode,
)
from schemas.keys import topic_models
from services.common.bus import Node
from services.task_cli.cli import main as ibvs_main
from services.task_cli.plot import PANELS, plot_recording
from services.task_cli.record import ImagePolicy, Recorder, read_recording


def _mcap_channels(path: Path) -> dict[str, tuple[str, str, str, int]]:
    """topic -> (schema name, schema encoding, message encoding, message count), from the summary."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    out = {}
    for cid, ch in summary.channels.items():
        sch = summary.schemas[ch.schema_id]
        out[ch.topic] = (sch.name, sch.encoding, ch.message_encoding,
                         summary.statistics.channel_message_counts.get(cid, 0))
    return out


def _expected(fl: Flight, every: int) -> dict[str, int]:
    exp = dict(fl.sent)
    exp["camera/image"] = 0 if every == 0 else math.ceil(fl.images / every)
    exp["servo/status"] = 2  # at start (idle) + on the first feedback of the new goal
    exp["sim/world"] = 1
    return exp


# -- tests ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["foxglove", "raw"])
def test_record_cli_export_plot(node: Node, spawn, tmp_path: Path, kind: str) -> None:  # type: ignore[no-untyped-def]
    """Both kinds of recording (default Foxglove channels, --raw msgpack) read back the same."""
    status = serve_world_and_status(node)
    out = tmp_path / "run.mcap"
    proc = spawn("record", str(out), "--duration", "3", "--images", "every-7",
                 *(["--raw"] if kind == "raw" else []))
    wait_line(spawn, proc, "recording ")
    time.sleep(0.3)  # the subscription travels to the router
    fl = publish_flight(node, 160, status=status)
    assert proc.wait(15) == 0, spawn.log_of(proc)
    log = spawn.log_of(proc)

    chans = _mcap_channels(out)
    ns = node.keys.ns
    exp = _expected(fl, 7)
    models = topic_models()
    derived = {"foxglove/calibration": ("foxglove.CameraCalibration", exp["camera/info"]),
               "foxglove/annotations": ("foxglove.ImageAnnotations", exp["tags"]),
               "foxglove/tf": ("foxglove.FrameTransforms", exp["state"])}
    if kind == "raw":
        assert set(chans) == {f"{ns}/{s}" for s in models}, chans.keys()
    else:
        assert set(chans) == {f"{ns}/{s}" for s in [*models, *derived, "foxglove/scene"]}, chans.keys()
        for suffix, (name, n) in derived.items():
            assert chans[f"{ns}/{suffix}"] == (name, "protobuf", "protobuf", n), suffix
        # one scene per sim second of state (8 s of flight) plus one for the world
        assert 8 <= chans[f"{ns}/foxglove/scene"][3] <= 10
    for suffix, model in models.items():
        name, enc, menc, n = chans[f"{ns}/{suffix}"]
        if kind == "raw":
            assert (name, enc, menc) == (model.__name__, "jsonschema", "msgpack"), suffix
        elif suffix == "camera/image":
            assert (name, enc, menc) == ("foxglove.RawImage", "protobuf", "protobuf")
        else:
            assert (name, enc, menc) == (model.__name__, "jsonschema", "json"), suffix
        assert n == exp[suffix], (suffix, n, exp[suffix], log)
    assert "servo/feedback" in log and str(exp["servo/feedback"]) in log  # the summary table

    rec = read_recording(out)
    assert rec.kind == kind and not rec.undecodable
    assert rec.counts() == {f"{ns}/{s}": n for s, n in exp.items()}
    assert [im.header.seq for im in rec.messages("camera/image")] == list(range(0, 160, 7))
    assert rec.messages("camera/image")[1].data == bytes((7 + j) % 256 for j in range(32 * 24))
    st = rec.messages("servo/status")
    assert [s.active for s in st] == [False, True] and st[1].goal == GOAL
    assert rec.messages("sim/world") == [WORLD]
    # log times are wall-clock ns, sim stamps inside the payloads
    assert all(abs(e.log_time_ns / 1e9 - time.time()) < 120 for e in rec.get("state"))
    assert rec.messages("state")[-1].header.stamp == pytest.approx(159 / RATE_HZ)

    # export
    csv_dir = tmp_path / "csv"
    r = CliRunner().invoke(ibvs_main, ["export", str(out), "--csv", str(csv_dir)])
    assert r.exit_code == 0, r.output
    files = {p.name for p in csv_dir.glob("*.csv")}
    assert files == {s.replace("/", "_") + ".csv" for s in models}
    with (csv_dir / "camera_image.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == exp["camera/image"]
    assert list(rows[0]) == ["log_time_ns", "header.stamp", "header.seq", "header.frame_id", "width",
                             "height"]
    with (csv_dir / "tags.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == fl.sent["tags"]  # one detection or one blank row per frame here
    assert sum(1 for row in rows if row["detection.id"] != "") == fl.detections
    for col in ("header.stamp", "header.seq", "n_detections", "detection.corners.3.v", "detection.center.u"):
        assert col in rows[0], col
    with (csv_dir / "servo_feedback.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == fl.sent["servo/feedback"]
    for col in ("stamp", "error.xn", "error.theta", "error_norm", "command.linear.x", "command.header.stamp"):
        assert col in rows[0], col
    with (csv_dir / "servo_status.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert "goal.pose.position.z" in rows[1] and float(rows[1]["goal.pose.position.z"]) == 1.0

    # plot through the CLI, and the panel list through the API
    png = tmp_path / "fig.png"
    r = CliRunner().invoke(ibvs_main, ["plot", str(out), "-o", str(png), "--title", "synthetic large"])
    assert r.exit_code == 0, r.output
    for p in PANELS:
        assert p in r.output
    _assert_png(png)
    png2 = tmp_path / "fig2.png"
    assert plot_recording(read_recording(out, decode_images=False), png2) == list(PANELS)
    _assert_png(png2)


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = struct.unpack(">II", data[16:24])
    assert w > 800 and h > 600 and len(data) > 50_000, (w, h, len(data))


def test_recorder_in_process_malformed_unknown_and_thinning(node: Node, tmp_path: Path) -> None:
    status = serve_world_and_status(node)
    out = tmp_path / "inproc.mcap"
    assert node.session is not None
    with Node("rec", node.settings, liveliness=False, handle_signals=False, wait_s=5) as rnode:
        rec = Recorder(rnode, rnode.keys, out, images="none").start()
        time.sleep(0.3)
        ns = node.keys.ns
        node.session.put(f"{ns}/imu", b"\xc1not msgpack")  # malformed on a known key
        node.session.put(f"{ns}/state", encode(Twist(header=Header(stamp=0.0, seq=0))))  # wrong model
        node.session.put(f"{ns}/some/other/key", encode(Twist(header=Header(stamp=0.0, seq=0))))
        fl = publish_flight(node, 40, status=status)
        rec.write("servo/accepted", GoalAccepted(goal_id=GOAL_ID, stamp=T_ACCEPT))
        exp = _expected(fl, 0)
        key = {s: f"{ns}/{s}" for s in exp}
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(rec.stats.messages.get(key[s], 0) < n
                                                  for s, n in exp.items()):
            time.sleep(0.05)
        stats = rec.stop()
        assert rec.stop() is stats  # idempotent
    assert stats.malformed == {f"{ns}/imu": 1, f"{ns}/state": 1}
    assert stats.unknown == {f"{ns}/some/other/key": 1}
    assert stats.images_skipped == fl.images
    for s, n in exp.items():
        assert stats.messages[key[s]] == n, s
    r = read_recording(out)
    assert r.messages("camera/image") == []
    assert r.messages("servo/accepted") == [GoalAccepted(goal_id=GOAL_ID, stamp=T_ACCEPT)]
    assert r.schemas[f"{ns}/servo/accepted"] == "GoalAccepted"
    assert r.metadata["ibvs"]["robot"] == node.keys.robot
    assert r.metadata["ibvs"]["images"] == "none"


def test_record_sigterm_and_no_servers(node: Node, spawn, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """No sim, no controller: the queries fail, the streams are still recorded; SIGTERM ends it
    with a valid file and exit 0."""
    out = tmp_path / "term.mcap"
    proc = spawn("record", str(out), "--images", "all", "--query-timeout", "0.3")
    wait_line(spawn, proc, "recording ")
    time.sleep(0.3)
    fl = publish_flight(node, 10)
    time.sleep(0.5)
    proc.terminate()
    assert proc.wait(10) == 0, spawn.log_of(proc)
    chans = _mcap_channels(out)
    ns = node.keys.ns
    assert chans[f"{ns}/camera/image"][3] == fl.images
    assert chans[f"{ns}/state"][3] == fl.sent["state"]
    assert chans[f"{ns}/sim/world"][3] == 0 and chans[f"{ns}/servo/status"][3] == 0


def test_plot_partial_recording(node: Node, tmp_path: Path) -> None:
    """Only ground truth (no controller, no world): the ground-truth panels are drawn, the others
    say what is missing, nothing raises."""
    out = tmp_path / "gt.mcap"
    with Recorder(node, node.keys, out, images="none", query_timeout=0.3, flush_s=0.05) as rec:
        time.sleep(0.3)
        pub = node.publisher(node.keys.state, State)
        for i in range(20):
            pub.put(State(header=Header(stamp=i * 0.05, seq=i), body=Pose(), linear_velocity=Vector3(x=0.1),
                          angular_velocity=Vector3(), camera=Pose(position=Vector3(z=1.0))))
            time.sleep(0.02)  # several chunks (flush_s), for the truncation check below
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and rec.stats.messages.get(node.keys.state, 0) < 20:
            time.sleep(0.05)
    panels = plot_recording(read_recording(out), tmp_path / "gt.png")
    assert panels == ["position", "achieved_velocity", "attitude"]
    assert (tmp_path / "gt.png").stat().st_size > 10_000

    # a recorder killed mid-way leaves no summary: the complete chunks are still read
    cut = tmp_path / "cut.mcap"
    data = out.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    r = read_recording(cut)
    assert r.truncated and 0 < len(r.messages("state")) <= 20
    assert [s.header.seq for s in r.messages("state")] == list(range(len(r.messages("state"))))


def test_record_no_router(tmp_path: Path) -> None:
    r = CliRunner().invoke(ibvs_main, ["record", str(tmp_path / "x.mcap"), "--endpoint", "tcp/127.0.0.1:9"])
    assert r.exit_code == 7 and "no zenoh router" in r.output, r.output


def test_image_policy_parse() -> None:
    assert ImagePolicy.parse("all").every == 1 and ImagePolicy.parse("none").every == 0
    p = ImagePolicy.parse("every-3")
    assert [i for i in range(7) if p.keep(i)] == [0, 3, 6] and str(p) == "every-3"
    for bad in ("every-0", "every-x", "some"):
        with pytest.raises(ValueError):
            ImagePolicy.parse(bad)
    r = CliRunner().invoke(ibvs_main, ["record", "x.mcap", "--images", "every-0"])
    assert r.exit_code == 2 and "every-N" in r.output


def test_bad_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    for args in (["plot", str(bad), "-o", str(tmp_path / "x.png")],
                 ["export", str(bad), "--csv", str(tmp_path)]):
        r = CliRunner().invoke(ibvs_main, args)
        assert r.exit_code == 1 and "not a readable MCAP" in r.output and "Traceback" not in r.output
