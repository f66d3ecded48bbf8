"""CSV export of a recording: one file per wire channel, dotted column names (``ibvs export``)."""

from __future__ import annotations

import csv
import re
from pathlib import Path
from typing import Any

from services.foxglove.convert import MODELS_BY_NAME
from services.task_cli.mcap_reader import Entry, Recording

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


__all__ = ["flatten", "rows_of", "export_csv"]
