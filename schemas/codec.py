"""msgpack encoding of the wire models, with one error type for everything malformed."""

from __future__ import annotations

import struct
from typing import TypeVar

import msgpack
from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound=BaseModel)


class DecodeError(ValueError):
    """Raised by :func:`decode` for any payload that is not a valid message of the model.

    ``str(err)`` names the model and every offending field (dotted path), e.g.
    ``TagDetection: corners: List should have at least 4 items after validation, not 3``.
    ``err.fields`` holds the dotted field paths.
    """

    def __init__(self, model: str, message: str, fields: tuple[str, ...] = ()) -> None:
        super().__init__(f"{model}: {message}")
        self.model = model
        self.fields = fields


def encode(msg: BaseModel) -> bytes:
    """Serialize a model to msgpack bytes (field names as map keys, bytes as bin)."""
    return msgpack.packb(msg.model_dump(mode="python"), use_bin_type=True)


BIG_BYTES = 1024  # a top-level bytes field this long is its own part in encode_parts


def _bin_header(n: int) -> bytes:
    """msgpack's bin header for ``n`` bytes (the smallest format, as msgpack.packb picks it)."""
    if n < 1 << 8:
        return struct.pack(">BB", 0xC4, n)
    if n < 1 << 16:
        return struct.pack(">BH", 0xC5, n)
    return struct.pack(">BI", 0xC6, n)


def encode_parts(msg: BaseModel) -> list[bytes]:
    """:func:`encode` in pieces whose concatenation is exactly ``encode(msg)``: every top-level
    bytes field of >= ``BIG_BYTES`` (an image's pixels) is a piece of its own, the original object,
    not copied; the rest is packed around it. A writer that copies the pieces into one buffer (a
    shared-memory frame, services/common/shm.py) then copies the pixels once, not three times."""
    fields = msg.model_dump(mode="python")
    parts: list[bytes] = []
    packer = msgpack.Packer(use_bin_type=True)
    head = bytearray(packer.pack_map_header(len(fields)))
    for key, value in fields.items():
        head += packer.pack(key)
        if isinstance(value, bytes) and len(value) >= BIG_BYTES:
            head += _bin_header(len(value))
            parts += [bytes(head), value]
            head = bytearray()
        else:
            head += packer.pack(value)
    if head:
        parts.append(bytes(head))
    return parts


def _loc(loc: tuple) -> str:
    return ".".join(str(p) for p in loc) or "<root>"


def decode(data: bytes | bytearray | memoryview, model: type[M]) -> M:
    """Parse msgpack bytes into ``model``; raise :class:`DecodeError` when malformed."""
    name = model.__name__
    try:
        obj = msgpack.unpackb(bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise DecodeError(name, f"not msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise DecodeError(name, f"expected a map, got {type(obj).__name__}")
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        errs = exc.errors(include_url=False)
        fields = tuple(_loc(e["loc"]) for e in errs)
        text = "; ".join(f"{_loc(e['loc'])}: {e['msg']}" for e in errs[:5])
        if len(errs) > 5:
            text += f"; (+{len(errs) - 5} more)"
        raise DecodeError(name, text, fields) from None
    except (TypeError, ValueError) as exc:
        raise DecodeError(name, str(exc)) from None
