"""services/ros2/convert.py, pure: wire <-> ROS 2 trees, no rclpy, no bus (issue 22).

rosbags' own CDR round trip checks that every tree is a complete, well-typed message of its type."""

from __future__ import annotations

import math
from types import SimpleNamespace as NS

import numpy as np
import pytest
from record_testing import WORLD

from schemas import CameraInfo, Header, Image, Pose, Quaternion, State, Twist, Vector3
from services.ros2 import convert
from services.ros2.bag import build, typestore

MOUNT = Pose(position=Vector3(z=-0.035),
             orientation=Quaternion(x=math.sqrt(0.5), y=-math.sqrt(0.5), z=0.0, w=0.0))
INFO = CameraInfo(header=Header(stamp=1.5, seq=0), width=640, height=480, fx=268.5, fy=268.5, cx=319.5,
                  cy=239.5, distortion=[0.1, -0.05, 0.001, 0.002, 0.01], mount=MOUNT)


def roundtrip(tree: convert.Ros) -> object:
    ts = typestore()
    return ts.deserialize_cdr(ts.serialize_cdr(build(ts, tree), tree.type), tree.type)


def test_camera_info_and_stamp() -> None:
    m = roundtrip(convert.camera_info(INFO))
    assert list(m.k) == [268.5, 0, 319.5, 0, 268.5, 239.5, 0, 0, 1]
    assert list(m.p) == [268.5, 0, 319.5, 0, 0, 268.5, 239.5, 0, 0, 0, 1, 0]
    assert m.distortion_model == "plumb_bob" and list(m.d) == INFO.distortion
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == (1, 500_000_000)
    assert m.header.frame_id == "camera_optical_frame"
    eight = CameraInfo(**{**INFO.model_dump(), "distortion_model": "rational_polynomial",
                          "distortion": [0.0] * 8})
    assert convert.camera_info(eight).fields["distortion_model"] == "rational_polynomial"
    # and back from ROS 2: the model and D as they are; a model the wire does not know is refused
    back = convert.camera_info_from_ros(m, MOUNT, 30.0)
    assert (back.fx, back.cy, back.distortion_model, back.distortion) == (268.5, 239.5, "plumb_bob",
                                                                          INFO.distortion)
    m.distortion_model = "fancy_lens"
    with pytest.raises(convert.Unsupported, match="fancy_lens"):
        convert.camera_info_from_ros(m, MOUNT, 30.0)


def test_odometry_twist_in_the_body_and_tf() -> None:
    # yawed 90 deg: world +x velocity is body -y
    q = Quaternion(z=math.sqrt(0.5), w=math.sqrt(0.5))
    st = State(header=Header(stamp=2.0, seq=3), body=Pose(position=Vector3(x=1, y=2, z=3), orientation=q),
               linear_velocity=Vector3(x=1.0), angular_velocity=Vector3(z=0.1), camera=Pose())
    od = roundtrip(convert.odometry(st))
    assert (od.header.frame_id, od.child_frame_id) == ("map", "base_link")
    assert [od.twist.twist.linear.x, od.twist.twist.linear.y] == pytest.approx([0.0, -1.0])
    tf = roundtrip(convert.tf_body(st))
    (t,) = tf.transforms
    assert (t.header.frame_id, t.child_frame_id, t.transform.translation.z) == ("map", "base_link", 3.0)
    static = roundtrip(convert.tf_static(INFO, WORLD))
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == [
        ("base_link", "camera_optical_frame")] + [("map", f"tag_{t.id}") for t in WORLD.tags]


def test_cmd_vel_frames() -> None:
    t = Twist(header=Header(stamp=0.1, seq=1, frame_id="heading"), linear=Vector3(x=0.2))
    assert roundtrip(convert.twist_stamped(t)).header.frame_id == "base_stabilized"
    assert roundtrip(convert.twist_out(t, "fcu")).header.frame_id == "fcu"


def _ros_goal(**kw: object) -> NS:
    pose = NS(position=NS(x=0.0, y=0.0, z=1.0), orientation=NS(x=0.0, y=0.0, z=0.0, w=1.0))
    base = dict(tag_id=0, tag_family="36h11", pose=pose, tag_size=0.0, tolerance_translation=0.0,
                tolerance_rotation=0.0, timeout_s=0.0, features="moments")
    return NS(**{**base, **kw})


def test_goal_defaults_and_refusals() -> None:
    g = convert.goal(_ros_goal(timeout_s=30.0))
    assert g.tag_size is None and g.timeout_s == 30.0 and g.pose.position.z == 1.0
    with pytest.raises(ValueError, match="tag_family"):
        convert.goal(_ros_goal(tag_family="99h9"))
    bad = _ros_goal()
    bad.pose.position.z = float("nan")
    with pytest.raises(ValueError, match="finite"):
        convert.goal(bad)
    with pytest.raises(ValueError, match="timeout_s"):
        convert.goal(_ros_goal(timeout_s=float("inf")))


def _ros_image(enc: str, channels: int, w: int = 4, h: int = 2, pad: int = 0) -> NS:
    px = np.arange(h * (w * channels + pad), dtype=np.uint8)
    return NS(width=w, height=h, encoding=enc, step=w * channels + pad, data=px.tobytes(),
              header=NS(stamp=NS(sec=3, nanosec=250_000_000)))


def test_image_from_ros_encodings_and_bad_input() -> None:
    mono = convert.image_from_ros(_ros_image("mono8", 1, pad=2), seq=7)
    assert (mono.width, mono.height, mono.header.seq, mono.header.stamp) == (4, 2, 7, 3.25)
    assert mono.data == bytes([0, 1, 2, 3, 6, 7, 8, 9])  # row padding dropped
    red = _ros_image("rgb8", 3)
    red.data = bytes([255, 0, 0]) * 8  # the first byte is red in rgb8, blue in bgr8
    assert convert.image_from_ros(red, seq=0).data == bytes([76]) * 8  # BT.601: 0.299 * 255
    red.encoding = "bgr8"
    assert convert.image_from_ros(red, seq=0).data == bytes([29]) * 8  # 0.114 * 255
    with pytest.raises(convert.Unsupported, match="encoding"):
        convert.image_from_ros(_ros_image("16UC1", 2), seq=0)
    short = _ros_image("mono8", 1)
    short.data = short.data[:3]
    with pytest.raises(convert.Unsupported, match="do not fit"):
        convert.image_from_ros(short, seq=0)


def test_image_roundtrip_through_cdr() -> None:
    img = Image(header=Header(stamp=0.5, seq=1, frame_id="camera_optical"), width=4, height=2,
                data=bytes(range(8)))
    m = roundtrip(convert.image(img))
    assert (m.encoding, m.step, m.data.tobytes()) == ("mono8", 4, img.data)
    back = convert.image_from_ros(NS(width=m.width, height=m.height, encoding=m.encoding, step=m.step,
                                     data=m.data, header=m.header), seq=1)
    assert back == img


def test_compressed_image_jpeg_and_png_decode_to_the_frame() -> None:
    import cv2

    yy, xx = np.mgrid[0:48, 0:64]
    px = ((xx * 4 + yy * 2) % 256).astype(np.uint8)  # smooth ramps: JPEG keeps them closely
    img = Image(header=Header(stamp=2.25, seq=7, frame_id="camera_optical"), width=64, height=48,
                data=px.tobytes())
    for fmt, q in (("jpeg", None), ("png", 9)):
        m = roundtrip(convert.compressed_image(img, fmt, q))
        assert m.format == f"mono8; {fmt} compressed "  # compressed_image_transport's format
        assert m.header.frame_id == "camera_optical_frame" and m.header.stamp.nanosec == 250_000_000
        back = cv2.imdecode(np.asarray(m.data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert back.shape == (48, 64)
        if fmt == "png":
            assert (back == px).all()  # lossless
        else:
            assert np.abs(back.astype(int) - px).mean() < 3.0
    assert convert.compression("jpeg") == ("jpeg", convert.JPEG_QUALITY)
    assert convert.compression("png") == ("png", convert.PNG_LEVEL)
    for fmt, q, why in (("webp", None, "one of jpeg, png"), ("jpeg", 0, "1..100"), ("png", 10, "0..9")):
        with pytest.raises(ValueError, match=why):
            convert.compression(fmt, q)


def test_newest_only_drops_repeats_and_older_frames_but_takes_a_restarted_clock() -> None:
    from services.ros2.newest import CLOCK_JUMP_S, NewestOnly

    f = NewestOnly()
    taken = []
    for t in (1.0, 1.0, 1.033, 1.0, 1.066, 1.066, 1.066 - CLOCK_JUMP_S - 0.01, 0.1):
        if f.admit(t):
            f.took(t)
            taken.append(t)
    assert taken == [1.0, 1.033, 1.066, 1.066 - CLOCK_JUMP_S - 0.01, 0.1]
    assert (f.stale, f.clock_jumps) == (3, 1)
    # a frame the caller could not use (took() not called) leaves the newest as it was
    assert f.admit(5.0) and f.admit(5.0) and f.stale == 3
