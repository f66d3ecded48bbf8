"""`ibvs export RUN --ros2 DIR`: a rosbag2 (MCAP, cdr, metadata.yaml) read back by rosbags and
deserialised by rclpy's own deserialize_message, every topic and every type (issue 22)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from record_testing import RATE_HZ, WORLD, publish_flight, serve_world_and_status, wait_line
from ros2_testing import ros_side
from rosbags.rosbag2 import Reader

from services.common.bus import Node
from services.ros2.bag import typestore
from services.task_cli.record import read_recording

FRAMES = 60


@pytest.fixture
def recording(node: Node, spawn, tmp_path: Path) -> Path:  # type: ignore[no-untyped-def]
    serve_world_and_status(node)
    out = tmp_path / "run.mcap"
    proc = spawn("record", str(out), "--duration", "2.5", "--images", "all")
    wait_line(spawn, proc, "recording ")
    time.sleep(0.3)  # the subscription travels to the router
    publish_flight(node, FRAMES)
    assert proc.wait(15) == 0, spawn.log_of(proc)
    return out


def test_rosbag2_read_by_rosbags_and_rclpy(recording: Path, node: Node, spawn, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    bag = tmp_path / "run_ros2"
    proc = spawn("export", str(recording), "--ros2", str(bag))
    assert proc.wait(60) == 0, spawn.log_of(proc)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
    assert {t["topic_metadata"]["serialization_format"] for t in meta["topics_with_message_count"]} == {"cdr"}

    ns = f"/{node.keys.robot}"
    want = {f"{ns}/camera/image_raw": "sensor_msgs/msg/Image",
            f"{ns}/camera/camera_info": "sensor_msgs/msg/CameraInfo", f"{ns}/imu": "sensor_msgs/msg/Imu",
            f"{ns}/odom": "nav_msgs/msg/Odometry", f"{ns}/tags": "ibvs_interfaces/msg/TagDetections",
            f"{ns}/cmd_vel": "geometry_msgs/msg/TwistStamped", "/tf": "tf2_msgs/msg/TFMessage",
            "/tf_static": "tf2_msgs/msg/TFMessage",
            f"{ns}/servo/feedback": "ibvs_interfaces/action/Servo_Feedback",
            f"{ns}/servo/result": "ibvs_interfaces/action/Servo_Result"}
    rec = read_recording(recording)
    ts = typestore()
    dump = tmp_path / "cdr"
    dump.mkdir()
    index, decoded = [], {}
    with Reader(bag) as r:
        got = {c.topic: c.msgtype for c in r.connections}
        assert got == want
        counts = {c.topic: c.msgcount for c in r.connections}
        for conn, _t_ns, raw in r.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            decoded.setdefault(conn.topic, []).append(msg)
            if len(decoded[conn.topic]) <= 2:  # the first two of every topic through rclpy too
                name = f"{len(index)}.cdr"
                (dump / name).write_bytes(raw)
                index.append({"file": name, "type": conn.msgtype, "topic": conn.topic,
                              "n": len(decoded[conn.topic]) - 1})
    # every wire message became its ROS 2 message
    assert counts[f"{ns}/camera/image_raw"] == len(rec.get("camera/image")) == FRAMES
    assert counts[f"{ns}/odom"] == counts["/tf"] == len(rec.get("state"))
    assert counts[f"{ns}/servo/feedback"] == len(rec.get("servo/feedback")) > 0
    img, wire_img = decoded[f"{ns}/camera/image_raw"][1], rec.messages("camera/image")[1]
    assert (img.width, img.height, img.encoding, img.step) == (32, 24, "mono8", 32)
    assert img.data.tobytes() == wire_img.data
    assert img.header.stamp.sec + img.header.stamp.nanosec * 1e-9 == pytest.approx(wire_img.header.stamp)
    st, od = rec.messages("state")[-1], decoded[f"{ns}/odom"][-1]
    assert [od.pose.pose.position.x, od.pose.pose.position.y, od.pose.pose.position.z] == pytest.approx(
        st.body.position.as_list())
    assert od.header.frame_id == "map" and od.child_frame_id == "base_link"
    static = decoded["/tf_static"][-1]
    pairs = [(t.header.frame_id, t.child_frame_id) for t in static.transforms]
    assert ("base_link", "camera_optical_frame") in pairs
    assert {("map", f"tag_{t.id}") for t in WORLD.tags} <= set(pairs)
    assert np.allclose(decoded[f"{ns}/camera/camera_info"][0].k.reshape(3, 3)[2], [0, 0, 1])
    assert decoded[f"{ns}/servo/result"][-1].status == rec.messages("servo/result")[-1].status
    assert rec.messages("state")[1].header.stamp == pytest.approx(1 / RATE_HZ)

    (dump / "index.json").write_text(json.dumps(index))
    out = ros_side("deserialize", str(dump))["messages"]
    assert {m["type"] for m in out} == set(want.values())
    by_file = {m["file"]: m["fields"] for m in out}
    for item in index:
        ros = by_file[item["file"]]
        ours = decoded[item["topic"]][item["n"]]
        if "header" in ros:  # same stamp and frame through both deserialisers
            assert ros["header"]["frame_id"] == ours.header.frame_id, item
            assert ros["header"]["stamp"]["sec"] == ours.header.stamp.sec, item
        if item["type"] == "sensor_msgs/msg/Image":
            assert ros["data"]["len"] == ours.data.size and ros["width"] == ours.width
        if item["type"] == "tf2_msgs/msg/TFMessage":
            assert ros["transforms"]["len"] == len(ours.transforms)
        if item["type"] == "ibvs_interfaces/action/Servo_Feedback":
            assert ros["phase"] == ours.phase and ros["features"]["len"] == len(ours.features)


def test_ros1_bag_and_compressed_images(recording: Path, node: Node, spawn, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """`--ros1 FILE.bag`: a ROS 1 bag read back by rosbags from its own message definitions, the
    standard types with ROS 1 Noetic's md5sums (what rosbag and rospy check); `--ros2 DIR
    --compressed png`: the camera as CompressedImage that decodes to the wire's pixels."""
    import cv2
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag1 = tmp_path / "run.bag"
    proc = spawn("export", str(recording), "--ros1", str(bag1))
    assert proc.wait(60) == 0, spawn.log_of(proc)
    rec = read_recording(recording)
    ns = f"/{node.keys.robot}"
    noetic = get_typestore(Stores.ROS1_NOETIC)
    with AnyReader([bag1]) as r:
        assert not r.is2
        conns = {c.topic: c for c in r.connections}
        assert conns[f"{ns}/camera/image_raw"].msgcount == FRAMES
        assert conns[f"{ns}/odom"].msgcount == len(rec.get("state"))
        standard = [c for c in conns.values() if c.msgtype in noetic.fielddefs]
        assert {c.msgtype for c in standard} >= {"sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo",
                                                 "sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry",
                                                 "geometry_msgs/msg/TwistStamped"}
        for c in standard:
            assert c.digest == noetic.generate_msgdef(c.msgtype, ros_version=1)[1], c.msgtype
        decoded: dict[str, list] = {}
        for conn, _t, raw in r.messages():
            decoded.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype))
    img, wire_img = decoded[f"{ns}/camera/image_raw"][1], rec.messages("camera/image")[1]
    assert img.data.tobytes() == wire_img.data and img.header.seq == 0  # ROS 1's Header has a seq
    assert img.header.stamp.sec + img.header.stamp.nanosec * 1e-9 == pytest.approx(wire_img.header.stamp)
    fb = decoded[f"{ns}/servo/feedback"][-1]
    assert fb.phase == rec.messages("servo/feedback")[-1].phase
    tf = decoded["/tf"][0].transforms
    assert {(t.header.frame_id, t.child_frame_id) for t in tf} == {("map", "base_link")}

    bag2 = tmp_path / "run_png"
    proc = spawn("export", str(recording), "--ros2", str(bag2), "--compressed", "png")
    assert proc.wait(60) == 0, spawn.log_of(proc)
    ts = typestore()
    with Reader(bag2) as r:
        topics = {c.topic: c.msgtype for c in r.connections}
        assert topics[f"{ns}/camera/image_raw/compressed"] == "sensor_msgs/msg/CompressedImage"
        assert f"{ns}/camera/image_raw" not in topics
        frames = [ts.deserialize_cdr(raw, c.msgtype) for c, _t, raw in r.messages()
                  if c.topic.endswith("/compressed")]
    assert len(frames) == FRAMES and frames[1].format == "mono8; png compressed "
    px = cv2.imdecode(frames[1].data, cv2.IMREAD_UNCHANGED)
    assert px.tobytes() == wire_img.data  # PNG: lossless
