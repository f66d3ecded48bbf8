"""Wire schemas of aerial-ibvs: pydantic models encoded as msgpack.

>>> from schemas import Twist, Header, encode, decode
>>> t = Twist(header=Header(stamp=0.0, seq=1))
>>> decode(encode(t), Twist) == t
True
"""

from schemas.codec import DecodeError, decode, encode
from schemas.keys import (
    DEFAULT_ROBOT,
    PARTS,
    PIPELINE,
    ROBOT,
    ROBOT_ROLES,
    SERVICES,
    Keys,
    parts_alive,
    role_tokens,
)
from schemas.messages import *  # noqa: F403
from schemas.messages import (
    ALL_MESSAGES,
    MAX_COMMAND_LATENCY_S,
    TAG_FAMILIES,
    TAG_FAMILY_IDS,
    TEXT_MAX,
    clip,
    quat_norm,
    tag_id_range,
)

__all__ = ["DecodeError", "decode", "encode", "Keys", "DEFAULT_ROBOT", "SERVICES", "PARTS", "PIPELINE",
           "ROBOT",
           "ROBOT_ROLES", "parts_alive", "role_tokens", "ALL_MESSAGES",
           "TAG_FAMILIES", "TAG_FAMILY_IDS", "TEXT_MAX", "MAX_COMMAND_LATENCY_S", "clip", "quat_norm",
           "tag_id_range"] + [
               m.__name__ for m in ALL_MESSAGES]
