"""``ibvs record`` / ``ibvs export`` / ``ibvs plot`` against a real router.

A synthetic flight (the thesis' large-displacement case, exponentially converging) is published
on every channel of ``topic_models()``; the test itself serves ``sim/world`` and ``servo/status``.
"""

from __future__ import annotations

import csv
import math
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from mcap.reader import make_reader

from schemas import (
    CameraInfo,
    Features,
    Feedback,
    Goal,
    GoalAccepted,
    Header,
    Image,
    Imu,
    Point2,
    Pose,
    Quaternion,
    Result,
    ServoStatus,
    State,
    StatusRequest,
    TagDetection,
    TagDetections,
    TagInfo,
    Twist,
    Vector3,
    WorldInfo,
    WorldRequest,
    encode,
)
from schemas.keys import topic_models
from services.common.bus import Node
from services.controller.geometry import matrix_to_quat
from services.task_cli import metrics
from services.task_cli.cli import main as ibvs_main
from services.task_cli.plot import PANELS, plot_recording
from services.task_cli.record import ImagePolicy, Recorder, read_recording

GOAL_ID = "g-synthetic"
RATE_HZ = 20.0
T_ACCEPT = 1.0  # sim s
# Camera optical frame in the body: image-right = body -y, image-down = body -x, optical axis down.
R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_BC = np.array([0.0, 0.0, -0.05])
GOAL = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), tolerance_translation=1e-3,
            tolerance_rotation=5e-3)
WORLD = WorldInfo(tags=[TagInfo(id=0, size=0.2, position=Vector3(), yaw=0.0)])


def _quat(R: np.ndarray) -> Quaternion:
    x, y, z, w = matrix_to_quat(R)
    return Quaternion(x=x, y=y, z=z, w=w)


def _v(a: np.ndarray) -> Vector3:
    return Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


@dataclass
class Flight:
    """Counts of what :func:`publish_flight` sent, per key suffix."""

    sent: dict[str, int] = field(default_factory=dict)
    images: int = 0
    detections: int = 0


def _pose(t: float) -> tuple[np.ndarray, float]:
    """Body position and yaw at sim time t: rest until acceptance, then exponential convergence
    from (-0.9, -0.5, 2.0) m, 18 deg to the pose that puts the camera 1 m above the tag."""
    p0, pd = np.array([-0.9, -0.5, 2.0]), np.array([0.0, 0.0, 1.0]) - T_BC
    k = math.exp(-max(0.0, t - T_ACCEPT) / 1.5)
    return pd + (p0 - pd) * k, math.radians(18.0) * k


def publish_flight(node: Node, frames: int, *, image_px: tuple[int, int] = (32, 24),
                   status: dict | None = None) -> Flight:
    """Publish ``frames`` camera frames' worth of every stream; the goal is 'accepted' at
    ``T_ACCEPT`` (``status['active']`` flips, as the controller's status would)."""
    k = node.keys
    pubs = {s: node.publisher(f"{k.ns}/{s}", m) for s, m in topic_models().items()
            if s not in ("servo/status", "sim/world")}
    fl = Flight()

    def put(suffix: str, msg: object) -> None:
        pubs[suffix].put(msg)
        fl.sent[suffix] = fl.sent.get(suffix, 0) + 1

    w, h = image_px
    put("camera/info", CameraInfo(header=Header(stamp=0.0, seq=0, frame_id="camera_optical"), width=w,
                                  height=h, fx=30.0, fy=30.0, cx=w / 2, cy=h / 2,
                                  mount=Pose(position=_v(T_BC), orientation=_quat(R_BC))))
    dt = 1.0 / RATE_HZ
    last_fb_t = 0.0
    for i in range(frames):
        t = i * dt
        hdr = Header(stamp=t, seq=i, frame_id="camera_optical")
        p, yaw = _pose(t)
        p2, yaw2 = _pose(t + 1e-3)
        v_w, wz = (p2 - p) / 1e-3, (yaw2 - yaw) / 1e-3
        # small attitude disturbances while accelerating, as in the thesis' (f)
        roll, pitch = 0.02 * math.sin(3 * t) * math.exp(-t / 3), -0.03 * math.exp(-max(0, t - T_ACCEPT))
        R_wb = metrics.Rz(yaw) @ _Ry(pitch) @ _Rx(roll)
        cam_p, R_wc = p + R_wb @ T_BC, R_wb @ R_BC
        put("camera/image", Image(header=hdr, width=w, height=h, data=bytes((i + j) % 256
                                                                          for j in range(w * h))))
        fl.images += 1
        put("imu", Imu(header=Header(stamp=t, seq=i, frame_id="body"), orientation=_quat(R_wb),
                       angular_velocity=Vector3(z=wz)))
        put("state", State(header=Header(stamp=t, seq=i, frame_id="world"),
                           body=Pose(position=_v(p), orientation=_quat(R_wb)), linear_velocity=_v(v_w),
                           angular_velocity=Vector3(z=wz),
                           camera=Pose(position=_v(cam_p), orientation=_quat(R_wc))))
        seen = i % 7 != 3  # a few frames without the tag
        dets = []
        if seen:
            c = Point2(u=w / 2, v=h / 2)
            dets = [TagDetection(id=0, corners=[Point2(u=c.u - 3, v=c.v - 3), Point2(u=c.u + 3, v=c.v - 3),
                                                Point2(u=c.u + 3, v=c.v + 3), Point2(u=c.u - 3, v=c.v + 3)],
                                 center=c, decision_margin=50.0)]
            fl.detections += 1
        put("tags", TagDetections(header=hdr, detections=dets, image_width=w, image_height=h))
        if t < T_ACCEPT:
            continue
        if status is not None and not status["active"]:
            status.update(active=True)
        err = Features(xn=float(cam_p[1] / cam_p[2]) * -1, yn=float(cam_p[0] / cam_p[2]) * -1,
                       an=float(cam_p[2] - 1.0), theta=yaw)
        # the 'commanded' velocity leads the achieved one a little (the thesis' (c) vs (e))
        p3, yaw3 = _pose(t + 0.2)
        v_cmd = R_wb.T @ ((p3 - p) / 0.2)
        cmd = Twist(header=hdr, linear=_v(v_cmd), angular=Vector3(z=(yaw3 - yaw) / 0.2))
        put("cmd_vel", cmd)
        put("servo/feedback", Feedback(goal_id=GOAL_ID, stamp=t, seq=i, phase="SERVOING", tag_visible=seen,
                                       error=err, error_norm=math.sqrt(err.xn**2 + err.yn**2 + err.an**2),
                                       s=err, s_star=Features(), command=cmd))
        last_fb_t = t
    put("servo/result", Result(goal_id=GOAL_ID, status="SUCCEEDED", final_error=2e-4,
                               final_error_rotation=1e-3, message="converged",
                               duration_s=max(0.0, last_fb_t - T_ACCEPT), iterations=frames))
    return fl


def _Rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def serve_world_and_status(node: Node) -> dict:
    """Serve sim/world and servo/status like the sim and the controller; returns the status
    state (``active`` flips when the synthetic goal is accepted) and query counters."""
    state = {"active": False, "status_queries": 0, "world_queries": 0}

    def status(_req: StatusRequest) -> ServoStatus:
        state["status_queries"] += 1
        if state["active"]:
            return ServoStatus(active=True, goal_id=GOAL_ID, goal=GOAL, phase="SERVOING")
        return ServoStatus(active=False)

    def world(_req: WorldRequest) -> WorldInfo:
        state["world_queries"] += 1
        return WORLD

    node.serve(node.keys.servo_status, StatusRequest, status)
    node.serve(node.keys.sim_world, WorldRequest, world)
    return state


def _wait_line(spawn, proc, text: str, timeout: float = 15.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in spawn.log_of(proc):
            return
        assert proc.poll() is None, spawn.log_of(proc)
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in the log:\n{spawn.log_of(proc)}")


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
    _wait_line(spawn, proc, "recording ")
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
    _wait_line(spawn, proc, "recording ")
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
