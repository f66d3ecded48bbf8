"""Wire models -> ROS 2 messages, as sink-neutral trees. Pure: no rclpy, no zenoh, no files.

One conversion, two sinks: the ``ibvs ros2`` bridge materialises a :class:`Ros` tree with rclpy's
generated classes (:mod:`services.ros2.rclpy_sink`), ``ibvs export --ros2`` with ``rosbags``'
(:mod:`services.ros2.bag`). A tree names every field it sets; a sink fills the rest with the
type's defaults (zeros, empty strings), as both rclpy and rosidl do.

Frames and names follow REP 103 (SI units, FLU body, ENU world, ``_optical_frame`` suffix for
the x-right y-down z-forward camera frame) and REP 105 (``map`` world-fixed, ``base_link`` on the
body). The wire's frames map one to one (:data:`FRAMES`); ``heading`` (the gravity-aligned frame
rotated by the body's yaw that a levelled law commands) is hector_quadrotor's ``base_stabilized``.

Time: ``header.stamp`` is the SIM time of the wire header (the only clock on the wire), as
``builtin_interfaces/Time``; a ROS 2 user runs with ``use_sim_time`` semantics in mind.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np
from pydantic import ValidationError

from schemas.messages import (
    CameraInfo,
    Diagnostics,
    Feedback,
    Goal,
    Image,
    Imu,
    Pose,
    Result,
    State,
    TagDetections,
    Twist,
    WorldInfo,
    clip,
)
from services.common.frames import quat_to_R, tag_pose_world
from services.common.geometry import matrix_to_quat

MAP = "map"
BASE_LINK = "base_link"
BASE_STABILIZED = "base_stabilized"
CAMERA_OPTICAL = "camera_optical_frame"
FRAMES = {"world": MAP, "body": BASE_LINK, "heading": BASE_STABILIZED, "camera_optical": CAMERA_OPTICAL,
          "": ""}

# ROS 2 type names (the ``pkg/msg/Name`` form both rclpy's type support and rosbag2 use).
IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
IMU = "sensor_msgs/msg/Imu"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_MESSAGE_STANDIN = "ibvs_interfaces/msg/TFMessage"  # identical definition (no tf2_msgs wheel)
TAG_DETECTIONS = "ibvs_interfaces/msg/TagDetections"
SERVO_FEEDBACK = "ibvs_interfaces/action/Servo_Feedback"
SERVO_RESULT = "ibvs_interfaces/action/Servo_Result"



@dataclass
class Ros:
    """One ROS 2 message: its type name and the fields set (values: primitives, ``bytes`` for
    ``uint8[]``, lists of floats, nested :class:`Ros`, lists of :class:`Ros`)."""

    type: str
    fields: dict[str, object] = field(default_factory=dict)


def frame(wire_frame: str) -> str:
    """The ROS 2 frame id of a wire frame (unknown names pass unchanged)."""
    return FRAMES.get(wire_frame, wire_frame)


def tag_frame(tag_id: int) -> str:
    return f"tag_{tag_id}"


def stamp(t_s: float) -> Ros:
    """builtin_interfaces/Time of a time in seconds (sim time on the wire)."""
    ns = int(round(max(0.0, t_s) * 1e9))
    return Ros("builtin_interfaces/msg/Time", {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000})


def seconds(t: object) -> float:
    """Seconds of a builtin_interfaces/Time (an rclpy or rosbags instance)."""
    return float(t.sec) + float(t.nanosec) * 1e-9  # type: ignore[attr-defined]


def header(t_s: float, frame_id: str) -> Ros:
    return Ros("std_msgs/msg/Header", {"stamp": stamp(t_s), "frame_id": frame_id})


def vector3(v: object) -> Ros:
    return Ros("geometry_msgs/msg/Vector3", {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])})  # type: ignore[index]


def quaternion(q: object) -> Ros:
    x, y, z, w = (float(c) for c in q)  # type: ignore[attr-defined]
    return Ros("geometry_msgs/msg/Quaternion", {"x": x, "y": y, "z": z, "w": w})


def pose(p: Pose) -> Ros:
    return Ros("geometry_msgs/msg/Pose", {
        "position": Ros("geometry_msgs/msg/Point", {"x": p.position.x, "y": p.position.y, "z": p.position.z}),
        "orientation": quaternion(p.orientation.as_list())})


def transform(parent: str, child: str, t_s: float, t: np.ndarray, R: np.ndarray) -> Ros:
    return Ros("geometry_msgs/msg/TransformStamped", {
        "header": header(t_s, parent), "child_frame_id": child,
        "transform": Ros("geometry_msgs/msg/Transform", {
            "translation": vector3(t), "rotation": quaternion(matrix_to_quat(R))})})


# -- the streams ------------------------------------------------------------------------------


def image(img: Image) -> Ros:
    """sensor_msgs/Image, mono8, one byte per pixel, row 0 = top."""
    return Ros(IMAGE, {"header": header(img.header.stamp, frame(img.header.frame_id or "camera_optical")),
                       "height": img.height, "width": img.width, "encoding": "mono8", "is_bigendian": 0,
                       "step": img.width, "data": img.data})


COMPRESSED_FORMATS = ("jpeg", "png")
COMPRESSED_SUFFIX = "compressed"  # image_transport's: <image topic>/compressed
JPEG_QUALITY = 80  # compressed_image_transport's default jpeg_quality
PNG_LEVEL = 3  # ... and png_level (zlib level, 0-9)


def compression(fmt: str, quality: int | None = None) -> tuple[str, int]:
    """(format, quality) checked, the quality defaulted: JPEG quality 1-100, PNG zlib level 0-9.
    ValueError with the reason for another format or an out-of-range quality."""
    if fmt not in COMPRESSED_FORMATS:
        raise ValueError(f"compressed format {fmt!r}: one of {', '.join(COMPRESSED_FORMATS)}")
    lo, hi, default = (1, 100, JPEG_QUALITY) if fmt == "jpeg" else (0, 9, PNG_LEVEL)
    q = default if quality is None else int(quality)
    if not lo <= q <= hi:
        raise ValueError(f"{fmt} {'quality' if fmt == 'jpeg' else 'level'} {q} is not in {lo}..{hi}")
    return fmt, q


def compressed_image(img: Image, fmt: str = "jpeg", quality: int | None = None) -> Ros:
    """sensor_msgs/CompressedImage of a mono8 frame, as ROS 2's compressed_image_transport makes
    it: OpenCV's imencode, ``format`` = "mono8; jpeg compressed " (the input encoding, the codec,
    and no target encoding for a mono image); ``quality`` as :func:`compression` checks it."""
    import cv2  # here: only a bridge or an export asked for compressed images needs OpenCV

    fmt, q = compression(fmt, quality)
    flag = cv2.IMWRITE_JPEG_QUALITY if fmt == "jpeg" else cv2.IMWRITE_PNG_COMPRESSION
    px = np.frombuffer(img.data, np.uint8).reshape(img.height, img.width)
    ok, buf = cv2.imencode(".jpg" if fmt == "jpeg" else ".png", px, [flag, q])
    if not ok:
        raise ValueError(f"OpenCV could not encode a {img.width}x{img.height} frame as {fmt}")
    hdr = header(img.header.stamp, frame(img.header.frame_id or "camera_optical"))
    return Ros(COMPRESSED_IMAGE, {"header": hdr, "format": f"mono8; {fmt} compressed ",
                                  "data": buf.tobytes()})


def camera_info(info: CameraInfo) -> Ros:
    """sensor_msgs/CameraInfo: K, P from the pinhole intrinsics (same pixel-centre convention as
    OpenCV, which ROS' image_geometry uses), R = I (monocular), D and distortion_model as on the
    wire (plumb_bob, rational_polynomial, equidistant: ROS' own names)."""
    fx, fy, cx, cy = info.fx, info.fy, info.cx, info.cy
    d = [float(c) for c in info.distortion]
    model = info.distortion_model  # the wire names the lens models as ROS does
    return Ros(CAMERA_INFO, {
        "header": header(info.header.stamp, frame(info.header.frame_id or "camera_optical")),
        "height": info.height, "width": info.width, "distortion_model": model, "d": d,
        "k": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        "r": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "p": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]})


def imu(m: Imu) -> Ros:
    """sensor_msgs/Imu in base_link: orientation body -> world (map), rates and specific force in
    the body frame. Covariances unknown: all zeros (sensor_msgs' convention for 'unknown')."""
    return Ros(IMU, {"header": header(m.header.stamp, frame(m.header.frame_id or "body")),
                     "orientation": quaternion(m.orientation.as_list()),
                     "angular_velocity": vector3(m.angular_velocity.as_list()),
                     "linear_acceleration": vector3(m.linear_acceleration.as_list())})


def twist_stamped(t: Twist) -> Ros:
    """geometry_msgs/TwistStamped of a cmd_vel (frame base_link or base_stabilized)."""
    return Ros(TWIST_STAMPED, {"header": header(t.header.stamp, frame(t.header.frame_id or "body")),
                               "twist": Ros("geometry_msgs/msg/Twist", {
                                   "linear": vector3(t.linear.as_list()),
                                   "angular": vector3(t.angular.as_list())})})


def odometry(st: State) -> Ros:
    """nav_msgs/Odometry of the sim's ground truth: pose of base_link in map, twist in base_link
    (nav_msgs' convention: the twist is in child_frame_id; the wire's linear velocity is in the
    world frame, rotated here into the body)."""
    R_wb = quat_to_R(st.body.orientation)
    v_body = R_wb.T @ np.array(st.linear_velocity.as_list())
    return Ros(ODOMETRY, {
        "header": header(st.header.stamp, MAP), "child_frame_id": BASE_LINK,
        "pose": Ros("geometry_msgs/msg/PoseWithCovariance", {"pose": pose(st.body)}),
        "twist": Ros("geometry_msgs/msg/TwistWithCovariance", {"twist": Ros("geometry_msgs/msg/Twist", {
            "linear": vector3(v_body), "angular": vector3(st.angular_velocity.as_list())})})})


def tf_body(st: State, tf_type: str = TF_MESSAGE) -> Ros:
    """/tf: map -> base_link from ground truth."""
    t_wb, R_wb = np.array(st.body.position.as_list()), quat_to_R(st.body.orientation)
    return Ros(tf_type, {"transforms": [transform(MAP, BASE_LINK, st.header.stamp, t_wb, R_wb)]})


def tf_static(info: CameraInfo | None, world: WorldInfo | None, tf_type: str = TF_MESSAGE) -> Ros:
    """/tf_static: base_link -> camera_optical_frame (the mount of CameraInfo) and map -> tag_<id>
    (the tag frame {O} of each world tag)."""
    tfs: list[Ros] = []
    if info is not None:
        m = info.mount
        tfs.append(transform(BASE_LINK, CAMERA_OPTICAL, info.header.stamp, np.array(m.position.as_list()),
                             quat_to_R(m.orientation)))
    for tag in (world.tags if world is not None else []):
        t_wo, R_wo = tag_pose_world(tag)
        tfs.append(transform(MAP, tag_frame(tag.id), 0.0, t_wo, R_wo))
    return Ros(tf_type, {"transforms": tfs})


def tag_detections(d: TagDetections, optical_frame: str = CAMERA_OPTICAL) -> Ros:
    def pt(p: object) -> Ros:
        return Ros("ibvs_interfaces/msg/Point2", {"u": p.u, "v": p.v})  # type: ignore[attr-defined]

    dets = [Ros("ibvs_interfaces/msg/TagDetection", {
        "id": t.id, "family": t.family, "corners": [pt(c) for c in t.corners], "center": pt(t.center),
        "decision_margin": t.decision_margin, "hamming": t.hamming}) for t in d.detections]
    return Ros(TAG_DETECTIONS, {"header": header(d.header.stamp, frame(d.header.frame_id) or optical_frame),
                                "detections": dets, "processing_time_ms": d.processing_time_ms,
                                "image_width": d.image_width, "image_height": d.image_height,
                                "skipped_frames": d.skipped_frames})


def servo_feedback(fb: Feedback) -> Ros:
    feats = [Ros("ibvs_interfaces/msg/FeatureValue", {"name": n, "unit": u, "s": s, "s_star": ss, "error": e})
             for n, u, s, ss, e in fb.feature_rows()]
    return Ros(SERVO_FEEDBACK, {"goal_id": fb.goal_id, "stamp": fb.stamp, "seq": fb.seq, "phase": fb.phase,
                                "tag_visible": fb.tag_visible, "feature_set": fb.feature_set,
                                "features": feats,
                                "error_norm": fb.error_norm, "error_rotation": fb.error_rotation,
                                "command": twist_stamped(fb.command)})


def servo_result(r: Result) -> Ros:
    return Ros(SERVO_RESULT, {"goal_id": r.goal_id, "status": r.status, "final_error": r.final_error,
                              "final_error_rotation": r.final_error_rotation, "message": r.message,
                              "duration_s": r.duration_s, "iterations": r.iterations,
                              "feature_set": r.feature_set})


# diagnostic_msgs/DiagnosticStatus levels
OK, WARN = 0, 1


def diagnostics(robot: str, diags: list[Diagnostics], t_s: float = 0.0) -> Ros:
    """diagnostic_msgs/DiagnosticArray: one status per service (name ``<robot>/<service>``), its
    counters and every channel's as key/value pairs; WARN when a channel counted malformed input."""
    status = []
    for d in diags:
        values = [("uptime_s", f"{d.uptime_s:.1f}")] + [(k, f"{v:g}") for k, v in d.counters.items()]
        bad = 0
        for c in d.channels:
            values.append((f"{c.kind} {c.key}", json.dumps(
                {"received": c.received, "malformed": c.malformed, "dropped": c.dropped, "busy": c.busy})))
            bad += c.malformed
        status.append(Ros("diagnostic_msgs/msg/DiagnosticStatus", {
            "level": WARN if bad else OK, "name": f"{robot}/{d.service}", "hardware_id": robot,
            "message": f"{bad} malformed messages" if bad else "ok",
            "values": [Ros("diagnostic_msgs/msg/KeyValue", {"key": k, "value": v}) for k, v in values]}))
    return Ros(DIAGNOSTIC_ARRAY, {"header": header(t_s, ""), "status": status})


# -- the other way: a ROS 2 Servo goal -> the wire's Goal --------------------------------------


def goal(g: object) -> Goal:
    """The wire :class:`Goal` of an ``ibvs_interfaces/action/Servo`` goal (rclpy instance). 0 in
    tag_size / tolerances / timeout_s means "the controller's parameter" (None on the wire).
    ValueError with the reason for what the wire refuses (unknown family, NaN, ...)."""
    p = g.pose  # type: ignore[attr-defined]

    def opt(v: float) -> float | None:
        return None if v == 0.0 else float(v)

    data = {"tag_id": int(g.tag_id), "tag_family": str(g.tag_family),  # type: ignore[attr-defined]
            "pose": {"position": {"x": p.position.x, "y": p.position.y, "z": p.position.z},
                     "orientation": {"x": p.orientation.x, "y": p.orientation.y, "z": p.orientation.z,
                                     "w": p.orientation.w}},
            "tag_size": opt(g.tag_size), "tolerance_translation": opt(g.tolerance_translation),  # type: ignore[attr-defined]
            "tolerance_rotation": opt(g.tolerance_rotation), "timeout_s": opt(g.timeout_s),  # type: ignore[attr-defined]
            "features": str(g.features)}  # type: ignore[attr-defined]
    for k in ("tag_size", "tolerance_translation", "tolerance_rotation", "timeout_s"):
        v = data[k]
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{k}: {v!r} is not a finite number")
    try:
        return Goal.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        raise ValueError(clip(f"{where}: {first['msg']} (got {first.get('input')!r})", 300)) from None


# -- the other way: a ROS 2 drone's sensors -> the wire (``ibvs up --driver ros2``) ------------

MONO_WEIGHTS = (0.299, 0.587, 0.114)  # ITU-R BT.601 luma, OpenCV's cvtColor RGB2GRAY


class Unsupported(ValueError):
    """A ROS 2 message this robot cannot use (an image encoding, a size): counted and logged."""


def image_from_ros(m: object, seq: int) -> Image:
    """sensor_msgs/Image (mono8, rgb8, bgr8, rgba8, bgra8) -> the wire's mono8 :class:`Image`
    (stamp: the ROS header's, in seconds; frame camera_optical)."""
    w, h, enc, step = int(m.width), int(m.height), str(m.encoding), int(m.step)  # type: ignore[attr-defined]
    channels = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}.get(enc)
    if channels is None:
        raise Unsupported(f"image encoding {enc!r} (mono8, rgb8, bgr8, rgba8, bgra8 only)")
    buf = np.frombuffer(m.data, np.uint8)  # type: ignore[attr-defined]  # rclpy: array.array, no copy
    if w <= 0 or h <= 0 or step < w * channels or buf.size < step * h:
        raise Unsupported(f"image {w}x{h} step {step}: {buf.size} bytes do not fit")
    px = buf[: step * h].reshape(h, step)[:, : w * channels].reshape(h, w, channels)
    if channels == 1:
        mono = px[:, :, 0]
    else:
        r, g, b = (0, 1, 2) if enc.startswith("rgb") else (2, 1, 0)
        wr, wg, wb = MONO_WEIGHTS
        luma = px[:, :, r] * wr + px[:, :, g] * wg + px[:, :, b] * wb
        mono = np.clip(np.rint(luma), 0, 255).astype(np.uint8)
    return Image(header={"stamp": seconds(m.header.stamp), "seq": seq, "frame_id": "camera_optical"},  # type: ignore[attr-defined]
                 width=w, height=h, data=np.ascontiguousarray(mono).tobytes())


def camera_info_from_ros(m: object, mount: Pose, rate_hz: float) -> CameraInfo:
    """sensor_msgs/CameraInfo -> :class:`CameraInfo` (K's fx, fy, cx, cy; D as is; the mount,
    which CameraInfo does not carry, from the driver's option)."""
    k = [float(x) for x in m.k]  # type: ignore[attr-defined]
    model = str(m.distortion_model) or "plumb_bob"  # type: ignore[attr-defined]
    d = [float(x) for x in m.d] or [0.0] * 5  # type: ignore[attr-defined]  # empty D: no distortion
    hdr = {"stamp": seconds(m.header.stamp), "seq": 0, "frame_id": "camera_optical"}  # type: ignore[attr-defined]
    try:
        return CameraInfo(header=hdr, width=int(m.width), height=int(m.height),  # type: ignore[attr-defined]
                          fx=k[0], fy=k[4], cx=k[2], cy=k[5], distortion_model=model, distortion=d,
                          mount=mount, rate_hz=rate_hz)
    except ValidationError as exc:  # e.g. a lens model the controller cannot undistort
        raise Unsupported(clip(f"camera_info: {exc.errors()[0]['msg']} (model {model!r}, {len(d)} "
                               "coefficients)", 300)) from None


def imu_from_ros(m: object, seq: int) -> Imu:
    """sensor_msgs/Imu (orientation of the body in the fixed frame, FLU rates) -> :class:`Imu`."""
    q, w, a = m.orientation, m.angular_velocity, m.linear_acceleration  # type: ignore[attr-defined]
    return Imu(header={"stamp": seconds(m.header.stamp), "seq": seq, "frame_id": "body"},  # type: ignore[attr-defined]
               orientation={"x": q.x, "y": q.y, "z": q.z, "w": q.w},
               angular_velocity={"x": w.x, "y": w.y, "z": w.z},
               linear_acceleration={"x": a.x, "y": a.y, "z": a.z})


def twist_out(t: Twist, frame_id: str = "") -> Ros:
    """A cmd_vel for the ROS 2 drone: TwistStamped in the command's own frame (base_link or
    base_stabilized) unless ``frame_id`` names another; ``.fields['twist']`` is the bare Twist."""
    ts = twist_stamped(t)
    if frame_id:
        ts.fields["header"].fields["frame_id"] = frame_id  # type: ignore[union-attr]
    return ts
