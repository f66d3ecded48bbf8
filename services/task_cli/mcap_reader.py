"""Read a recording back into wire models, whichever kind it is, even when it was cut short.

Both kinds of :mod:`services.task_cli.recorder` file give the same :class:`Recording`: per wire key,
the decoded models (``schemas``) in the order they were received, so plots and exports need not
know the kind:

- raw (``msgpack`` channels): payloads decoded by their schema name;
- foxglove: ``json`` channels validated by their schema name, ``foxglove.RawImage`` back to
  :class:`Image` (``header.seq`` from the record's ``sequence``); the derived channels
  (``<ns>/foxglove/*``) are not wire data and are left out.

:attr:`Entry.log_time_ns` is always the WALL clock at reception (the raw kind's log time, the
foxglove kind's publish time): the order messages came in, across sim resets. A file without a
usable summary (recorder killed, disk full) is read as a stream up to its first broken record:
``truncated`` is set.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from schemas import DecodeError, decode
from services.foxglove.convert import IMAGE_SUFFIX, MODELS_BY_NAME, NotWire, to_wire, topic_suffix
from services.task_cli.recorder import METADATA_NAME, RAW_MESSAGE_ENCODING

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Entry:
    """One recorded message: wall-clock reception time (ns) and the decoded model."""

    log_time_ns: int
    msg: Any


@dataclass
class Recording:
    """A recording in memory: per-topic lists of decoded messages in reception order.

    ``topics`` is keyed by the full key expression; :meth:`get` / :meth:`messages` take the key
    suffix (``"cmd_vel"``) so callers need not know the robot name. ``schemas``: topic -> wire
    model name. ``kind``: ``"raw"`` or ``"foxglove"``.
    """

    path: Path
    namespace: str
    topics: dict[str, list[Entry]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    truncated: bool = False
    kind: str = "raw"

    def key(self, suffix: str) -> str:
        return f"{self.namespace}/{suffix}" if self.namespace else suffix

    def get(self, suffix: str) -> list[Entry]:
        return self.topics.get(self.key(suffix), [])

    def messages(self, suffix: str) -> list[Any]:
        return [e.msg for e in self.get(suffix)]

    def suffix(self, topic: str) -> str:
        return topic_suffix(self.namespace, topic)

    def counts(self) -> dict[str, int]:
        return {t: len(v) for t, v in self.topics.items()}

    def __iter__(self) -> Iterator[tuple[str, list[Entry]]]:
        return iter(self.topics.items())


def read_recording(path: str | Path, *, topics: list[str] | None = None,
                   decode_images: bool = True) -> Recording:
    """Read a recording. ``topics``: only these key suffixes. ``decode_images=False`` leaves
    camera frames out (plots do not need them and they are the bulk of a file).

    A message that does not decode is counted in ``undecodable`` and skipped. Channels with no
    messages are listed with an empty list. A file cut short is read up to its last complete
    record (``truncated``)."""
    p = Path(path)
    try:
        return _read_indexed(p, topics, decode_images)
    except FileNotFoundError:
        raise
    except Exception as exc:
        log.info("%s: no usable summary (%s): reading it as a stream", p, exc)
        return _read_stream(p, topics, decode_images)


@dataclass(frozen=True)
class _Ch:
    topic: str
    message_encoding: str
    schema_name: str
    schema_data: bytes


class _Builder:
    """Collects channels and messages of either kind into a :class:`Recording`."""

    def __init__(self, p: Path, meta: dict[str, dict[str, str]], topics: list[str] | None,
                 decode_images: bool, truncated: bool = False) -> None:
        m = meta.get(METADATA_NAME, {})
        self.rec = Recording(p, m.get("namespace", ""), metadata=meta, truncated=truncated,
                             kind=m.get("format", "raw"))
        self.wanted = {self.rec.key(s) for s in topics} if topics is not None else None
        self.skip = None if decode_images else self.rec.key(IMAGE_SUFFIX)
        self._seen: list[tuple[int, int, str, Any]] = []  # (wall ns, file order, topic, model)

    def _wire_name(self, ch: _Ch) -> str | None:
        """The wire model name of a channel, None for a derived (non-wire) one."""
        suffix = self.rec.suffix(ch.topic)
        if ch.message_encoding == RAW_MESSAGE_ENCODING or ch.message_encoding == "json":
            return ch.schema_name if not suffix.startswith("foxglove/") else None
        if ch.schema_name == "foxglove.RawImage" and suffix == IMAGE_SUFFIX:
            return "Image"
        return None

    def channel(self, ch: _Ch) -> None:
        name = self._wire_name(ch)
        if name is None or (self.wanted is not None and ch.topic not in self.wanted):
            return
        self.rec.topics.setdefault(ch.topic, [])
        self.rec.schemas[ch.topic] = name

    def message(self, ch: _Ch, log_time: int, publish_time: int, sequence: int, data: bytes) -> None:
        topic = ch.topic
        if (self.wanted is not None and topic not in self.wanted) or topic == self.skip:
            return
        name = self._wire_name(ch)
        if name is None:
            return
        self.rec.schemas.setdefault(topic, name)
        try:
            if ch.message_encoding == RAW_MESSAGE_ENCODING:
                model = MODELS_BY_NAME.get(name)
                if model is None:
                    raise NotWire(name)
                msg, wall = decode(data, model), log_time
            else:
                msg = to_wire(self.rec.suffix(topic), ch.schema_name, ch.schema_data, ch.message_encoding,
                              data, sequence)
                wall = publish_time
        except (DecodeError, NotWire):
            self.rec.undecodable[topic] = self.rec.undecodable.get(topic, 0) + 1
            return
        self._seen.append((wall, len(self._seen), topic, msg))

    def finish(self) -> Recording:
        self._seen.sort(key=lambda s: (s[0], s[1]))
        for wall, _, topic, msg in self._seen:
            self.rec.topics.setdefault(topic, []).append(Entry(wall, msg))
        return self.rec


def _read_indexed(p: Path, topics: list[str] | None, decode_images: bool) -> Recording:
    with p.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            raise ValueError("no summary section")
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        b = _Builder(p, meta, topics, decode_images)
        chans: dict[int, _Ch] = {}
        for cid, ch in summary.channels.items():
            sch = summary.schemas.get(ch.schema_id)
            chans[cid] = _Ch(ch.topic, ch.message_encoding, sch.name if sch else "", sch.data if sch else b"")
            b.channel(chans[cid])
        wanted = sorted(b.wanted) if b.wanted is not None else None
        for _schema, channel, message in reader.iter_messages(topics=wanted, log_time_order=False):
            b.message(chans[channel.id], message.log_time, message.publish_time, message.sequence,
                      message.data)
    return b.finish()


def _read_stream(p: Path, topics: list[str] | None, decode_images: bool) -> Recording:
    """Salvage: every record up to the first broken one, in file order."""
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
    b = _Builder(p, meta, topics, decode_images, truncated=truncated)
    chans: dict[int, _Ch] = {}
    for cid, ch in channels.items():
        sch = schemas.get(ch.schema_id)
        chans[cid] = _Ch(ch.topic, ch.message_encoding, sch.name if sch else "", sch.data if sch else b"")
        b.channel(chans[cid])
    for m in messages:
        ch = chans.get(m.channel_id)
        if ch is not None:
            b.message(ch, m.log_time, m.publish_time, m.sequence, m.data)
    return b.finish()


__all__ = ["Entry", "Recording", "read_recording"]
