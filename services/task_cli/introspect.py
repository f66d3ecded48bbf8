"""What ``ibvs keys``, ``echo``, ``hz``, ``params`` and ``diag`` share: which model a key carries,
how a message reads for a human (units from the schema's field descriptions), and its JSON line
(the wire model itself: field names and nesting as in ``ibvs schemas``).

Pure functions: the commands wire them to the bus, tests call them without zenoh.
"""

from __future__ import annotations

import base64
import json
import math
from dataclasses import dataclass
from typing import Any

import msgpack
from pydantic import BaseModel

from schemas import (
    Diagnostics,
    DiagnosticsRequest,
    Image,
    Keys,
    ParamsRequest,
    ParamsResponse,
    ServoStatus,
    StatusRequest,
    WorldInfo,
    WorldRequest,
)
from schemas.keys import topic_models

# Keys that are read by a query, not streamed: relative key -> (request model, reply model).
QUERIED: dict[str, tuple[type[BaseModel], type[BaseModel]]] = {
    "sim/world": (WorldRequest, WorldInfo),
    "servo/status": (StatusRequest, ServoStatus),
    "servo/params": (ParamsRequest, ParamsResponse),
}


@dataclass(frozen=True)
class KeySpec:
    rel: str  # relative to ibvs/<robot>
    key: str  # absolute
    model: type[BaseModel] | None
    request: type[BaseModel] | None = None  # set: read by a query (get) instead of a subscription


def resolve_key(keys: Keys, rel: str) -> KeySpec:
    """``tags`` -> ``ibvs/<robot>/tags`` and its model. An absolute ``ibvs/<robot>/...`` key is
    accepted too. Unknown keys resolve with ``model=None`` (raw samples)."""
    rel = rel.strip().strip("/")
    if rel.startswith(keys.ns + "/"):
        rel = rel[len(keys.ns) + 1:]
    if rel in QUERIED:
        req, model = QUERIED[rel]
        return KeySpec(rel, f"{keys.ns}/{rel}", model, req)
    if rel.startswith("diag/") and "*" not in rel:
        return KeySpec(rel, f"{keys.ns}/{rel}", Diagnostics, DiagnosticsRequest)
    return KeySpec(rel, f"{keys.ns}/{rel}", topic_models().get(rel))


# Who publishes or serves what, by role (docs/robot.md), for "is it running?" hints.
OWNER = {"camera/image": "camera", "camera/info": "camera", "imu": "vehicle", "robot/info": "vehicle",
         "state": "simulator", "sim/world": "simulator", "sim/reset": "simulator", "sim/resume": "simulator",
         "tags": "detector", "cmd_vel": "controller", "servo/feedback": "controller",
         "servo/result": "controller", "servo/status": "controller", "servo/params": "controller",
         "servo/goal": "controller", "servo/cancel": "controller"}
ROLE_HINT = {
    "camera": "is the robot's camera running (`ibvs sim`, or a camera driver such as `ibvs camera`)?",
    "vehicle": "is the robot's vehicle running (`ibvs sim`, or a vehicle driver)?",
    "simulator": "is `ibvs sim` running? (only a simulated robot has ground truth, reset and a world)",
}


def owner_hint(rel: str) -> str:
    svc = OWNER.get(rel) or (rel.split("/", 1)[1] if rel.startswith("diag/") else None)
    if svc in ROLE_HINT:
        return ROLE_HINT[svc]
    return f"is `ibvs {svc}` running?" if svc else "does anything publish it?"


def known_keys() -> list[str]:
    return sorted(set(topic_models()) | set(QUERIED) | {"diag/<service>"})


def model_for_sample(keys: Keys, key: str) -> type[BaseModel] | None:
    """The model of a sample seen on absolute ``key`` (None when the key is not ours)."""
    if not key.startswith(keys.ns + "/"):
        return None
    return topic_models().get(key[len(keys.ns) + 1:])


def stamp_of(obj: Any) -> float | None:
    """``header.stamp`` or ``stamp`` of a decoded message (a model or the raw msgpack map)."""
    if isinstance(obj, BaseModel):
        h = getattr(obj, "header", None)
        if isinstance(h, BaseModel):
            return float(h.stamp)  # type: ignore[attr-defined]
        s = getattr(obj, "stamp", None)
        return float(s) if isinstance(s, int | float) and not isinstance(s, bool) else None
    if isinstance(obj, dict):
        h = obj.get("header")
        if isinstance(h, dict) and isinstance(h.get("stamp"), int | float):
            return float(h["stamp"])
        s = obj.get("stamp")
        if isinstance(s, int | float) and not isinstance(s, bool):
            return float(s)
    return None


def raw_stamp(payload: bytes) -> float | None:
    """The stamp of a raw msgpack payload without validating it (``ibvs keys``, ``ibvs hz``)."""
    try:
        return stamp_of(msgpack.unpackb(payload, raw=False))
    except Exception:
        return None


# -- JSON: the wire model ------------------------------------------------------------------------


def _json_default(v: Any) -> Any:
    if isinstance(v, bytes | bytearray | memoryview):
        return base64.b64encode(bytes(v)).decode("ascii")  # JSON Schema: string, format binary
    raise TypeError(f"not JSON serializable: {type(v).__name__}")


def to_json(msg: BaseModel) -> str:
    """One line of JSON that validates against ``ibvs schemas`` for the message's model (bytes as
    base64, the only field JSON cannot carry as it is)."""
    return json.dumps(msg.model_dump(mode="python"), default=_json_default, separators=(", ", ": "))


# -- human-readable ------------------------------------------------------------------------------


def _num(v: float | int) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return f"{v:.6g}" if math.isfinite(v) else str(v)


def _scalar(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool | int | float):
        return _num(v)
    if isinstance(v, str):
        return json.dumps(v) if (not v or v.strip() != v or ":" in v or "#" in v) else v
    if isinstance(v, bytes):
        return f"<{len(v)} bytes>"
    if isinstance(v, list):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_scalar(x)}" for k, x in v.items()) + "}"
    if isinstance(v, BaseModel):
        return _inline(v)
    return str(v)


def _flat(m: Any) -> bool:
    """A small model of scalars only (Vector3, Quaternion, Point2, Features): one line."""
    return isinstance(m, BaseModel) and all(
        not isinstance(getattr(m, f), BaseModel | list | dict | bytes) for f in type(m).model_fields)


def _inline(m: BaseModel) -> str:
    return "{" + ", ".join(f"{f}: {_scalar(getattr(m, f))}" for f in type(m).model_fields) + "}"


def _comment(desc: str | None) -> str:
    return f"  # {desc}" if desc else ""


def render(msg: BaseModel, indent: int = 0) -> list[str]:
    """YAML-like lines, each number with its unit: the schema's field description follows as a
    comment (``stamp: 12.4  # time of the data, seconds, robot clock (RobotInfo.clock)``)."""
    pad = " " * indent
    out: list[str] = []
    for name, info in type(msg).model_fields.items():
        v = getattr(msg, name)
        c = _comment(info.description)
        # a model inlines when its fields carry no unit of their own (Vector3, Quaternion):
        # Header's stamp (s) gets its own line
        if isinstance(v, BaseModel) and not (_flat(v) and not any(
                f.description for f in type(v).model_fields.values())):
            out.append(f"{pad}{name}:{c}")
            out += render(v, indent + 2)
        elif isinstance(v, list) and v and all(isinstance(x, BaseModel) for x in v):
            if all(_flat(x) for x in v) and len(v) <= 8:
                out.append(f"{pad}{name}: [{', '.join(_inline(x) for x in v)}]{c}")
            else:
                out.append(f"{pad}{name}:{c}")
                for x in v:
                    lines = render(x, indent + 4)
                    out.append(f"{pad}  - {lines[0].lstrip()}" if lines else f"{pad}  - {{}}")
                    out += lines[1:]
        elif isinstance(v, dict) and len(v) > 4:
            out.append(f"{pad}{name}:{c}")
            out += [f"{pad}  {k}: {_scalar(x)}" for k, x in v.items()]
        else:
            out.append(f"{pad}{name}: {_scalar(v)}{c}")
    return out


def image_summary(img: Image) -> str:
    """A camera frame in one line, never its bytes."""
    data = img.data
    sample = data[:: max(1, len(data) // 4096)]  # ~4096 pixels are enough for a mean
    mean = sum(sample) / max(1, len(sample))
    return (f"Image seq {img.header.seq} stamp {img.header.stamp:.3f} s frame {img.header.frame_id or '-'}: "
            f"{img.width}x{img.height} px {img.encoding}, {len(data)} bytes, mean grey {mean:.1f} (0-255)")


def human(msg: BaseModel) -> str:
    if isinstance(msg, Image):
        return image_summary(msg)
    return "\n".join(render(msg))
