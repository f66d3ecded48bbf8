"""Wire models -> Foxglove channels, and back. Pure: no zenoh, no files, no sockets.

One conversion, two sinks: ``ibvs record`` writes :class:`Out` records to MCAP, ``ibvs foxglove``
logs the same records on its WebSocket channels. Foxglove decodes json, protobuf, flatbuffer,
ros1 and cdr, not msgpack, so:

- ``<ns>/camera/image``: ``foxglove.RawImage`` (protobuf; mono8, ``step`` = width, frame
  ``camera_optical``). The camera frame's ``header.seq`` is the MCAP message's ``sequence``.
- every other wire message on its key (``<ns>/tags``, ``<ns>/servo/feedback``, ...): ``json``
  with the model's JSON Schema, so the plot panel can plot any field;
- derived channels under ``<ns>/foxglove/`` (not wire data: readers that return wire models skip
  them):

  - ``calibration``: ``foxglove.CameraCalibration`` from ``CameraInfo`` (the 3D panel projects);
  - ``annotations``: ``foxglove.ImageAnnotations`` on the camera picture: each detected tag's
    outline and id; during a goal also the desired outline (``Feedback.s_star_corners``);
  - ``tf``: ``foxglove.FrameTransforms``: world -> body -> camera_optical from ground truth
    (``State``), world -> ``tag_<id>`` (the tag frame {O}) from ``WorldInfo``; a robot without
    ground truth (no ``State`` seen yet) gets body -> camera_optical from ``CameraInfo.mount``;
  - ``scene``: ``foxglove.SceneUpdate``: the tags as flat boxes, the robot as a box with a
    forward arrow (frame-locked to ``body``); on a new world and once per sim second.

Time: a record's ``log_time_ns`` is SIM time (the header's stamp; messages without one take the
latest sim time seen), what a user wants to scrub. The sinks put the wall clock of reception in
the publish time.
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from dataclasses import dataclass

import foxglove.messages as fm
import numpy as np
from pydantic import BaseModel, ValidationError

from schemas import ALL_MESSAGES, SERVICES
from schemas.keys import topic_models
from schemas.messages import (
    CameraInfo,
    Diagnostics,
    Feedback,
    GoalAccepted,
    Image,
    Result,
    State,
    TagDetections,
    WorldInfo,
)
from services.common.frames import quat_to_R, tag_pose_world
from services.common.geometry import matrix_to_quat

WORLD_FRAME = "world"
BODY_FRAME = "body"
CAMERA_FRAME = "camera_optical"
IMAGE_SUFFIX = "camera/image"
ACCEPTED_SUFFIX = "servo/accepted"
DERIVED = "foxglove/"  # suffix prefix of the derived channels
CALIBRATION = DERIVED + "calibration"
ANNOTATIONS = DERIVED + "annotations"
TF = DERIVED + "tf"
SCENE = DERIVED + "scene"
SCENE_PERIOD_S = 1.0  # sim s between scene updates (a player seeking mid-file finds one close by)
JSON_SCHEMA = "jsonschema"

MODELS_BY_NAME: dict[str, type[BaseModel]] = {m.__name__: m for m in ALL_MESSAGES}

# colours (r, g, b, a)
DETECTED = (0.1, 0.9, 0.2, 1.0)
DESIRED = (1.0, 0.55, 0.0, 1.0)
TAG_BOX = (0.9, 0.9, 0.9, 1.0)
ROBOT = (0.2, 0.4, 0.9, 0.8)


def tag_frame(tag_id: int) -> str:
    return f"tag_{tag_id}"


def wire_models() -> dict[str, type[BaseModel]]:
    """Key suffix -> model of every wire key a recording or the live server carries: the streams,
    ``servo/accepted`` (written by in-process users that know the acceptance) and the services'
    ``diag/<service>`` replies (queried by the recorder)."""
    out: dict[str, type[BaseModel]] = {**topic_models(), ACCEPTED_SUFFIX: GoalAccepted}
    for s in SERVICES:
        out[f"diag/{s}"] = Diagnostics
    return out


@dataclass(frozen=True)
class ChannelSpec:
    """One Foxglove channel: topic, encodings and schema; ``deps``: the wire key suffixes it is
    made from (the live server subscribes to those only while someone watches the channel)."""

    topic: str
    suffix: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema_data: bytes
    deps: tuple[str, ...]

    @property
    def derived(self) -> bool:
        return self.suffix.startswith(DERIVED)


@dataclass(frozen=True)
class Out:
    """One Foxglove message: ``log_time_ns`` is sim time, ``sequence`` the camera frame's seq."""

    channel: ChannelSpec
    data: bytes
    log_time_ns: int
    sequence: int = 0


def _inline_refs(node: object, defs: dict[str, object]) -> object:
    """The schema with every ``{"$ref": "#/$defs/X"}`` replaced by X (the wire models have no
    cycles): a reader that does not resolve references still sees every field."""
    if isinstance(node, dict):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/$defs/"):
            extra = {k: v for k, v in node.items() if k != "$ref"}
            return {**_inline_refs(defs[ref[len("#/$defs/"):]], defs), **extra}  # type: ignore[dict-item]
        return {k: _inline_refs(v, defs) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline_refs(v, defs) for v in node]
    return node


@functools.cache
def _json_schema(model: type[BaseModel]) -> bytes:
    schema = model.model_json_schema()
    return json.dumps(_inline_refs(schema, schema.get("$defs", {}))).encode()


def _pb(topic: str, suffix: str, cls: type, deps: tuple[str, ...]) -> ChannelSpec:
    s = cls.get_schema()  # type: ignore[attr-defined]
    return ChannelSpec(topic, suffix, "protobuf", s.name, s.encoding, bytes(s.data), deps)


def channel_specs(ns: str) -> dict[str, ChannelSpec]:
    """Suffix -> channel of every channel under ``ns`` (``ibvs/<robot>``), wire ones first."""
    out: dict[str, ChannelSpec] = {}
    for suffix, model in wire_models().items():
        topic = f"{ns}/{suffix}"
        if suffix == IMAGE_SUFFIX:
            out[suffix] = _pb(topic, suffix, fm.RawImage, (suffix,))
        else:
            out[suffix] = ChannelSpec(topic, suffix, "json", model.__name__, JSON_SCHEMA,
                                      _json_schema(model), (suffix,))
    for suffix, cls, deps in (
            (CALIBRATION, fm.CameraCalibration, ("camera/info",)),
            (ANNOTATIONS, fm.ImageAnnotations, ("tags", "servo/feedback", "servo/result")),
            (TF, fm.FrameTransforms, ("state", "sim/world", "camera/info")),
            (SCENE, fm.SceneUpdate, ("state", "sim/world"))):
        out[suffix] = _pb(f"{ns}/{suffix}", suffix, cls, deps)
    return out


# -- pieces ---------------------------------------------------------------------------------------


def stamp_ns(t_s: float) -> int:
    return max(0, round(t_s * 1e9))


def timestamp(t_s: float) -> fm.Timestamp:
    sec, nsec = divmod(stamp_ns(t_s), 1_000_000_000)
    return fm.Timestamp(sec=sec, nsec=nsec)


def _color(c: tuple[float, float, float, float]) -> fm.Color:
    return fm.Color(r=c[0], g=c[1], b=c[2], a=c[3])


def _quat(R: np.ndarray) -> fm.Quaternion:
    x, y, z, w = matrix_to_quat(R.tolist())
    return fm.Quaternion(x=x, y=y, z=z, w=w)


def _vec(v: np.ndarray | list[float]) -> fm.Vector3:
    return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def raw_image(img: Image) -> fm.RawImage:
    return fm.RawImage(timestamp=timestamp(img.header.stamp), frame_id=img.header.frame_id or CAMERA_FRAME,
                       width=img.width, height=img.height, encoding=img.encoding, step=img.width,
                       data=img.data)


def camera_calibration(info: CameraInfo) -> fm.CameraCalibration:
    """Pinhole K, P and the lens' D with its model's ROS name (``CameraInfo.distortion_model``:
    Foxglove draws plumb_bob and rational_polynomial); R = identity (mono)."""
    fx, fy, cx, cy = info.fx, info.fy, info.cx, info.cy
    return fm.CameraCalibration(
        timestamp=timestamp(info.header.stamp), frame_id=info.header.frame_id or CAMERA_FRAME,
        width=info.width, height=info.height, distortion_model=info.distortion_model,
        D=list(info.distortion),
        K=[fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0], R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0])


def _outline(t: fm.Timestamp, pts: list[tuple[float, float]], color: tuple[float, float, float, float],
             thickness: float) -> fm.PointsAnnotation:
    return fm.PointsAnnotation(timestamp=t, type=fm.PointsAnnotationType.LineLoop,
                               points=[fm.Point2(x=u, y=v) for u, v in pts], outline_color=_color(color),
                               thickness=thickness)


def image_annotations(dets: TagDetections, goal_feedback: Feedback | None) -> fm.ImageAnnotations:
    """Each detection's outline (TL, TR, BR, BL) and id; the desired outline of a running goal."""
    t = timestamp(dets.header.stamp)
    points, texts = [], []
    for d in dets.detections:
        points.append(_outline(t, [(c.u, c.v) for c in d.corners], DETECTED, 2.0))
        texts.append(fm.TextAnnotation(timestamp=t, position=fm.Point2(x=d.center.u, y=d.center.v),
                                       text=f"{d.id}", font_size=14.0, text_color=_color(DETECTED),
                                       background_color=fm.Color(r=0, g=0, b=0, a=0.6)))
    if goal_feedback is not None and len(goal_feedback.s_star_corners) == 4:
        corners = [(c.u, c.v) for c in goal_feedback.s_star_corners]
        points.append(_outline(t, corners, DESIRED, 1.5))
        texts.append(fm.TextAnnotation(timestamp=t, position=fm.Point2(x=corners[0][0], y=corners[0][1]),
                                       text="goal", font_size=12.0, text_color=_color(DESIRED)))
    return fm.ImageAnnotations(points=points, texts=texts)


def _pose_np(p: object) -> tuple[np.ndarray, np.ndarray]:
    return np.array(p.position.as_list()), quat_to_R(p.orientation)  # type: ignore[attr-defined]


def mount_transform(info: CameraInfo) -> fm.FrameTransforms:
    """body -> camera_optical from ``CameraInfo.mount``: all a robot without ground truth can say."""
    t_bc, R_bc = _pose_np(info.mount)
    return fm.FrameTransforms(transforms=[fm.FrameTransform(
        timestamp=timestamp(info.header.stamp), parent_frame_id=BODY_FRAME, child_frame_id=CAMERA_FRAME,
        translation=_vec(t_bc), rotation=_quat(R_bc))])


def frame_transforms(state: State, world: WorldInfo | None) -> fm.FrameTransforms:
    """world -> body and body -> camera_optical (both from ground truth), world -> tag_<id>."""
    t = timestamp(state.header.stamp)
    t_wb, R_wb = _pose_np(state.body)
    t_wc, R_wc = _pose_np(state.camera)
    R_bc = R_wb.T @ R_wc
    t_bc = R_wb.T @ (t_wc - t_wb)
    tfs = [fm.FrameTransform(timestamp=t, parent_frame_id=WORLD_FRAME, child_frame_id=BODY_FRAME,
                             translation=_vec(t_wb), rotation=_quat(R_wb)),
           fm.FrameTransform(timestamp=t, parent_frame_id=BODY_FRAME, child_frame_id=CAMERA_FRAME,
                             translation=_vec(t_bc), rotation=_quat(R_bc))]
    for tag in (world.tags if world is not None else []):
        t_wo, R_wo = tag_pose_world(tag)
        tfs.append(fm.FrameTransform(timestamp=t, parent_frame_id=WORLD_FRAME,
                                     child_frame_id=tag_frame(tag.id), translation=_vec(t_wo),
                                     rotation=_quat(R_wo)))
    return fm.FrameTransforms(transforms=tfs)


def scene_update(stamp: float, world: WorldInfo | None) -> fm.SceneUpdate:
    """The tags as flat boxes (in their own frames) and the robot (locked to ``body``)."""
    t = timestamp(stamp)
    ident = fm.Pose(position=fm.Vector3(), orientation=fm.Quaternion(w=1.0))
    entities = []
    for tag in (world.tags if world is not None else []):
        entities.append(fm.SceneEntity(
            timestamp=t, frame_id=tag_frame(tag.id), id=f"tag/{tag.id}", frame_locked=True,
            cubes=[fm.CubePrimitive(pose=ident, size=fm.Vector3(x=tag.size, y=tag.size, z=0.002),
                                    color=_color(TAG_BOX))],
            texts=[fm.TextPrimitive(pose=ident, billboard=True, font_size=14.0, scale_invariant=True,
                                    color=_color(DETECTED), text=f"tag {tag.id} ({tag.family})")]))
    entities.append(fm.SceneEntity(
        timestamp=t, frame_id=BODY_FRAME, id="robot", frame_locked=True,
        cubes=[fm.CubePrimitive(pose=ident, size=fm.Vector3(x=0.3, y=0.3, z=0.06), color=_color(ROBOT))],
        arrows=[fm.ArrowPrimitive(pose=ident, shaft_length=0.25, shaft_diameter=0.02, head_length=0.08,
                                  head_diameter=0.05, color=_color(DESIRED))]))
    return fm.SceneUpdate(entities=entities)


# -- the stateful part: what depends on earlier messages ------------------------------------------


def _stamp_seq(msg: BaseModel) -> tuple[float | None, int]:
    h = getattr(msg, "header", None)
    if h is not None:
        return h.stamp, h.seq
    if isinstance(msg, Feedback):
        return msg.stamp, msg.seq
    if isinstance(msg, GoalAccepted):
        return msg.stamp, 0
    return None, 0


class Converter:
    """Turns wire messages into :class:`Out` records. Holds what later channels need: the world
    (tag frames, scene), the running goal's latest feedback (desired outline), the sim clock.

    ``wanted(suffix)``: convert only the channels someone listens to (the live server), default
    all (the recorder)."""

    def __init__(self, ns: str) -> None:
        self.ns = ns
        self.specs = channel_specs(ns)
        self.t_sim = 0.0
        self.world: WorldInfo | None = None
        self.goal_feedback: Feedback | None = None
        self._ended: set[str] = set()
        self._last_scene: float | None = None
        self.ground_truth = False  # a State came: transforms from it (else from the camera's mount)
        self._infos_without_truth = 0

    def convert(self, suffix: str, msg: BaseModel,
                wanted: Callable[[str], bool] | None = None) -> list[Out]:
        want = wanted or (lambda _s: True)
        stamp, seq = _stamp_seq(msg)
        if stamp is not None:
            self.t_sim = stamp
        t_ns = stamp_ns(self.t_sim)
        out: list[Out] = []

        def add(sfx: str, data: bytes) -> None:
            out.append(Out(self.specs[sfx], data, t_ns, seq))

        self._note(msg)
        if suffix == IMAGE_SUFFIX and isinstance(msg, Image):
            if want(suffix):
                add(suffix, raw_image(msg).encode())
            return out
        if suffix in self.specs and want(suffix):
            add(suffix, msg.model_dump_json().encode())
        if isinstance(msg, CameraInfo):
            if want(CALIBRATION):
                add(CALIBRATION, camera_calibration(msg).encode())
            # a real robot: body -> camera from the mount, once a second camera/info (1 s) came with
            # no State (a sim's first camera/info precedes its first State)
            self._infos_without_truth += not self.ground_truth
            if want(TF) and not self.ground_truth and self._infos_without_truth >= 2:
                add(TF, mount_transform(msg).encode())
        elif isinstance(msg, TagDetections) and want(ANNOTATIONS):
            add(ANNOTATIONS, image_annotations(msg, self.goal_feedback).encode())
        elif isinstance(msg, State):
            self.ground_truth = True
            if want(TF):
                add(TF, frame_transforms(msg, self.world).encode())
            if want(SCENE) and (self._last_scene is None or abs(self.t_sim - self._last_scene)
                                >= SCENE_PERIOD_S):
                self._last_scene = self.t_sim
                add(SCENE, scene_update(self.t_sim, self.world).encode())
        elif isinstance(msg, WorldInfo) and want(SCENE):
            self._last_scene = self.t_sim
            add(SCENE, scene_update(self.t_sim, self.world).encode())
        return out

    def _note(self, msg: BaseModel) -> None:
        if isinstance(msg, WorldInfo):
            self.world = msg
        elif isinstance(msg, Feedback):
            self.goal_feedback = None if msg.goal_id in self._ended else msg
        elif isinstance(msg, Result):
            self._ended.add(msg.goal_id)
            if self.goal_feedback is not None and self.goal_feedback.goal_id == msg.goal_id:
                self.goal_feedback = None


# -- back to the wire models (readers) ------------------------------------------------------------


@functools.cache
def _pb_class(schema_name: str, schema_data: bytes) -> type:
    """The protobuf message class of an embedded schema (a FileDescriptorSet), as Foxglove and
    every MCAP reader decode it."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class NotWire(ValueError):
    """A record that does not map to a wire model (or does not decode as one)."""


def to_wire(suffix: str, schema_name: str, schema_data: bytes, message_encoding: str, data: bytes,
            sequence: int) -> BaseModel:
    """The wire model of one record written by :class:`Converter`. Raises :class:`NotWire` for
    derived channels and records that do not decode."""
    if suffix.startswith(DERIVED):
        raise NotWire(f"{suffix}: derived channel")
    if message_encoding == "json":
        model = MODELS_BY_NAME.get(schema_name)
        if model is None:
            raise NotWire(f"{suffix}: unknown schema {schema_name!r}")
        try:
            return model.model_validate_json(data)
        except ValidationError as exc:
            raise NotWire(f"{suffix}: {exc.errors(include_url=False)[0]['msg']}") from None
    if message_encoding == "protobuf" and schema_name == "foxglove.RawImage":
        try:
            m = _pb_class(schema_name, schema_data).FromString(data)
            t_ns = m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos
            return Image(header={"stamp": t_ns / 1e9, "seq": sequence, "frame_id": m.frame_id},
                         width=m.width, height=m.height, encoding=m.encoding, data=m.data)
        except Exception as exc:  # protobuf's DecodeError, or an image the wire model refuses
            raise NotWire(f"{suffix}: {type(exc).__name__}: {exc}") from None
    raise NotWire(f"{suffix}: {message_encoding} {schema_name!r} is not a wire model")


def topic_suffix(ns: str, topic: str) -> str:
    p = ns + "/"
    return topic[len(p):] if ns and topic.startswith(p) else topic


__all__ = ["Converter", "ChannelSpec", "Out", "channel_specs", "to_wire", "wire_models", "NotWire",
           "raw_image", "camera_calibration", "image_annotations", "frame_transforms", "scene_update"]
