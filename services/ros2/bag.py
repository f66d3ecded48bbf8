"""A recording -> a rosbag2 folder (MCAP storage with zstd chunks, ``cdr`` serialization,
``metadata.yaml``) with the standard types of :mod:`services.ros2.convert`. Written with
``rosbags`` (no rclpy needed): ``ibvs export RUN --ros2 DIR``. The rosbag2 layout ``ros2 bag`` and
Foxglove read; tested here with ``rosbags`` and rclpy's ``deserialize_message`` (no ros2 CLI).

The project's own types (``ibvs_interfaces``) are registered from the interface package's own
``.msg``/``.action`` files (ros2/ibvs_interfaces), so the bag's type definitions are the ones a
ROS 2 user builds. Topics are those of the bridge (``/<robot>/camera/image_raw``, ``/tf``, ...)
and ``tf2_msgs/msg/TFMessage`` is written under its real name (rosbags knows it).

On request the camera is ``sensor_msgs/CompressedImage`` (JPEG or PNG, image_transport's topic
``.../camera/image_raw/compressed``) instead of raw images, and a ROS 1 bag (``ibvs export --ros1``,
for the thesis' ROS 1 tools) is the same rosbag2 converted by ``rosbags``' own converter (the
ROS 1 types: std_msgs/Header with its seq, 0 here; message definitions and md5sums in the bag).
"""

from __future__ import annotations

import contextlib
import functools
import io
import re
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from schemas.messages import CameraInfo, WorldInfo
from services.ros2 import convert
from services.ros2.convert import Ros

INTERFACES = Path(__file__).resolve().parents[2] / "ros2" / "ibvs_interfaces"
PKG = "ibvs_interfaces"
_NP = {"float64": np.float64, "float32": np.float32, "uint8": np.uint8, "int8": np.int8, "uint16": np.uint16,
       "int16": np.int16, "uint32": np.uint32, "int32": np.int32, "uint64": np.uint64, "int64": np.int64,
       "byte": np.uint8, "char": np.uint8, "octet": np.uint8}


def _qualify(text: str) -> str:
    """Bare names of this package's messages (``Point2 center``) -> ``ibvs_interfaces/Point2``:
    rosbags would otherwise look for them beside the action's parts."""
    names = {p.stem for p in (INTERFACES / "msg").glob("*.msg")}
    return re.sub(r"^(\s*)(" + "|".join(sorted(names)) + r")(\b)", rf"\1{PKG}/\2\3", text, flags=re.M)


@functools.cache
def typestore() -> Typestore:
    """ROS 2 Jazzy's standard types plus ibvs_interfaces (messages and the Servo action's parts)."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for p in sorted((INTERFACES / "msg").glob("*.msg")):
        types.update(get_types_from_msg(_qualify(p.read_text()), f"{PKG}/msg/{p.stem}"))
    for p in sorted((INTERFACES / "action").glob("*.action")):
        goal, result, feedback = re.split(r"^---\s*$", p.read_text(), flags=re.M)
        for part, text in (("Goal", goal), ("Result", result), ("Feedback", feedback)):
            types.update(get_types_from_msg(_qualify(text), f"{PKG}/action/{p.stem}_{part}"))
            # ROS 1 has no action types in bags: actionlib's generated messages (ServoFeedback.msg)
            types.update(get_types_from_msg(_qualify(text), f"{PKG}/msg/{p.stem}{part}"))
    ts.register(types)
    return ts


def _default(ts: Typestore, node: tuple) -> object:
    kind, arg = node
    if kind == 1:  # BASE: (type, bound)
        t = arg[0]
        if t in ("string", "wstring"):
            return ""
        return False if t == "bool" else 0.0 if t.startswith("float") else 0
    if kind == 2:  # NAME
        return build(ts, Ros(arg))
    sub, size = arg  # ARRAY (3, fixed size) or SEQUENCE (4)
    if sub[0] == 1 and sub[1][0] in _NP:
        return np.zeros(size if kind == 3 else 0, dtype=_NP[sub[1][0]])
    return [_default(ts, sub) for _ in range(size if kind == 3 else 0)]


def build(ts: Typestore, tree: Ros) -> object:
    """The rosbags instance of ``tree``; fields it does not set take the type's defaults."""
    cls = ts.types[tree.type]
    _, fields = ts.fielddefs[tree.type]
    kw = {}
    for name, node in fields:
        if name not in tree.fields:
            kw[name] = _default(ts, node)
            continue
        v = tree.fields[name]
        kind, arg = node
        if isinstance(v, Ros):
            v = build(ts, v)
        elif kind in (3, 4):
            sub = arg[0]
            if sub[0] == 1 and sub[1][0] in _NP:
                v = np.frombuffer(v, np.uint8) if isinstance(v, bytes | bytearray) else \
                    np.asarray(v, dtype=_NP[sub[1][0]])
            else:
                v = [build(ts, x) if isinstance(x, Ros) else x for x in v]  # type: ignore[union-attr]
        kw[name] = v
    return cls(**kw)


@dataclass
class BagStats:
    path: Path
    messages: dict[str, int] = field(default_factory=dict)  # topic -> count
    types: dict[str, str] = field(default_factory=dict)  # topic -> type name


def ros_messages(robot: str, items: Iterable[tuple[int, str, object]], compressed: str | None = None,
                 quality: int | None = None) -> Iterator[tuple[int, str, Ros]]:
    """(time ns, ROS 2 topic, tree) for (time ns, wire key suffix, wire message), in order: the
    streams as the bridge publishes them, /tf from ground truth, /tf_static once camera/info and
    sim/world are both known (and again when either changes). ``compressed`` (jpeg or png): the
    camera as CompressedImage on image_raw/compressed instead (``quality`` as convert.compression)."""
    ns = f"/{robot}"
    camera: tuple[str, object] = ("camera/image_raw", convert.image)
    if compressed is not None:
        fmt, q = convert.compression(compressed, quality)
        camera = (f"camera/image_raw/{convert.COMPRESSED_SUFFIX}",
                  functools.partial(convert.compressed_image, fmt=fmt, quality=q))
    simple = {"camera/image": camera, "camera/info": ("camera/camera_info",
              convert.camera_info), "imu": ("imu", convert.imu), "tags": ("tags", convert.tag_detections),
              "cmd_vel": ("cmd_vel", convert.twist_stamped),
              "servo/feedback": ("servo/feedback", convert.servo_feedback),
              "servo/result": ("servo/result", convert.servo_result)}
    info: CameraInfo | None = None
    world: WorldInfo | None = None
    for t_ns, suffix, msg in items:
        if suffix in simple:
            topic, fn = simple[suffix]
            yield t_ns, f"{ns}/{topic}", fn(msg)  # type: ignore[operator]
        elif suffix == "state":
            yield t_ns, f"{ns}/odom", convert.odometry(msg)  # type: ignore[arg-type]
            yield t_ns, "/tf", convert.tf_body(msg)  # type: ignore[arg-type]
        if suffix == "camera/info" and (info is None or info.mount != msg.mount):  # type: ignore[attr-defined]
            info = msg  # type: ignore[assignment]
            yield t_ns, "/tf_static", convert.tf_static(info, world)
        elif suffix == "sim/world" and world != msg:
            world = msg  # type: ignore[assignment]
            yield t_ns, "/tf_static", convert.tf_static(info, world)


def ros1_type(type_name: str) -> str:
    """The name a type has in a ROS 1 bag: ``pkg/action/Servo_Feedback`` -> ``pkg/msg/ServoFeedback``
    (actionlib's), others unchanged (the bag writer drops the ``/msg/``)."""
    pkg, kind, name = type_name.split("/")
    return f"{pkg}/msg/{name.replace('_', '')}" if kind == "action" else type_name


def write_bag(out: Path, robot: str, items: Iterable[tuple[int, str, object]], compressed: str | None = None,
              quality: int | None = None, *, for_ros1: bool = False) -> BagStats:
    """Write the rosbag2 folder ``out`` (must not exist: rosbag2's own rule); ``for_ros1``: the
    action types under their ROS 1 names (:func:`ros1_type`)."""
    ts = typestore()
    stats = BagStats(out)
    conns: dict[str, object] = {}
    w = Writer(out, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    if not for_ros1:  # (a ROS 1 bag's intermediate is read once, at once: not worth compressing)
        # zstd MCAP chunks ("storage" compression): still one plain .mcap that every MCAP reader opens
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    with w:
        for t_ns, topic, tree in ros_messages(robot, items, compressed, quality):
            if for_ros1:
                tree = Ros(ros1_type(tree.type), tree.fields)
            if topic not in conns:
                conns[topic] = w.add_connection(topic, tree.type, typestore=ts)
                stats.types[topic] = tree.type
                stats.messages[topic] = 0
            w.write(conns[topic], t_ns, ts.serialize_cdr(build(ts, tree), tree.type))  # type: ignore[arg-type]
            stats.messages[topic] += 1
    return stats


def write_bag1(out: Path, robot: str, items: Iterable[tuple[int, str, object]], compressed: str | None = None,
               quality: int | None = None) -> BagStats:
    """Write the ROS 1 bag ``out`` (a ``.bag`` file that must not exist): the rosbag2 of
    :func:`write_bag` in a temporary folder beside it, converted by ``rosbags.convert``."""
    from rosbags.convert import convert as rosbags_convert

    if out.suffix != ".bag":
        raise ValueError(f"{out}: a ROS 1 bag's name ends in .bag")
    if out.exists():
        raise FileExistsError(f"{out} exists")
    with tempfile.TemporaryDirectory(prefix=".ros2-", dir=out.parent) as tmp:
        stats = write_bag(Path(tmp) / "bag", robot, items, compressed, quality, for_ros1=True)
        # into ROS 1 Noetic's own types (std_msgs/Header with seq, CameraInfo's D K R P: their
        # md5sums are what rosbag and rospy check); the types Noetic lacks (tf2_msgs, ours) are
        # copied over. The converter prints a line per type it migrates: not for our users.
        noetic = get_typestore(Stores.ROS1_NOETIC)
        with contextlib.redirect_stdout(io.StringIO()):
            rosbags_convert([Path(tmp) / "bag"], out, dst_storage="", dst_version=2, compress=None,
                            compress_mode="file", default_typestore=None, typestore=noetic, exclude_topics=[],
                            include_topics=[], exclude_msgtypes=[], include_msgtypes=[])
    stats.path = out
    return stats
