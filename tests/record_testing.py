"""A synthetic flight on every recorded channel, for recorder / Foxglove tests (no sim needed).

The thesis' large-displacement case, exponentially converging, is published on every channel of
``topic_models()``; :func:`serve_world_and_status` serves ``sim/world``, ``robot/info`` and
``servo/status``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from schemas import (
    CameraInfo,
    Features,
    Feedback,
    Goal,
    Header,
    Image,
    Imu,
    Point2,
    Pose,
    Quaternion,
    Result,
    RobotInfo,
    RobotInfoRequest,
    ServoStatus,
    State,
    StatusRequest,
    TagDetection,
    TagDetections,
    TagInfo,
    Twist,
    Vector3,
    WorldInfo,
    WorldRequest,
)
from schemas.keys import topic_models
from services.common.bus import Node
from services.common.frames import Rz
from services.common.geometry import matrix_to_quat

GOAL_ID = "g-synthetic"
RATE_HZ = 20.0
T_ACCEPT = 1.0  # sim s
# Camera optical frame in the body: image-right = body -y, image-down = body -x, optical axis down.
R_BC = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_BC = np.array([0.0, 0.0, -0.05])
GOAL = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), tolerance_translation=1e-3,
            tolerance_rotation=5e-3)
WORLD = WorldInfo(tags=[TagInfo(id=0, size=0.2, position=Vector3(), yaw=0.0)])
# what a sim says of itself (services/sim/simulator.py ROBOT_INFO): the recorder asks sim/world of it
ROBOT_INFO = RobotInfo(name="test", kind="sim", clock="sim", max_speed=2.0, max_yaw_rate=3.14,
                       provides=["state", "reset", "world", "lockstep"])


def _quat(R: np.ndarray) -> Quaternion:
    x, y, z, w = matrix_to_quat(R)
    return Quaternion(x=x, y=y, z=z, w=w)


def _v(a: np.ndarray) -> Vector3:
    return Vector3(x=float(a[0]), y=float(a[1]), z=float(a[2]))


@dataclass
class Flight:
    """Counts of what :func:`publish_flight` sent, per key suffix."""

    sent: dict[str, int] = field(default_factory=dict)
    images: int = 0
    detections: int = 0


def _pose(t: float) -> tuple[np.ndarray, float]:
    """Body position and yaw at sim time t: rest until acceptance, then exponential convergence
    from (-0.9, -0.5, 2.0) m, 18 deg to the pose that puts the camera 1 m above the tag."""
    p0, pd = np.array([-0.9, -0.5, 2.0]), np.array([0.0, 0.0, 1.0]) - T_BC
    k = math.exp(-max(0.0, t - T_ACCEPT) / 1.5)
    return pd + (p0 - pd) * k, math.radians(18.0) * k


def publish_flight(node: Node, frames: int, *, image_px: tuple[int, int] = (32, 24),
                   status: dict | None = None, noise: bool = False) -> Flight:
    """Publish ``frames`` camera frames' worth of every stream; the goal is 'accepted' at
    ``T_ACCEPT`` (``status['active']`` flips, as the controller's status would). ``noise``:
    random pixels (incompressible) instead of a ramp."""
    k = node.keys
    pubs = {s: node.publisher(f"{k.ns}/{s}", m) for s, m in topic_models().items()
            if s not in ("servo/status", "sim/world")}
    fl = Flight()

    def put(suffix: str, msg: object) -> None:
        pubs[suffix].put(msg)
        fl.sent[suffix] = fl.sent.get(suffix, 0) + 1

    w, h = image_px
    put("camera/info", CameraInfo(header=Header(stamp=0.0, seq=0, frame_id="camera_optical"), width=w,
                                  height=h, fx=30.0, fy=30.0, cx=w / 2, cy=h / 2,
                                  mount=Pose(position=_v(T_BC), orientation=_quat(R_BC))))
    put("robot/info", ROBOT_INFO)
    dt = 1.0 / RATE_HZ
    last_fb_t = 0.0
    for i in range(frames):
        t = i * dt
        hdr = Header(stamp=t, seq=i, frame_id="camera_optical")
        p, yaw = _pose(t)
        p2, yaw2 = _pose(t + 1e-3)
        v_w, wz = (p2 - p) / 1e-3, (yaw2 - yaw) / 1e-3
        # small attitude disturbances while accelerating, as in the thesis' (f)
        roll, pitch = 0.02 * math.sin(3 * t) * math.exp(-t / 3), -0.03 * math.exp(-max(0, t - T_ACCEPT))
        R_wb = Rz(yaw) @ _Ry(pitch) @ _Rx(roll)
        cam_p, R_wc = p + R_wb @ T_BC, R_wb @ R_BC
        px = os.urandom(w * h) if noise else bytes((i + j) % 256 for j in range(w * h))
        put("camera/image", Image(header=hdr, width=w, height=h, data=px))
        fl.images += 1
        put("imu", Imu(header=Header(stamp=t, seq=i, frame_id="body"), orientation=_quat(R_wb),
                       angular_velocity=Vector3(z=wz)))
        put("state", State(header=Header(stamp=t, seq=i, frame_id="world"),
                           body=Pose(position=_v(p), orientation=_quat(R_wb)), linear_velocity=_v(v_w),
                           angular_velocity=Vector3(z=wz),
                           camera=Pose(position=_v(cam_p), orientation=_quat(R_wc))))
        seen = i % 7 != 3  # a few frames without the tag
        dets = []
        if seen:
            c = Point2(u=w / 2, v=h / 2)
            dets = [TagDetection(id=0, corners=[Point2(u=c.u - 3, v=c.v - 3), Point2(u=c.u + 3, v=c.v - 3),
                                                Point2(u=c.u + 3, v=c.v + 3), Point2(u=c.u - 3, v=c.v + 3)],
                                 center=c, decision_margin=50.0)]
            fl.detections += 1
        put("tags", TagDetections(header=hdr, detections=dets, image_width=w, image_height=h))
        if t < T_ACCEPT:
            continue
        if status is not None and not status["active"]:
            status.update(active=True)
        err = Features(xn=float(cam_p[1] / cam_p[2]) * -1, yn=float(cam_p[0] / cam_p[2]) * -1,
                       an=float(cam_p[2] - 1.0), theta=yaw)
        # the 'commanded' velocity leads the achieved one a little (the thesis' (c) vs (e))
        p3, yaw3 = _pose(t + 0.2)
        v_cmd = R_wb.T @ ((p3 - p) / 0.2)
        cmd = Twist(header=hdr, linear=_v(v_cmd), angular=Vector3(z=(yaw3 - yaw) / 0.2))
        put("cmd_vel", cmd)
        put("servo/feedback", Feedback(goal_id=GOAL_ID, stamp=t, seq=i, phase="SERVOING", tag_visible=seen,
                                       error=err, error_norm=math.sqrt(err.xn**2 + err.yn**2 + err.an**2),
                                       s=err, s_star=Features(), command=cmd))
        last_fb_t = t
    put("servo/result", Result(goal_id=GOAL_ID, status="SUCCEEDED", final_error=2e-4,
                               final_error_rotation=1e-3, message="converged",
                               duration_s=max(0.0, last_fb_t - T_ACCEPT), iterations=frames))
    return fl


def _Rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _Ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def serve_world_and_status(node: Node) -> dict:
    """Serve sim/world, robot/info and servo/status like the sim and the controller; returns the
    status state (``active`` flips when the synthetic goal is accepted) and query counters."""
    state = {"active": False, "status_queries": 0, "world_queries": 0}

    def status(_req: StatusRequest) -> ServoStatus:
        state["status_queries"] += 1
        if state["active"]:
            return ServoStatus(active=True, goal_id=GOAL_ID, goal=GOAL, phase="SERVOING")
        return ServoStatus(active=False)

    def world(_req: WorldRequest) -> WorldInfo:
        state["world_queries"] += 1
        return WORLD

    node.serve(node.keys.servo_status, StatusRequest, status)
    node.serve(node.keys.sim_world, WorldRequest, world)
    node.serve(node.keys.robot_info, RobotInfoRequest, lambda _req: ROBOT_INFO)  # a sim: it has a world
    return state


def wait_line(spawn, proc, text: str, timeout: float = 15.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in spawn.log_of(proc):
            return
        assert proc.poll() is None, spawn.log_of(proc)
        time.sleep(0.05)
    raise AssertionError(f"{text!r} not in the log:\n{spawn.log_of(proc)}")
