"""The ROS 2 side of tests/ros2 and bench/ros2.py: real rclpy clients, run under .venv-ros2.

``python ros_side.py listen|servo|params|deserialize ...``; prints one JSON document on stdout.
Nothing here imitates ROS 2: every check goes through rclpy, Fast DDS and the generated types.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

import rclpy
from rclpy.action import ActionClient
from rclpy.executors import MultiThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

from services.common.logs import exit_without_finalizing
from services.ros2.rclpy_sink import message_class

TYPES = {
    "camera/image_raw": "sensor_msgs/msg/Image",
    "camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
    "camera/camera_info": "sensor_msgs/msg/CameraInfo",
    "imu": "sensor_msgs/msg/Imu",
    "odom": "nav_msgs/msg/Odometry",
    "tags": "ibvs_interfaces/msg/TagDetections",
    "cmd_vel": "geometry_msgs/msg/TwistStamped",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/tf": "ibvs_interfaces/msg/TFMessage",
    "/tf_static": "ibvs_interfaces/msg/TFMessage",
    "servo/feedback": "ibvs_interfaces/action/Servo_Feedback",
    "servo/result": "ibvs_interfaces/action/Servo_Result",
}
SENSOR = {"camera/image_raw", "camera/image_raw/compressed", "imu"}


_NODES: list = []
_EXECUTORS: list = []


def make_node(name: str):  # type: ignore[no-untyped-def]
    node = rclpy.create_node(name)
    _NODES.append(node)
    return node


def make_executor() -> MultiThreadedExecutor:
    ex = MultiThreadedExecutor(num_threads=2)
    _EXECUTORS.append(ex)
    return ex


def close_all() -> None:
    """Executors stopped and nodes destroyed (their DDS participants say goodbye, so the bridge
    sees the subscriptions go at once), then rclpy shut down."""
    for ex in _EXECUTORS:
        ex.shutdown(timeout_sec=2.0)
    for node in _NODES:
        node.destroy_node()
    rclpy.try_shutdown()


def full(ns: str, topic: str) -> str:
    return topic if topic.startswith("/") else f"/{ns}/{topic}"


def summary(topic: str, m: object) -> dict:
    """A few fields per type, for the test to check against the wire."""
    if topic == "camera/image_raw":
        return {"w": m.width, "h": m.height, "enc": m.encoding, "step": m.step, "n": len(m.data),
                "frame": m.header.frame_id, "t": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9}
    if topic == "camera/image_raw/compressed":
        import cv2
        import numpy as np

        px = cv2.imdecode(np.asarray(m.data, np.uint8), cv2.IMREAD_UNCHANGED)  # as image_transport would
        return {"format": m.format, "n": len(m.data), "shape": list(px.shape) if px is not None else None,
                "frame": m.header.frame_id, "t": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9}
    if topic == "camera/camera_info":
        return {"k": list(m.k), "d": list(m.d), "model": m.distortion_model, "frame": m.header.frame_id}
    if topic == "imu":
        q = m.orientation
        return {"q": [q.x, q.y, q.z, q.w], "frame": m.header.frame_id}
    if topic == "odom":
        p = m.pose.pose.position
        return {"p": [p.x, p.y, p.z], "frame": m.header.frame_id, "child": m.child_frame_id}
    if topic == "tags":
        return {"ids": [d.id for d in m.detections], "frame": m.header.frame_id}
    if topic == "cmd_vel":
        return {"frame": m.header.frame_id, "vz": m.twist.linear.z}
    if topic == "diagnostics":
        return {"names": [s.name for s in m.status]}
    if topic in ("/tf", "/tf_static"):
        return {"pairs": [[t.header.frame_id, t.child_frame_id] for t in m.transforms]}
    return {}


def listen(a: argparse.Namespace) -> dict:
    node = make_node("ibvs_test_listener")
    out: dict[str, dict] = {t: {"count": 0, "first": None, "last": None, "sample": None} for t in a.topics}
    lock = threading.Lock()

    def cb(topic: str):
        def f(m: object) -> None:
            now = time.monotonic()
            with lock:
                o = out[topic]
                o["count"] += 1
                o["first"] = o["first"] or now
                o["last"] = now
                if o["sample"] is None or topic == "/tf_static":
                    o["sample"] = summary(topic, m)
        return f

    subs = []
    for t in a.topics:
        if t in SENSOR:
            qos = qos_profile_sensor_data
        elif t == "/tf_static":
            qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        else:
            qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        subs.append(node.create_subscription(message_class(TYPES[t]), full(a.ns, t), cb(t), qos))
    t0 = time.monotonic()
    deadline = t0 + a.seconds
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        with lock:
            if a.until and all(out[t]["count"] >= a.until for t in a.topics):
                break
    graph = {n: ts for n, ts in node.get_topic_names_and_types()}
    for t in a.topics:
        o = out[t]
        o["types"] = graph.get(full(a.ns, t), [])
        o["rate_hz"] = ((o["count"] - 1) / (o["last"] - o["first"])
                        if o["count"] > 1 and o["last"] > o["first"] else 0.0)
        o.pop("first"), o.pop("last")
    return {"topics": out, "graph": graph, "elapsed_s": time.monotonic() - t0}


def servo(a: argparse.Namespace) -> dict:
    Servo = message_class("ibvs_interfaces/action/Servo")
    Rejection = message_class("ibvs_interfaces/msg/ServoRejection")
    node = make_node("ibvs_test_servo")
    ex = make_executor()
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    rejections: list[dict] = []
    node.create_subscription(Rejection, f"/{a.ns}/servo/rejections",
                             lambda m: rejections.append({"tag_id": m.tag_id, "family": m.tag_family,
                                                          "reason": m.reason}),
                             QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    client = ActionClient(node, Servo, f"/{a.ns}/servo")
    t0 = time.monotonic()
    if not client.wait_for_server(timeout_sec=20.0):
        return {"error": "no action server"}
    out: dict = {"server_wait_s": time.monotonic() - t0, "goals": []}

    def goal_msg(tag_family: str) -> object:
        g = Servo.Goal()
        g.tag_id = a.tag
        g.tag_family = tag_family
        g.pose.position.z = float("nan") if a.nan else a.depth
        g.timeout_s = a.timeout
        return g

    def wait(fut, timeout: float = 60.0):
        end = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.01)
        return fut.result() if fut.done() else None

    n_goals = 2 if a.preempt else 1
    handles, records = [], []
    for i in range(n_goals):
        rec = {"feedback": 0, "phases": [], "accepted": None, "t_send": time.monotonic()}

        def on_fb(fb, rec=rec) -> None:
            rec["feedback"] += 1
            rec["t_last_fb"] = time.monotonic()  # CLOCK_MONOTONIC: the test's clock too
            if rec.get("t_first_fb") is None:
                rec["t_first_fb"] = rec["t_last_fb"]
            if not rec["phases"] or rec["phases"][-1] != fb.feedback.phase:
                rec["phases"].append(fb.feedback.phase)

        gh = wait(client.send_goal_async(goal_msg(a.family), feedback_callback=on_fb), 30.0)
        rec["accepted"] = bool(gh and gh.accepted)
        rec["t_response"] = time.monotonic()
        records.append(rec)
        handles.append(gh)
        if a.preempt and i == 0:
            while rec["feedback"] < 3 and time.monotonic() - rec["t_send"] < 30:
                time.sleep(0.01)
    if a.cancel_after is not None and handles[0] is not None and handles[0].accepted:
        while records[0]["feedback"] < a.cancel_after and time.monotonic() - records[0]["t_send"] < 30:
            time.sleep(0.01)
        cr = wait(handles[0].cancel_goal_async(), 10.0)
        out["cancel_accepted"] = bool(cr and cr.goals_canceling)
    for gh, rec in zip(handles, records, strict=True):
        if gh is None or not gh.accepted:
            continue
        res = wait(gh.get_result_async(), a.timeout * 4 + 60)
        rec["t_result"] = time.monotonic()
        if res is not None:
            r = res.result
            rec.update(ros_status=int(res.status), status=r.status, message=r.message,
                       final_error=r.final_error, goal_id=r.goal_id, iterations=r.iterations)
    time.sleep(0.3)  # rejections are published before the goal response: let them arrive
    out["goals"] = records
    out["rejections"] = rejections
    return out


def rejects(a: argparse.Namespace) -> dict:
    """Bad goals one after the other (``--bad family=99h9``, ``--bad nan``, ``--bad tag=999``): for
    each, accepted or not and the reasons seen on servo/rejections."""
    Servo = message_class("ibvs_interfaces/action/Servo")
    Rejection = message_class("ibvs_interfaces/msg/ServoRejection")
    node = make_node("ibvs_test_rejects")
    ex = make_executor()
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    # (stamp ns, tag_id, tag_family, reason): transient local, so an earlier process's rejections
    # come too, whenever discovery delivers them; each goal takes only its own (its fields, stamped
    # after it was sent), as the message's comment says a client should
    seen: list[tuple[int, int, str, str]] = []
    node.create_subscription(
        Rejection, f"/{a.ns}/servo/rejections",
        lambda m: seen.append((m.stamp.sec * 10**9 + m.stamp.nanosec, m.tag_id, m.tag_family, m.reason)),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    client = ActionClient(node, Servo, f"/{a.ns}/servo")
    if not client.wait_for_server(timeout_sec=20.0):
        return {"error": "no action server"}
    out = []
    for spec in a.bad:
        g = Servo.Goal()
        g.pose.position.z = 1.0
        key, _, value = spec.partition("=")
        if key == "family":
            g.tag_family = value
        elif key == "tag":
            g.tag_id = int(value)
        elif key == "nan":
            g.pose.position.z = float("nan")
        t_sent = node.get_clock().now().nanoseconds

        def mine(t_sent: int = t_sent, tag_id: int = g.tag_id, family: str = g.tag_family) -> list[str]:
            return [r for st, tag, fam, r in list(seen) if st >= t_sent and tag == tag_id and fam == family]

        fut = client.send_goal_async(g)
        end = time.monotonic() + 30
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.01)
        gh = fut.result() if fut.done() else None
        while gh is not None and not gh.accepted and not mine() and time.monotonic() < end:
            time.sleep(0.01)  # published before the goal response, but it may arrive after it
        out.append({"bad": spec, "answered": gh is not None, "accepted": bool(gh and gh.accepted),
                    "reasons": mine()})
    return {"goals": out}


def params(a: argparse.Namespace) -> dict:
    from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters
    from rclpy.parameter import Parameter, parameter_value_to_python

    node = make_node("ibvs_test_params")
    target = f"/{a.ns}/ibvs_bridge"
    out: dict = {}

    def call(srv_type, name: str, req):
        cli = node.create_client(srv_type, f"{target}/{name}")
        if not cli.wait_for_service(timeout_sec=20.0):
            return None
        fut = cli.call_async(req)
        rclpy.spin_until_future_complete(node, fut, timeout_sec=20.0)
        return fut.result()

    deadline = time.monotonic() + 20
    names: list[str] = []
    while time.monotonic() < deadline:  # the bridge declares them once the controller answers
        r = call(ListParameters, "list_parameters", ListParameters.Request())
        names = list(r.result.names) if r is not None else []
        if a.get[0] in names:
            break
        time.sleep(0.2)
    out["names"] = names
    r = call(GetParameters, "get_parameters", GetParameters.Request(names=a.get))
    out["get"] = [parameter_value_to_python(v) for v in r.values] if r is not None else None
    sets = []
    for item in a.set:
        name, raw = item.split("=", 1)
        value = json.loads(raw)
        p = Parameter(name, value=value).to_parameter_msg()
        r = call(SetParameters, "set_parameters", SetParameters.Request(parameters=[p]))
        sets.append({"name": name, "value": value, "ok": r.results[0].successful,
                     "reason": r.results[0].reason})
    out["set"] = sets
    r = call(GetParameters, "get_parameters", GetParameters.Request(names=a.get))
    out["get_after"] = [parameter_value_to_python(v) for v in r.values] if r is not None else None
    return out


def deserialize(a: argparse.Namespace) -> dict:
    """Every .cdr file of the folder (index.json: file -> type) through rclpy's deserialize_message."""
    from rclpy.serialization import deserialize_message

    folder = Path(a.folder)
    index = json.loads((folder / "index.json").read_text())
    alias = {"tf2_msgs/msg/TFMessage": "ibvs_interfaces/msg/TFMessage"}
    out = []
    for item in index:
        cls = message_class(alias.get(item["type"], item["type"]))
        m = deserialize_message((folder / item["file"]).read_bytes(), cls)
        out.append({"file": item["file"], "type": item["type"], "fields": _plain(m, 3)})
    return {"messages": out}


def latency(a: argparse.Namespace) -> dict:
    """Wall latency of each image on ``--topic`` (camera/image_raw or its /compressed): receipt
    time.time() - header stamp (the bench stamps its frames with time.time()). Stops after
    ``--frames`` or ``--seconds``."""
    node = make_node("ibvs_bench_latency")
    lat: list[float] = []

    def cb(m: object) -> None:
        lat.append(time.time() - (m.header.stamp.sec + m.header.stamp.nanosec * 1e-9))  # type: ignore[attr-defined]

    node.create_subscription(message_class(TYPES[a.topic]), full(a.ns, a.topic), cb, qos_profile_sensor_data)
    print("listening", file=sys.stderr, flush=True)
    deadline = time.monotonic() + a.seconds
    while time.monotonic() < deadline and len(lat) < a.frames:
        rclpy.spin_once(node, timeout_sec=0.05)
    return {"latency_s": lat}


def drone_cmd(a: argparse.Namespace) -> dict:
    """The ROS 2 drone's velocity input, for the --driver ros2 flight: TwistStamped on ``--topic``
    -> the sim's zenoh cmd_vel (namespace ``--ns``) as its commander, the frame seq found by the
    command's stamp (the sim's frames through the bridge keep their stamps). Runs until SIGTERM."""
    import signal

    from geometry_msgs.msg import TwistStamped

    from schemas import Image, Twist
    from services.common.bus import BusSettings, Node
    from services.robot.commander import Commander

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    seqs: dict[int, int] = {}
    n = {"in": 0, "out": 0, "unknown": 0}
    with Node("drone_cmd", BusSettings.from_env(a.ns, a.endpoint), liveliness=False,
              handle_signals=False, wait_s=10) as bus:
        commander = Commander(bus.session, bus.keys)
        pub = bus.publisher(bus.keys.cmd_vel, Twist)

        known = threading.Condition()

        def on_frame(img: Image) -> None:
            with known:
                seqs[round(img.header.stamp * 1e9)] = img.header.seq
                if len(seqs) > 512:
                    seqs.pop(next(iter(seqs)))
                known.notify_all()

        bus.subscriber(bus.keys.camera_image, Image, on_message=on_frame)
        node = make_node("ibvs_test_drone")

        def on_cmd(m: TwistStamped) -> None:
            n["in"] += 1
            ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            with known:  # on a loaded box the command can overtake our own copy of its frame
                known.wait_for(lambda: ns == 0 or ns in seqs, timeout=1.0)
                seq = seqs.get(ns)
            if seq is None:
                n["unknown"] += 1  # e.g. the watchdog's zero command: stamp 0
                seq = 0
            frame = "body" if m.header.frame_id == "base_link" else "heading"
            lin, ang = m.twist.linear, m.twist.angular
            pub.put(commander.stamp(Twist(header={"stamp": ns / 1e9, "seq": seq, "frame_id": frame},
                                          linear={"x": lin.x, "y": lin.y, "z": lin.z},
                                          angular={"x": ang.x, "y": ang.y, "z": ang.z})))
            n["out"] += 1

        node.create_subscription(TwistStamped, a.topic, on_cmd, QoSProfile(depth=10,
                                 reliability=ReliabilityPolicy.RELIABLE))
        print("drone ready", file=sys.stderr, flush=True)
        while not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.05)
        commander.undeclare()
    return n


def flood(a: argparse.Namespace) -> dict:
    """A second publisher on a camera topic, as fast as it can until SIGTERM: the newest frame of
    the drone (namespace ``--ns``, taken from zenoh, so that its own flood cannot hide a new frame
    from it) as ``ibvs ros2`` publishes it, again and again (a re-sending driver), alternating with
    junk the robot cannot use (a 16UC1 image, a mono8 one whose bytes do not fit its size) stamped
    just after it. Counts what it sent."""
    import signal

    from sensor_msgs.msg import Image as RosImage

    from schemas import Image
    from services.common.bus import BusSettings, Node
    from services.ros2 import convert
    from services.ros2.rclpy_sink import build

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    newest: list = [None]
    n = {"frames": 0, "junk": 0}
    with Node("flood", BusSettings.from_env(a.ns, a.endpoint), liveliness=False, handle_signals=False,
              wait_s=10) as bus:
        bus.subscriber(bus.keys.camera_image, Image,
                       on_message=lambda img: newest.__setitem__(0, build(convert.image(img))))
        node = make_node("ibvs_test_flood")
        pub = node.create_publisher(RosImage, a.topic, qos_profile_sensor_data)
        deep = RosImage(height=480, width=640, encoding="16UC1", step=1280)
        deep.data = bytes(640 * 480 * 2)
        short = RosImage(height=480, width=640, encoding="mono8", step=640)
        short.data = bytes(640 * 100)
        print("flooding", file=sys.stderr, flush=True)
        i = 0
        while not stop.is_set():
            m = newest[0]
            if m is None:
                stop.wait(0.01)
                continue
            if i % 2 == 0:
                pub.publish(m)
                n["frames"] += 1
            else:
                j = deep if i % 4 == 1 else short
                j.header.frame_id = m.header.frame_id
                ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec + 1000
                j.header.stamp.sec, j.header.stamp.nanosec = divmod(ns, 1_000_000_000)
                pub.publish(j)
                n["junk"] += 1
            i += 1
    return n


def _plain(m: object, depth: int) -> object:
    """A message as JSON-able values (nested to ``depth``; arrays: their length and first items)."""
    if hasattr(m, "get_fields_and_field_types"):
        if depth == 0:
            return "..."
        return {k: _plain(getattr(m, k), depth - 1) for k in m.get_fields_and_field_types()}
    if isinstance(m, bytes | str | int | float | bool) or m is None:
        if isinstance(m, float) and not math.isfinite(m):
            return str(m)
        return m.hex() if isinstance(m, bytes) else m
    try:
        seq = list(m)  # arrays, sequences
    except TypeError:
        return str(m)
    return {"len": len(seq), "head": [_plain(x, depth - 1) for x in seq[:3]]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ns", default="uav")
    sp = ap.add_subparsers(dest="cmd", required=True)
    p = sp.add_parser("listen")
    p.add_argument("--topics", type=lambda s: s.split(","), required=True)
    p.add_argument("--seconds", type=float, default=5.0)
    p.add_argument("--until", type=int, default=0,
                   help="stop early once every topic has this many messages (0: listen --seconds)")
    p = sp.add_parser("servo")
    p.add_argument("--tag", type=int, default=0)
    p.add_argument("--family", default="36h11")
    p.add_argument("--depth", type=float, default=1.0)
    p.add_argument("--nan", action="store_true")
    p.add_argument("--timeout", type=float, default=60.0)
    p.add_argument("--cancel-after", type=int, default=None, help="cancel after N feedbacks")
    p.add_argument("--preempt", action="store_true", help="a second goal after 3 feedbacks of the first")
    p = sp.add_parser("rejects")
    p.add_argument("--bad", action="append", default=[], help="family=NAME | tag=ID | nan")
    p = sp.add_parser("params")
    p.add_argument("--get", type=lambda s: s.split(","), required=True)
    p.add_argument("--set", action="append", default=[], help="NAME=JSON")
    p = sp.add_parser("deserialize")
    p.add_argument("folder")
    p = sp.add_parser("latency")
    p.add_argument("--topic", default="camera/image_raw",
                   choices=("camera/image_raw", "camera/image_raw/compressed"))
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--seconds", type=float, default=30.0)
    p = sp.add_parser("flood")
    p.add_argument("--topic", required=True)
    p.add_argument("--endpoint", required=True)
    p = sp.add_parser("drone-cmd")
    p.add_argument("--topic", required=True)
    p.add_argument("--endpoint", required=True)
    a = ap.parse_args()
    rclpy.init()
    out = {"listen": listen, "servo": servo, "params": params, "deserialize": deserialize,
           "drone-cmd": drone_cmd, "flood": flood, "latency": latency, "rejects": rejects}[a.cmd](a)
    json.dump(out, sys.stdout)
    sys.stdout.flush()
    close_all()
    # everything is closed: skip the interpreter's finalization, where a native thread left by
    # rclpy or zenoh can crash the process (the project's services exit the same way)
    exit_without_finalizing(0)


if __name__ == "__main__":
    main()
