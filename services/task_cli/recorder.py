"""Record every key of a robot's namespace to MCAP: the rosbag of this stack.

Two kinds of file (the reader, :mod:`services.task_cli.mcap_reader`, returns the same wire models
from both):

- ``foxglove`` (default): what Foxglove decodes, channel by channel (:mod:`services.foxglove.convert`):
  camera frames as ``foxglove.RawImage``, every other wire message as ``json`` with its JSON
  Schema, plus derived channels (calibration, image annotations, transforms, scene). ``log_time``
  = the header stamps, in the robot's clock (``RobotInfo.clock``: sim time for the sim; what a
  user scrubs), ``publish_time`` = wall clock at reception,
  ``sequence`` = the camera frame's seq.
- ``raw`` (``--raw``): the exact wire copy: one channel per key, message encoding ``msgpack``, the
  payload as it was on the bus, schema = the model's JSON schema; ``log_time`` = ``publish_time``
  = wall clock at reception (the robot's stamps are inside the payloads).

Both: ``sim/world`` and ``servo/status`` are not streams: the recorder queries them (world once at
start, from a robot whose ``robot/info`` offers it; status at start and on every new goal id seen
in feedback/results) and writes the replies on their keys; ``diag/<service>`` is queried every
:data:`DIAG_PERIOD_S`; so a recording is self-contained. Metadata record ``ibvs``: robot, format,
image policy, recorder start time.

The file is written with Foxglove's ``mcap`` library, the messages are encoded by Foxglove's SDK
(``foxglove.messages``): the SDK's own MCAP sink takes a log time only (no publish time, no
sequence), and both are part of this file format.

Zenoh's callback only copies the payload and appends to a queue (it must not block or call
zenoh); a writer thread decodes, filters, converts and writes; a query thread does the ``get``\\ s
so a slow or missing server never stalls the writing. Unknown keys and undecodable payloads are
counted and skipped, never fatal. A failed write (full disk) stops the recording at once:
:attr:`Recorder.failed` holds the error, the part already written stays readable (salvage).
"""

from __future__ import annotations

import collections
import json
import logging
import queue
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh
from mcap.writer import CompressionType, Writer
from pydantic import BaseModel

from schemas import SERVICES, DecodeError, Keys, decode, encode
from schemas.keys import topic_models
from schemas.messages import (
    Diagnostics,
    DiagnosticsRequest,
    Feedback,
    Result,
    RobotInfo,
    ServoStatus,
    StatusRequest,
    WorldInfo,
    WorldRequest,
)
from services.common.bus import CallError, Node, RateLimitedLog, call
from services.foxglove.convert import ACCEPTED_SUFFIX, IMAGE_SUFFIX, Converter, wire_models

log = logging.getLogger(__name__)

RAW_MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "ibvs"
Format = Literal["foxglove", "raw"]
# Bounded so that a stalled disk cannot eat all memory; overflow is counted in ``stats.dropped``.
QUEUE_MAX = 20000
DIAG_PERIOD_S = 5.0  # wall s between diag/<service> queries


def recorded_models() -> dict[str, type[BaseModel]]:
    """Key suffix -> model of every key a recording can hold."""
    return wire_models()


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
    """What a recording holds and what it skipped. Counts are per full (wire) key expression."""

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
    ``fmt``: ``"foxglove"`` (default) or ``"raw"`` (msgpack wire copy). :meth:`write` adds a
    message from the caller (e.g. the demo's :class:`GoalAccepted` on ``servo/accepted``).
    """

    def __init__(self, source: Node | zenoh.Session, keys: Keys, path: str | Path,
                 images: str | ImagePolicy = "every-10", *, fmt: Format = "foxglove",
                 query_timeout: float = 2.0, flush_s: float = 1.0,
                 compression: CompressionType = CompressionType.ZSTD) -> None:
        if fmt not in ("foxglove", "raw"):
            raise ValueError(f"format: {fmt!r} is not foxglove or raw")
        self.keys = keys
        self.path = Path(path)
        self.images = ImagePolicy.parse(images)
        self.fmt: Format = fmt
        self.query_timeout = query_timeout
        self.flush_s = flush_s
        self.compression = compression
        self.failed: OSError | None = None  # the write error that ended the recording
        self.failed_event = threading.Event()
        self._source = source
        self._ns = keys.ns + "/"
        self._models = recorded_models()
        self._image_key = self._ns + IMAGE_SUFFIX
        self._converter = Converter(keys.ns)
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
        """Open the file and start recording. Raises OSError when the file cannot be written."""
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
            "format": self.fmt, "log_time": "stamp" if self.fmt == "foxglove" else "wall",
            "started_wall": f"{self.stats.started_wall:.6f}",
        })
        # Channels of every known stream up front: a zero count in the summary says "nothing came".
        for suffix, model in topic_models().items():
            self._declare(self._ns + suffix, model)
        if self.fmt == "foxglove":
            for spec in self._converter.specs.values():
                if spec.derived:
                    self._fox_channel(spec)
        self._writer.flush()  # schemas, channels and metadata on disk: even a recording cut at once
        self._file.flush()  # lists its channels
        self._threads = [threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True),
                         threading.Thread(target=self._query_loop, name="recorder-queries", daemon=True)]
        for t in self._threads:
            t.start()
        self._sub = self.session.declare_subscriber(self.keys.all, self._on_sample)
        # World and status once at start (queries on the query thread, not here).
        self._world_pending = True
        self._queries.put("world")
        self._queries.put("status")
        log.info("recording %s to %s (%s, images %s)", self.keys.all, self.path, self.fmt, self.images)
        return self

    def stop(self) -> RecordStats:
        """Stop receiving, write what is queued, close the file. Idempotent. After a failed write
        the file is closed as it is (no summary: readers salvage it)."""
        if not self._started or self._stopping.is_set():
            return self.stats
        self._undeclare()
        self._closing.set()
        self._queries.put(None)
        self._threads[1].join(self.query_timeout + 1.0)
        self._stopping.set()
        with self._cv:
            self._cv.notify_all()
        self._threads[0].join()
        assert self._writer is not None
        if self.failed is None:
            try:
                self._writer.finish()
                self._file.close()
            except OSError as exc:
                self._fail(exc)
        if self.failed is not None:
            try:
                self._file.close()
            except OSError:
                pass  # the buffered tail cannot be written either: the reader salvages the rest
        self.stats.stopped_wall = time.time()
        log.info("recorded %d messages to %s", self.stats.total, self.path)
        return self.stats

    def _undeclare(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:  # the session may be closed already
                pass
            self._sub = None

    def _fail(self, exc: OSError) -> None:
        if self.failed is None:
            self.failed = exc
            log.error("recorder: writing %s failed: %s", self.path, exc)
        self.failed_event.set()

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
                if self.failed is not None:
                    return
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
            try:
                if item is not None:
                    try:
                        self._handle(item)
                        dirty = True
                    except OSError:
                        raise
                    except Exception:
                        log.exception("recorder: could not write a message on %s", item.key)
                # Close a chunk every flush_s: a killed recorder loses at most that much.
                if dirty and time.monotonic() - last_flush > self.flush_s:
                    assert self._writer is not None
                    self._writer.flush()
                    self._file.flush()
                    last_flush, dirty = time.monotonic(), False
            except OSError as exc:  # full disk, I/O error: stop at the first failed write
                self._fail(exc)
                self._undeclare()
                with self._cv:
                    self._q.clear()
                return

    def _bump(self, table: dict[str, int], key: str) -> None:
        with self._lock:
            table[key] = table.get(key, 0) + 1

    def _handle(self, item: _Raw | _Decoded) -> None:
        if isinstance(item, _Decoded):
            self._write(item.key, item.msg, None, item.t_ns)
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
        # raw: write the wire bytes as they came, the file holds what was on the bus
        self._write(item.key, msg, item.data, item.t_ns)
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
        elif isinstance(msg, RobotInfo) and "world" not in msg.provides:
            # A camera, a MAVLink or ROS 2 vehicle: no sim/world to ask for, stop asking.
            self._world_written = True
        elif (not self._world_written and not self._world_pending
              and time.monotonic() - self._last_world_try > 5.0):
            # Started before the sim: ask again once the stack talks.
            self._world_pending = True
            self._queries.put("world")

    def _schema(self, name: str, encoding: str, data: bytes) -> int:
        assert self._writer is not None
        sid = self._schema_ids.get(name)
        if sid is None:
            sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
            self._schema_ids[name] = sid
        return sid

    def _declare(self, key: str, model: type[BaseModel]) -> None:
        """The channel(s) of a wire key, so that an empty channel is listed with a zero count."""
        if self.fmt == "raw":
            self._raw_channel(key, model)
        else:
            spec = self._converter.specs.get(key[len(self._ns):])
            if spec is not None:
                self._fox_channel(spec)
        with self._lock:
            self.stats.messages.setdefault(key, 0)

    def _raw_channel(self, key: str, model: type[BaseModel]) -> int:
        cid = self._channel_ids.get(key)
        if cid is None:
            assert self._writer is not None
            schema = json.dumps(model.model_json_schema()).encode()
            sid = self._schema(model.__name__, SCHEMA_ENCODING, schema)
            cid = self._writer.register_channel(topic=key, message_encoding=RAW_MESSAGE_ENCODING,
                                                schema_id=sid)
            self._channel_ids[key] = cid
        return cid

    def _fox_channel(self, spec: Any) -> int:
        cid = self._channel_ids.get(spec.topic)
        if cid is None:
            assert self._writer is not None
            sid = self._schema(spec.schema_name, spec.schema_encoding, spec.schema_data)
            cid = self._writer.register_channel(topic=spec.topic, message_encoding=spec.message_encoding,
                                                schema_id=sid)
            self._channel_ids[spec.topic] = cid
        return cid

    def _write(self, key: str, msg: BaseModel, wire: bytes | None, t_ns: int) -> None:
        assert self._writer is not None
        if key not in self.stats.messages:
            self._declare(key, type(msg))
        if self.fmt == "raw":
            cid = self._raw_channel(key, type(msg))
            self._writer.add_message(channel_id=cid, log_time=t_ns, publish_time=t_ns,
                                     data=wire if wire is not None else encode(msg))
        else:
            suffix = key[len(self._ns):]
            for out in self._converter.convert(suffix, msg):
                self._writer.add_message(channel_id=self._fox_channel(out.channel), log_time=out.log_time_ns,
                                         publish_time=t_ns, data=out.data, sequence=out.sequence)
        self._bump(self.stats.messages, key)

    # -- query thread ----------------------------------------------------------------------------
    def _query_loop(self) -> None:
        next_diag = time.monotonic() + 1.0
        while True:
            try:
                what = self._queries.get(timeout=max(0.05, next_diag - time.monotonic()))
            except queue.Empty:
                what = "diag"
            if what is None:
                return
            if self._closing.is_set() or self.failed is not None:
                continue  # stopping: the session is about to close, do not wait on servers
            if what == "diag":
                next_diag = time.monotonic() + DIAG_PERIOD_S
                self._query_diagnostics()
                continue
            try:
                if what == "world":
                    self._last_world_try = time.monotonic()
                    if not self._robot_has_world():
                        continue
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
            self._enqueue(key, msg)

    def _robot_has_world(self) -> bool:
        """Whether to ask ``sim/world``: only a robot whose ``robot/info`` offers it (a sim) serves it.
        No vehicle answering yet (a camera alone, a replay, a sim not up yet) is no failure: the
        world is asked again once the stack talks (:meth:`_note`); a vehicle without it (MAVLink,
        ROS 2) ends the asking."""
        from services.robot.capabilities import query_robot_info

        info = query_robot_info(self.session, self.keys, timeout=min(0.5, self.query_timeout))
        has = info is not None and "world" in info.provides
        if info is not None and not has:
            self._world_written = True
        return has

    def _query_diagnostics(self) -> None:
        """The services' counters, for the record (a service that is not running is no error)."""
        for service in SERVICES:
            try:
                d = call(self.session, self.keys.diag(service), DiagnosticsRequest(), Diagnostics,
                         timeout=min(0.5, self.query_timeout))
            except Exception as exc:  # absent service, session closing
                log.debug("recorder: diag/%s: %r", service, exc)
                continue
            self._enqueue(self.keys.diag(service), d)

    def _enqueue(self, key: str, msg: BaseModel) -> None:
        with self._cv:
            self._q.append(_Decoded(key, msg, time.time_ns()))
            self._cv.notify()


__all__ = ["Recorder", "RecordStats", "ImagePolicy", "recorded_models", "METADATA_NAME", "ACCEPTED_SUFFIX",
           "IMAGE_SUFFIX", "RAW_MESSAGE_ENCODING", "Format"]
