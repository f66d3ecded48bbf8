"""Record every key of a robot's namespace to MCAP, and read it back: the rosbag of this stack.

File layout (any MCAP tool opens it; Foxglove shows the JSON schemas):

- one schema per model: name = the model class name (``Twist``), encoding ``jsonschema``, data =
  the model's JSON schema;
- one channel per key: topic = the full key expression (``ibvs/uav/cmd_vel``), message encoding
  ``msgpack``, the payload exactly as it was on the wire;
- ``log_time``/``publish_time``: wall clock (ns) at reception. Sim time is inside the payloads
  (``header.stamp``, ``Feedback.stamp``);
- ``sim/world`` (:class:`WorldInfo`) and ``servo/status`` (:class:`ServoStatus`) are not streams:
  the recorder queries them (world once at start, status at start and on every new goal id seen in
  feedback/results) and writes the replies on their keys, so a recording is self-contained;
- metadata record ``ibvs``: robot, image policy, recorder start time.

Zenoh's callback only copies the payload and appends to a queue (it must not block or call
zenoh); a writer thread decodes, filters and writes; a query thread does the ``get``\\ s so a slow
or missing server never stalls the writing. Unknown keys and undecodable payloads are counted and
skipped, never fatal.
"""

from __future__ import annotations

import collections
import json
import logging
import queue
import re
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from schemas import ALL_MESSAGES, DecodeError, Keys, decode, encode
from schemas.keys import topic_models
from schemas.messages import (
    Feedback,
    GoalAccepted,
    Result,
    ServoStatus,
    StatusRequest,
    WorldInfo,
    WorldRequest,
)
from services.common.bus import CallError, Node, RateLimitedLog, call

log = logging.getLogger(__name__)

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "ibvs"
# Written by in-process users (``ibvs demo``) that know the acceptance stamp: t=0 of the plots.
ACCEPTED_SUFFIX = "servo/accepted"
IMAGE_SUFFIX = "camera/image"
# Bounded so that a stalled disk cannot eat all memory; overflow is counted in ``stats.dropped``.
QUEUE_MAX = 20000

MODELS_BY_NAME: dict[str, type[BaseModel]] = {m.__name__: m for m in ALL_MESSAGES}


def recorded_models() -> dict[str, type[BaseModel]]:
    """Key suffix -> model of every key a recording can hold."""
    return {**topic_models(), ACCEPTED_SUFFIX: GoalAccepted}


# -- image policy ---------------------------------------------------------------------------------

_EVERY_RE = re.compile(r"^every-(\d+)$")


@dataclass(frozen=True)
class ImagePolicy:
    """Which camera frames to keep: ``every`` = N keeps frames 0, N, 2N, ...; 0 keeps none."""

    every: int

    @classmethod
    def parse(cls, text: str | ImagePolicy) -> ImagePolicy:
        """``"every-10"``, ``"all"`` (= every-1) or ``"none"``."""
        if isinstance(text, ImagePolicy):
            return text
        t = text.strip().lower()
        if t == "all":
            return cls(1)
        if t == "none":
            return cls(0)
        m = _EVERY_RE.match(t)
        if m and int(m.group(1)) >= 1:
            return cls(int(m.group(1)))
        raise ValueError(f"images: {text!r} is not every-N (N >= 1), all or none")

    def keep(self, index: int) -> bool:
        return self.every > 0 and index % self.every == 0

    def __str__(self) -> str:
        return "none" if self.every == 0 else "all" if self.every == 1 else f"every-{self.every}"


# -- recorder -------------------------------------------------------------------------------------


@dataclass
class RecordStats:
    """What a recording holds and what it skipped. Counts are per full key expression."""

    path: Path
    messages: dict[str, int] = field(default_factory=dict)
    unknown: dict[str, int] = field(default_factory=dict)
    malformed: dict[str, int] = field(default_factory=dict)
    images_skipped: int = 0
    dropped: int = 0
    queries_failed: int = 0
    started_wall: float = 0.0
    stopped_wall: float = 0.0

    @property
    def total(self) -> int:
        return sum(self.messages.values())

    @property
    def wall_s(self) -> float:
        return max(0.0, (self.stopped_wall or time.time()) - self.started_wall)


@dataclass
class _Raw:
    key: str
    data: bytes
    t_ns: int


@dataclass
class _Decoded:
    key: str
    msg: BaseModel
    t_ns: int


class Recorder:
    """Records ``keys.all`` to ``path`` until :meth:`stop`. In process::

        with Recorder(node, node.keys, "run.mcap", images="every-10") as rec:
            ...  # fly
        print(rec.stats.messages)

    ``source`` is a :class:`Node` (open) or a zenoh session. ``images``: see :class:`ImagePolicy`.
    :meth:`write` adds a message from the caller (e.g. the demo's :class:`GoalAccepted` on
    ``servo/accepted``).
    """

    def __init__(self, source: Node | zenoh.Session, keys: Keys, path: str | Path,
                 images: str | ImagePolicy = "every-10", *, query_timeout: float = 2.0,
                 flush_s: float = 1.0, compression: CompressionType = CompressionType.ZSTD) -> None:
        self.keys = keys
        self.path = Path(path)
        self.images = ImagePolicy.parse(images)
        self.query_timeout = query_timeout
        self.flush_s = flush_s
        self.compression = compression
        self._source = source
        self._ns = keys.ns + "/"
        self._models = recorded_models()
        self._image_key = self._ns + IMAGE_SUFFIX
        self.stats = RecordStats(self.path)
        self._lock = threading.Lock()
        self._cv = threading.Condition(self._lock)
        self._q: collections.deque[_Raw | _Decoded] = collections.deque()
        self._image_index = 0
        self._queries: queue.Queue[str | None] = queue.Queue()
        self._stopping = threading.Event()
        self._closing = threading.Event()
        self._writer: Writer | None = None
        self._file: Any = None
        self._sub: Any = None
        self._threads: list[threading.Thread] = []
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._goal_ids: set[str] = set()
        self._world_pending = False
        self._world_written = False
        self._last_world_try = 0.0
        self._warn = RateLimitedLog(log)
        self._started = False

    # -- lifecycle -------------------------------------------------------------------------------
    @property
    def session(self) -> zenoh.Session:
        s = self._source.session if isinstance(self._source, Node) else self._source
        if s is None:
            raise RuntimeError("recorder: the node is not open")
        return s

    def start(self) -> Recorder:
        if self._started:
            return self
        self._started = True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, compression=self.compression)
        self._writer.start(profile="", library="aerial-ibvs recorder")
        self.stats.started_wall = time.time()
        self._writer.add_metadata(METADATA_NAME, {
            "robot": self.keys.robot, "namespace": self.keys.ns, "images": str(self.images),
            "started_wall": f"{self.stats.started_wall:.6f}",
        })
        # Channels of every known stream up front: a zero count in the summary says "nothing came".
        for suffix, model in topic_models().items():
            self._channel(self._ns + suffix, model)
        self._threads = [threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True),
                         threading.Thread(target=self._query_loop, name="recorder-queries", daemon=True)]
        for t in self._threads:
            t.start()
        self._sub = self.session.declare_subscriber(self.keys.all, self._on_sample)
        # World and status once at start (queries on the query thread, not here).
        self._world_pending = True
        self._queries.put("world")
        self._queries.put("status")
        log.info("recording %s to %s (images %s)", self.keys.all, self.path, self.images)
        return self

    def stop(self) -> RecordStats:
        """Stop receiving, write what is queued, close the file. Idempotent."""
        if not self._started or self._stopping.is_set():
            return self.stats
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:  # the session may be closed already
                pass
            self._sub = None
        self._closing.set()
        self._queries.put(None)
        self._threads[1].join(self.query_timeout + 1.0)
        self._stopping.set()
        with self._cv:
            self._cv.notify_all()
        self._threads[0].join()
        assert self._writer is not None
        self._writer.finish()
        self._file.close()
        self.stats.stopped_wall = time.time()
        log.info("recorded %d messages to %s", self.stats.total, self.path)
        return self.stats

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- input -----------------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh's thread: copy and queue; image thinning here so skipped frames cost nothing."""
        try:
            key = str(sample.key_expr)
            t_ns = time.time_ns()
            with self._cv:
                if key == self._image_key:
                    i = self._image_index
                    self._image_index += 1
                    if not self.images.keep(i):
                        self.stats.images_skipped += 1
                        return
                if len(self._q) >= QUEUE_MAX:
                    self.stats.dropped += 1
                    return
                self._q.append(_Raw(key, sample.payload.to_bytes(), t_ns))
                self._cv.notify()
        except Exception:  # never raise into zenoh
            log.exception("recorder callback failed")

    def write(self, key_or_suffix: str, msg: BaseModel) -> None:
        """Add a message from this process (thread-safe): ``write("servo/accepted", accepted)``."""
        key = key_or_suffix if key_or_suffix.startswith(self._ns) else self._ns + key_or_suffix
        with self._cv:
            self._q.append(_Decoded(key, msg, time.time_ns()))
            self._cv.notify()

    # -- writer thread ---------------------------------------------------------------------------
    def _write_loop(self) -> None:
        last_flush = time.monotonic()
        dirty = False
        while True:
            with self._cv:
                while not self._q and not self._stopping.is_set():
                    self._cv.wait(0.2)
                    if dirty and time.monotonic() - last_flush > self.flush_s:
                        break
                item = self._q.popleft() if self._q else None
            if item is None and self._stopping.is_set():
                return  # stopping and drained
            if item is not None:
                try:
                    self._handle(item)
                    dirty = True
                except Exception:
                    log.exception("recorder: could not write a message on %s", item.key)
            # Close a chunk every flush_s: a killed recorder loses at most that much.
            if dirty and time.monotonic() - last_flush > self.flush_s:
                assert self._writer is not None
                self._writer.flush()
                last_flush, dirty = time.monotonic(), False

    def _bump(self, table: dict[str, int], key: str) -> None:
        with self._lock:
            table[key] = table.get(key, 0) + 1

    def _handle(self, item: _Raw | _Decoded) -> None:
        if isinstance(item, _Decoded):
            self._write(item.key, type(item.msg), encode(item.msg), item.t_ns)
            self._note(item.msg)
            return
        suffix = item.key[len(self._ns):] if item.key.startswith(self._ns) else ""
        model = self._models.get(suffix)
        if model is None:
            self._bump(self.stats.unknown, item.key)
            self._warn.warning("recorder: skipping unknown key %s", item.key)
            return
        try:
            msg = decode(item.data, model)
        except DecodeError as exc:
            self._bump(self.stats.malformed, item.key)
            self._warn.warning("recorder: skipping malformed message on %s: %s", item.key, exc)
            return
        # Write the wire bytes as they came: the file holds what was on the bus.
        self._write(item.key, model, item.data, item.t_ns)
        self._note(msg)

    def _note(self, msg: BaseModel) -> None:
        """Schedule the queries a message calls for."""
        if isinstance(msg, (Feedback, Result)) and msg.goal_id not in self._goal_ids:
            self._goal_ids.add(msg.goal_id)
            self._queries.put("status")
        elif isinstance(msg, ServoStatus) and msg.goal_id:
            self._goal_ids.add(msg.goal_id)
        elif isinstance(msg, WorldInfo):
            self._world_written = True
        elif (not self._world_written and not self._world_pending
              and time.monotonic() - self._last_world_try > 5.0):
            # Started before the sim: ask again once the stack talks.
            self._world_pending = True
            self._queries.put("world")

    def _channel(self, key: str, model: type[BaseModel]) -> int:
        assert self._writer is not None
        name = model.__name__
        sid = self._schema_ids.get(name)
        if sid is None:
            sid = self._writer.register_schema(
                name=name, encoding=SCHEMA_ENCODING,
                data=json.dumps(model.model_json_schema()).encode())
            self._schema_ids[name] = sid
        cid = self._channel_ids.get(key)
        if cid is None:
            cid = self._writer.register_channel(topic=key, message_encoding=MESSAGE_ENCODING,
                                                schema_id=sid)
            self._channel_ids[key] = cid
            with self._lock:
                self.stats.messages.setdefault(key, 0)
        return cid

    def _write(self, key: str, model: type[BaseModel], data: bytes, t_ns: int) -> None:
        cid = self._channel(key, model)
        assert self._writer is not None
        self._writer.add_message(channel_id=cid, log_time=t_ns, data=data, publish_time=t_ns)
        self._bump(self.stats.messages, key)

    # -- query thread ----------------------------------------------------------------------------
    def _query_loop(self) -> None:
        while True:
            what = self._queries.get()
            if what is None:
                return
            if self._closing.is_set():
                continue  # stopping: the session is about to close, do not wait on servers
            try:
                if what == "world":
                    self._last_world_try = time.monotonic()
                    msg: BaseModel = call(self.session, self.keys.sim_world, WorldRequest(), WorldInfo,
                                          timeout=self.query_timeout)
                    key = self.keys.sim_world
                else:
                    msg = call(self.session, self.keys.servo_status, StatusRequest(), ServoStatus,
                               timeout=self.query_timeout)
                    key = self.keys.servo_status
            except CallError as exc:
                with self._lock:
                    self.stats.queries_failed += 1
                log.info("recorder: %s query failed: %s", what, exc.reason)
                continue
            except Exception as exc:  # session closing under us
                with self._lock:
                    self.stats.queries_failed += 1
                log.info("recorder: %s query failed: %r", what, exc)
                continue
            finally:
                if what == "world":
                    self._world_pending = False
            with self._cv:
                self._q.append(_Decoded(key, msg, time.time_ns()))
                self._cv.notify()


# -- reader ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Entry:
    """One recorded message: wall-clock log time (ns) and the decoded model."""

    log_time_ns: int
    msg: Any


@dataclass
class Recording:
    """A recording in memory: per-topic lists of decoded messages in log-time order.

    ``topics`` is keyed by the full key expression; :meth:`get` / :meth:`messages` take the key
    suffix (``"cmd_vel"``) so callers need not know the robot name.
    """

    path: Path
    namespace: str
    topics: dict[str, list[Entry]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    truncated: bool = False

    def key(self, suffix: str) -> str:
        return f"{self.namespace}/{suffix}" if self.namespace else suffix

    def get(self, suffix: str) -> list[Entry]:
        return self.topics.get(self.key(suffix), [])

    def messages(self, suffix: str) -> list[Any]:
        return [e.msg for e in self.get(suffix)]

    def suffix(self, topic: str) -> str:
        p = self.namespace + "/"
        return topic[len(p):] if self.namespace and topic.startswith(p) else topic

    def counts(self) -> dict[str, int]:
        return {t: len(v) for t, v in self.topics.items()}

    def __iter__(self) -> Iterator[tuple[str, list[Entry]]]:
        return iter(self.topics.items())


def read_recording(path: str | Path, *, topics: list[str] | None = None,
                   decode_images: bool = True) -> Recording:
    """Read a recording. ``topics``: only these key suffixes. ``decode_images=False`` leaves
    camera frames out (plots do not need them and they are the bulk of a file).

    Messages are decoded by their schema name; one that does not decode is counted in
    ``undecodable`` and skipped. Channels with no messages are listed with an empty list. A file
    cut short (recorder killed) is read up to its last complete chunk: ``truncated`` is set.
    """
    p = Path(path)
    try:
        return _read_indexed(p, topics, decode_images)
    except FileNotFoundError:
        raise
    except Exception as exc:
        log.info("%s: no usable summary (%s): reading it as a stream", p, exc)
        return _read_stream(p, topics, decode_images)


def _add(rec: Recording, topic: str, schema_name: str, encoding: str, log_time: int, data: bytes,
         wanted: set[str] | None, skip: str | None) -> None:
    if (wanted is not None and topic not in wanted) or topic == skip:
        return
    rec.schemas.setdefault(topic, schema_name)
    model = MODELS_BY_NAME.get(schema_name)
    if model is None or encoding != MESSAGE_ENCODING:
        rec.undecodable[topic] = rec.undecodable.get(topic, 0) + 1
        return
    try:
        msg = decode(data, model)
    except DecodeError:
        rec.undecodable[topic] = rec.undecodable.get(topic, 0) + 1
        return
    rec.topics.setdefault(topic, []).append(Entry(log_time, msg))


def _filters(rec: Recording, topics: list[str] | None,
             decode_images: bool) -> tuple[set[str] | None, str | None]:
    wanted = {rec.key(s) for s in topics} if topics is not None else None
    return wanted, (None if decode_images else rec.key(IMAGE_SUFFIX))


def _read_indexed(p: Path, topics: list[str] | None, decode_images: bool) -> Recording:
    with p.open("rb") as f:
        reader = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        rec = Recording(p, meta.get(METADATA_NAME, {}).get("namespace", ""), metadata=meta)
        wanted, skip = _filters(rec, topics, decode_images)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary section")
        for ch in summary.channels.values():
            if wanted is None or ch.topic in wanted:
                sch = summary.schemas.get(ch.schema_id)
                rec.topics.setdefault(ch.topic, [])
                rec.schemas[ch.topic] = sch.name if sch is not None else ""
        for schema, channel, message in reader.iter_messages(
                topics=sorted(wanted) if wanted is not None else None, log_time_order=True):
            _add(rec, channel.topic, schema.name if schema is not None else "", channel.message_encoding,
                 message.log_time, message.data, wanted, skip)
    return rec


def _read_stream(p: Path, topics: list[str] | None, decode_images: bool) -> Recording:
    """Salvage: every record up to the first broken one, in file order, then sorted by log time."""
    from mcap import records as r
    from mcap.stream_reader import StreamReader

    schemas: dict[int, r.Schema] = {}
    channels: dict[int, r.Channel] = {}
    meta: dict[str, dict[str, str]] = {}
    messages: list[r.Message] = []
    truncated = False
    with p.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, r.Schema):
                    schemas[record.id] = record
                elif isinstance(record, r.Channel):
                    channels[record.id] = record
                elif isinstance(record, r.Metadata):
                    meta[record.name] = dict(record.metadata)
                elif isinstance(record, r.Message):
                    messages.append(record)
        except Exception as exc:
            truncated = True
            log.warning("%s: cut short (%s); read %d messages before that", p, exc, len(messages))
    if not schemas and not channels and not messages:
        raise ValueError("no readable records (not MCAP, or cut short before its first chunk)")
    rec = Recording(p, meta.get(METADATA_NAME, {}).get("namespace", ""), metadata=meta, truncated=truncated)
    wanted, skip = _filters(rec, topics, decode_images)
    for ch in channels.values():
        if wanted is None or ch.topic in wanted:
            rec.topics.setdefault(ch.topic, [])
            sch = schemas.get(ch.schema_id)
            rec.schemas[ch.topic] = sch.name if sch is not None else ""
    messages.sort(key=lambda m: m.log_time)
    for m in messages:
        ch = channels.get(m.channel_id)
        if ch is None:
            continue
        sch = schemas.get(ch.schema_id)
        _add(rec, ch.topic, sch.name if sch is not None else "", ch.message_encoding, m.log_time, m.data,
             wanted, skip)
    return rec


# -- CSV export -----------------------------------------------------------------------------------

# Per-model list fields exploded into one row per element (the rest of the message repeated).
_EXPLODE: dict[str, tuple[str, str]] = {
    "TagDetections": ("detections", "detection"),
    "WorldInfo": ("tags", "tag"),
}
_IMAGE_FIELDS = {"header", "width", "height"}


def flatten(obj: Any, prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    """Nested dicts/lists -> dotted keys: ``{"header": {"stamp": 1}}`` -> ``{"header.stamp": 1}``;
    lists get their index (``corners.0.u``); None stays a (blank) cell."""
    out = {} if out is None else out
    if isinstance(obj, dict):
        if not obj and prefix:
            out[prefix] = ""
        for k, v in obj.items():
            flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    elif isinstance(obj, (list, tuple)):
        if not obj and prefix:
            out[prefix] = ""
        for i, v in enumerate(obj):
            flatten(v, f"{prefix}.{i}" if prefix else str(i), out)
    else:
        out[prefix] = "" if obj is None else obj
    return out


def rows_of(entry: Entry) -> list[dict[str, Any]]:
    """CSV rows of one message: images without pixels; detections / world tags one row each
    (a frame without detections keeps one row with blank ``detection.*`` cells, so every
    processed frame is in the file)."""
    msg = entry.msg
    name = type(msg).__name__
    if name == "Image":
        d = msg.model_dump(mode="json", include=_IMAGE_FIELDS)  # never the pixels
    else:
        d = msg.model_dump(mode="json")
    base = {"log_time_ns": entry.log_time_ns}
    if name in _EXPLODE:
        list_field, col = _EXPLODE[name]
        items = d.pop(list_field)
        common = flatten(d, out=dict(base))
        common[f"n_{list_field}"] = len(items)
        if not items:
            return [common]
        return [flatten(it, col, dict(common)) for it in items]
    return [flatten(d, out=dict(base))]


def export_csv(rec: Recording, out_dir: str | Path) -> dict[str, Path]:
    """One CSV per channel (``cmd_vel.csv``, ``servo_feedback.csv``, ...); returns topic -> file.
    Columns: the union of the rows' dotted keys, in first-seen order."""
    import csv

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files: dict[str, Path] = {}
    for topic, entries in rec.topics.items():
        rows = [r for e in entries for r in rows_of(e)]
        cols: dict[str, None] = {"log_time_ns": None}
        for r in rows:
            cols.update(dict.fromkeys(r))
        # a None sub-message ("goal": "") next to the same field's columns ("goal.tag_id") elsewhere
        parts = [c.split(".") for c in cols]
        nested = {".".join(p[:i]) for p in parts for i in range(1, len(p))}
        for c in [c for c in cols if c in nested]:
            del cols[c]
        if len(cols) == 1:
            model = MODELS_BY_NAME.get(rec.schemas.get(topic, ""))
            if model is not None:
                cols.update(dict.fromkeys(model.model_fields))  # empty channel: the top-level names
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", rec.suffix(topic)).strip("_") or "topic"
        path = out / f"{name}.csv"
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(cols), restval="", extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        files[topic] = path
    return files
