"""What the view server tells the page: wire messages -> compact JSON-able dicts (pure).

The page protocol (one WebSocket, ``/ws``):

- server -> page, text: ``{"type": "update", "slots": {name: value}, "events": [...]}``. A slot
  holds the newest value of one thing (``tags``, ``state``, ``servo``, ``stack``, ``info``); a
  slow page only ever gets the newest. ``events`` are the current goal's feedback points for the
  charts (``{"kind": "fb", ...}``, bounded per page) and notices.
- server -> page, binary: one camera frame: uint32 LE ``n``, ``n`` bytes of JSON
  (``seq``, ``stamp``, ``width``, ``height``), then the JPEG. Only the newest frame is sent,
  and only while the page has fewer than 2 frames unacknowledged: the page answers every frame
  it drew with ``{"type": "ack"}``.
- server -> page, text: ``{"type": "reply", "req": id, "ok": bool, "message": str}`` answers
  the page's own request.
- page -> server, text: ``{"type": "goal" | "cancel" | "reset", "req": id, ...form fields}``,
  ``{"type": "ack"}``.
"""

from __future__ import annotations

import json
import struct

from schemas import Feedback, Result, State, TagDetections
from services.common.frames import rpy_deg


def tags_slot(msg: TagDetections) -> dict:
    return {"seq": msg.header.seq, "stamp": msg.header.stamp,
            "width": msg.image_width, "height": msg.image_height,
            "detections": [{"id": d.id, "family": d.family,
                            "corners": [[c.u, c.v] for c in d.corners],
                            "center": [d.center.u, d.center.v]} for d in msg.detections]}


def state_slot(msg: State) -> dict:
    p = msg.body.position
    return {"stamp": msg.header.stamp, "x": p.x, "y": p.y, "z": p.z,
            "yaw_deg": rpy_deg(msg.body.orientation)[2]}


def feedback_point(fb: Feedback) -> dict:
    """One chart point and the running status, features by name (``Feedback.feature_rows``)."""
    rows = fb.feature_rows()
    c = fb.command
    return {"kind": "fb", "goal_id": fb.goal_id, "t": fb.stamp, "phase": fb.phase,
            "tag_visible": fb.tag_visible, "error_norm": fb.error_norm,
            "names": [r[0] for r in rows], "units": [r[1] for r in rows], "e": [r[4] for r in rows],
            "v": {"vx": c.linear.x, "vy": c.linear.y, "vz": c.linear.z, "wz": c.angular.z},
            "s_star_corners": [[p.u, p.v] for p in fb.s_star_corners]}


def running_slot(fb: Feedback, tag_id: int | None) -> dict:
    pt = feedback_point(fb)
    pt.update(state="running", tag_id=tag_id)
    del pt["kind"]
    return pt


def result_slot(res: Result) -> dict:
    return {"state": "done", "goal_id": res.goal_id, "status": res.status, "message": res.message,
            "final_error": res.final_error, "final_error_rotation": res.final_error_rotation,
            "duration_s": res.duration_s, "iterations": res.iterations}


def ended_slot(status: str, message: str, goal_id: str | None = None) -> dict:
    """A goal that ended without a Result (REJECTED before acceptance, server lost, timeout)."""
    return {"state": "done", "goal_id": goal_id, "status": status, "message": message,
            "final_error": None, "final_error_rotation": None, "duration_s": None, "iterations": 0}


def frame_packet(seq: int, stamp: float, width: int, height: int, jpeg: bytes) -> bytes:
    head = json.dumps({"seq": seq, "stamp": stamp, "width": width, "height": height}).encode()
    return struct.pack("<I", len(head)) + head + jpeg


def parse_frame_packet(data: bytes) -> tuple[dict, bytes]:
    """Inverse of :func:`frame_packet` (tests, bench)."""
    (n,) = struct.unpack_from("<I", data)
    return json.loads(data[4:4 + n]), data[4 + n:]
