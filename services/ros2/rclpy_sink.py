"""A :class:`~services.ros2.convert.Ros` tree -> an rclpy message instance (runs under .venv-ros2).

rclpy's generated classes take keyword fields and default the rest; two shortcuts keep images
cheap: ``bytes`` for a ``uint8[]`` becomes ``array.array('B')`` (the setter's fast path: no
per-byte check), and an int for a ``byte``/``octet`` field becomes one byte.
"""

from __future__ import annotations

import array
import functools
import importlib

from services.ros2.convert import Ros


@functools.cache
def message_class(type_name: str) -> type:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs.msg.Image`` (also ``pkg/action/Servo_Feedback``)."""
    pkg, kind, name = type_name.split("/")
    mod = importlib.import_module(f"{pkg}.{kind}")
    if kind == "action" and "_" in name:  # Servo_Feedback -> Servo.Feedback
        base, part = name.rsplit("_", 1)
        return getattr(getattr(mod, base), part)
    return getattr(mod, name)


@functools.cache
def _field_types(cls: type) -> dict[str, str]:
    return dict(cls.get_fields_and_field_types())  # type: ignore[attr-defined]


def build(tree: Ros, type_override: dict[str, str] | None = None) -> object:
    """The rclpy instance of ``tree``; ``type_override`` maps a type name to another of the
    identical definition (tf2_msgs/msg/TFMessage -> ibvs_interfaces/msg/TFMessage where tf2_msgs
    is not installed)."""
    name = (type_override or {}).get(tree.type, tree.type)
    cls = message_class(name)
    types = _field_types(cls)
    kw: dict[str, object] = {}
    for k, v in tree.fields.items():
        if isinstance(v, Ros):
            v = build(v, type_override)
        elif isinstance(v, list) and v and isinstance(v[0], Ros):
            v = [build(x, type_override) for x in v]
        elif isinstance(v, bytes | bytearray | memoryview) and types.get(k) == "sequence<uint8>":
            v = array.array("B", v)
        elif isinstance(v, int) and types.get(k) == "octet":
            v = bytes([v])
        kw[k] = v
    return cls(**kw)
