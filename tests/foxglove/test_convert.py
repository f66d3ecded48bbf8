"""The wire -> Foxglove conversion, without a bus: what each channel carries, and back."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from schemas import (
    CameraInfo,
    Features,
    Feedback,
    Header,
    Image,
    Point2,
    Pose,
    Quaternion,
    Result,
    State,
    TagDetection,
    TagDetections,
    TagInfo,
    Twist,
    Vector3,
    WorldInfo,
)
from services.common import frames
from services.common.geometry import matrix_to_quat
from services.foxglove.convert import (
    ANNOTATIONS,
    CALIBRATION,
    SCENE,
    TF,
    Converter,
    NotWire,
    channel_specs,
    to_wire,
)
from services.foxglove.layout import ATTITUDE_TOPIC, build_layout, layout_json

NS = "ibvs/uav"
DOCS = Path(__file__).resolve().parents[2] / "docs"


def _decode(out):  # type: ignore[no-untyped-def]
    """Decode a protobuf record with the schema it carries (as any MCAP reader does)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(out.channel.schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(out.channel.schema_name))
    return cls.FromString(out.data)


def _by(outs):  # type: ignore[no-untyped-def]
    return {o.channel.suffix: o for o in outs}


def _q(R: np.ndarray) -> Quaternion:
    x, y, z, w = matrix_to_quat(R.tolist())
    return Quaternion(x=x, y=y, z=z, w=w)


def _fb(gid: str, t: float, corners: list[Point2]) -> Feedback:
    return Feedback(goal_id=gid, stamp=t, phase="SERVOING", tag_visible=True, error=Features(),
                    error_norm=0.0, s=Features(), s_star=Features(),
                    command=Twist(header=Header(stamp=t, seq=0)), s_star_corners=corners)


def test_image_round_trip_and_time() -> None:
    c = Converter(NS)
    img = Image(header=Header(stamp=1.0 / 30, seq=41, frame_id="camera_optical"), width=5, height=3,
                data=bytes(range(15)))
    (out,) = c.convert("camera/image", img)
    assert out.channel.topic == f"{NS}/camera/image" and out.channel.schema_name == "foxglove.RawImage"
    assert out.log_time_ns == round(1e9 / 30) and out.sequence == 41
    m = _decode(out)
    assert (m.width, m.height, m.step, m.encoding, m.frame_id, m.data) == (5, 3, 5, "mono8", "camera_optical",
                                                                         img.data)
    back = to_wire("camera/image", out.channel.schema_name, out.channel.schema_data, "protobuf", out.data, 41)
    assert back.data == img.data and back.header.seq == 41
    assert back.header.stamp == pytest.approx(img.header.stamp, abs=1e-9)  # ns resolution


def test_annotations_desired_outline_only_during_a_goal() -> None:
    c = Converter(NS)
    p = Point2(u=10.0, v=20.0)
    dets = TagDetections(header=Header(stamp=2.0, seq=3), detections=[
        TagDetection(id=7, corners=[p, Point2(u=30, v=20), Point2(u=30, v=40), Point2(u=10, v=40)],
                     center=Point2(u=20, v=30))])
    a = _decode(_by(c.convert("tags", dets))[ANNOTATIONS])
    assert len(a.points) == 1 and [(q.x, q.y) for q in a.points[0].points] == [(10, 20), (30, 20), (30, 40),
                                                                                (10, 40)]
    assert a.points[0].type == 2 and a.texts[0].text == "7"  # LINE_LOOP, the id
    goal_corners = [Point2(u=1, v=2), Point2(u=3, v=2), Point2(u=3, v=4), Point2(u=1, v=4)]
    c.convert("servo/feedback", _fb("g1", 2.0, goal_corners))
    a = _decode(_by(c.convert("tags", dets))[ANNOTATIONS])
    assert len(a.points) == 2 and [(q.x, q.y) for q in a.points[1].points] == [(1, 2), (3, 2), (3, 4), (1, 4)]
    c.convert("servo/result", Result(goal_id="g1", status="SUCCEEDED"))
    assert len(_decode(_by(c.convert("tags", dets))[ANNOTATIONS]).points) == 1
    c.convert("servo/feedback", _fb("g1", 2.1, goal_corners))  # a late feedback of the ended goal
    assert len(_decode(_by(c.convert("tags", dets))[ANNOTATIONS]).points) == 1


def test_transforms_compose_to_the_ground_truth_camera() -> None:
    c = Converter(NS)
    tag = TagInfo(id=4, size=0.2, position=Vector3(x=0.5, y=-0.2), yaw=0.3)
    c.convert("sim/world", WorldInfo(tags=[tag]))
    R_wb = frames.Rz(0.4) @ np.array([[1, 0, 0], [0, math.cos(0.1), -math.sin(0.1)], [0, math.sin(0.1),
                                                                                     math.cos(0.1)]])
    R_bc = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    p_wb, p_bc = np.array([0.3, 0.1, 1.5]), np.array([0.0, 0.0, -0.05])
    cam = Pose(position=Vector3(**dict(zip("xyz", (p_wb + R_wb @ p_bc).tolist(), strict=True))),
               orientation=_q(R_wb @ R_bc))
    st = State(header=Header(stamp=3.0, seq=9), body=Pose(position=Vector3(x=0.3, y=0.1, z=1.5),
                                                          orientation=_q(R_wb)),
               linear_velocity=Vector3(), angular_velocity=Vector3(), camera=cam)
    outs = _by(c.convert("state", st))
    tfs = {(t.parent_frame_id, t.child_frame_id): t for t in _decode(outs[TF]).transforms}
    bc = tfs[("body", "camera_optical")]
    assert [bc.translation.x, bc.translation.y, bc.translation.z] == pytest.approx(p_bc.tolist(), abs=1e-12)
    R = frames.quat_to_R([bc.rotation.x, bc.rotation.y, bc.rotation.z, bc.rotation.w])
    assert R == pytest.approx(R_bc, abs=1e-12)
    wo = tfs[("world", "tag_4")]
    t_wo, R_wo = frames.tag_pose_world(tag)
    assert [wo.translation.x, wo.translation.y] == pytest.approx(t_wo[:2].tolist())
    q = wo.rotation
    assert frames.quat_to_R([q.x, q.y, q.z, q.w]) == pytest.approx(R_wo)
    scene = _decode(outs[SCENE])  # the first state: a scene with the tag and the robot
    ids = {e.id for e in scene.entities}
    assert ids == {"tag/4", "robot"}
    assert SCENE not in _by(c.convert("state", st))  # not again within a sim second


def test_calibration_json_and_wire_round_trip() -> None:
    c = Converter(NS)
    info = CameraInfo(header=Header(stamp=0.0, seq=0, frame_id="camera_optical"), width=640, height=480,
                      fx=500.0, fy=501.0, cx=319.5, cy=239.5, mount=Pose())
    outs = _by(c.convert("camera/info", info))
    cal = _decode(outs[CALIBRATION])
    assert list(cal.K) == [500.0, 0, 319.5, 0, 501.0, 239.5, 0, 0, 1] and cal.distortion_model == "plumb_bob"
    j = outs["camera/info"]
    assert j.channel.message_encoding == "json" and json.loads(j.channel.schema_data)["title"] == "CameraInfo"
    assert to_wire("camera/info", "CameraInfo", b"", "json", j.data, 0) == info
    with pytest.raises(NotWire):
        to_wire(CALIBRATION, outs[CALIBRATION].channel.schema_name, b"", "protobuf", b"", 0)
    with pytest.raises(NotWire):
        to_wire("camera/info", "CameraInfo", b"", "json", b'{"width": "x"}', 0)


def test_layout_file_is_the_generated_one_and_names_real_topics() -> None:
    text = (DOCS / "foxglove-layout.json").read_text()
    assert text == layout_json(NS), "docs/foxglove-layout.json is stale: python -m services.foxglove.layout"
    topics = {s.topic for s in channel_specs(NS).values()} | {ATTITUDE_TOPIC}
    doc = json.loads(build_layout(NS).to_json())
    named = set()

    def walk(o):  # type: ignore[no-untyped-def]
        if isinstance(o, dict):
            for k, v in o.items():
                if k in ("imageTopic", "calibrationTopic") or (k == "value" and isinstance(v, str)):
                    named.add(v.split(".")[0])
                if k in ("annotations", "topics") and isinstance(v, dict):
                    named.update(v)
                walk(v)
        elif isinstance(o, list):
            for v in o:
                walk(v)

    walk(doc)
    assert named and named <= topics, named - topics
    services = {json.dumps(doc).count(f"{NS}/{s}") > 0 for s in ("servo/goal", "servo/cancel", "sim/reset")}
    assert services == {True}


@pytest.mark.parametrize("features", ["moments", "points"])
def test_layout_plot_a_follows_the_goal_feature_set(features: str) -> None:
    """Plot (a) plots Feedback.error.<name> for each feature of the set, the keys the controller
    puts in its feedback (its feature set's names)."""
    from services.controller.featureset import feature_set

    doc = json.loads(build_layout(NS, features).to_json())
    found: list[str] = []

    def walk(o):  # type: ignore[no-untyped-def]
        if isinstance(o, dict):
            v = o.get("value")
            if isinstance(v, str) and ".error." in v:
                found.append(v.rsplit(".", 1)[1])
            for x in o.values():
                walk(x)
        elif isinstance(o, list):
            for x in o:
                walk(x)

    walk(doc)
    assert found == list(feature_set(features).names)
    with pytest.raises(KeyError, match="unknown feature set"):
        build_layout(NS, "nope")

def test_json_schemas_are_self_contained_and_validate_their_messages() -> None:
    """No $ref/$defs (a reader that does not resolve references sees every field)."""
    import jsonschema

    c = Converter(NS)
    fb = _fb("g1", 1.0, [])
    (out,) = [o for o in c.convert("servo/feedback", fb)]
    text = out.channel.schema_data.decode()
    assert "$ref" not in text and "$defs" not in text
    jsonschema.validate(json.loads(out.data), json.loads(text))
    for spec in channel_specs(NS).values():
        if spec.message_encoding == "json":
            assert b"$ref" not in spec.schema_data, spec.topic


def test_a_robot_without_ground_truth_gets_the_camera_mount_as_its_transform() -> None:
    from services.controller.plant import camera_info

    c = Converter(NS)
    info = camera_info()
    assert TF not in _by(c.convert("camera/info", info))  # a sim's first camera/info precedes its State
    tfs = _decode(_by(c.convert("camera/info", info))[TF]).transforms  # 1 s later, still no State
    assert [(t.parent_frame_id, t.child_frame_id) for t in tfs] == [("body", "camera_optical")]
    q, p = tfs[0].rotation, info.mount.position
    assert frames.quat_to_R([q.x, q.y, q.z, q.w]) == pytest.approx(frames.quat_to_R(info.mount.orientation))
    assert tfs[0].translation.z == pytest.approx(p.z)
