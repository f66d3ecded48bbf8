"""``ibvs ros2``: an rclpy node that makes one robot namespace a ROS 2 citizen (runs under .venv-ros2).

zenoh -> ROS 2 (node ``/<robot>/ibvs_bridge``; topics relative to the ``/<robot>`` namespace):

========================  ===================================  =====================================
wire key                  ROS 2 topic                          type (QoS)
========================  ===================================  =====================================
camera/image              camera/image_raw                     sensor_msgs/Image (sensor data)
camera/image (on request) camera/image_raw/compressed          sensor_msgs/CompressedImage (sensor data)
camera/info               camera/camera_info                   sensor_msgs/CameraInfo (reliable)
imu                       imu                                  sensor_msgs/Imu (sensor data)
state (ground truth)      odom, and /tf map -> base_link       nav_msgs/Odometry (reliable)
tags                      tags                                 ibvs_interfaces/TagDetections
cmd_vel                   cmd_vel                              geometry_msgs/TwistStamped (reliable)
servo/feedback, result    servo/feedback, servo/result         ibvs_interfaces/Servo_Feedback/_Result
diag/*                    diagnostics (1 Hz)                   diagnostic_msgs/DiagnosticArray
camera/info + sim/world   /tf_static base_link -> camera,      tf2_msgs/TFMessage (transient local)
                          map -> tag_<id>
========================  ===================================  =====================================

Demand driven: a zenoh subscriber exists only while its ROS 2 topic has a subscriber (checked
every 0.25 s), so nothing reaches the bridge, and nothing costs the zenoh control loop, when nobody
in ROS 2 listens. ``/tf`` and ``/tf_static`` use ``tf2_msgs/msg/TFMessage`` when tf2_msgs is
installed, else ``ibvs_interfaces/msg/TFMessage`` (identical definition; no tf2_msgs wheel on PyPI).

ROS 2 -> zenoh: the ``servo`` action (``ibvs_interfaces/action/Servo``) drives the zenoh
``servo/goal`` action through the same :class:`~services.common.protocol.ActionClient` as
``ibvs task send``; the controller's parameters are this node's parameters (set -> validated by
the controller; a refusal is a failed SetParametersResult carrying the controller's reason).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import rclpy
from ibvs_interfaces.action import Servo
from ibvs_interfaces.msg import ServoRejection
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.parameter import Parameter
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from schemas import (
    SERVICES,
    CameraInfo,
    CameraInfoRequest,
    Diagnostics,
    DiagnosticsRequest,
    Feedback,
    Image,
    Imu,
    ParamsRequest,
    ParamsResponse,
    Result,
    State,
    TagDetections,
    Twist,
    WorldInfo,
    WorldRequest,
)
from services.common.bus import BusSettings, CallError, Node, TypedSubscriber
from services.common.logs import setup_logging
from services.common.protocol import ActionClient, GoalEvent, ServerUnavailable
from services.ros2 import convert
from services.ros2.rclpy_sink import build
from services.ros2.session import bus_and_ros

log = logging.getLogger("ibvs.ros2")

RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
DEMAND_PERIOD_S = 0.25  # how often subscriber counts are looked at
DIAG_PERIOD_S = 1.0
SERVICE_NAME = "ros2"  # the bridge's own zenoh liveliness / diag name


def tf_type() -> str:
    """tf2_msgs' TFMessage when installed, else the identical stand-in."""
    try:
        import tf2_msgs.msg  # noqa: F401
        return convert.TF_MESSAGE
    except ImportError:
        return convert.TF_MESSAGE_STANDIN


@dataclass
class Stream:
    """One wire key, the ROS 2 topics it feeds, and the conversion per topic."""

    suffix: str
    model: type
    outputs: list[tuple[str, Callable[[object], object]]]  # (topic, wire msg -> rclpy msg)
    sub: TypedSubscriber | None = None


class Bridge:
    """The node's wiring; every conversion is in :mod:`services.ros2.convert`."""

    def __init__(self, bus: Node, ros: rclpy.node.Node, compressed: str | None = None,
                 quality: int | None = None) -> None:
        """``compressed``: also offer ``camera/image_raw/compressed`` (jpeg or png, image_transport's
        name and format); ``quality``: its JPEG quality (1-100) or PNG level (0-9)."""
        self.bus = bus
        self.ros = ros
        self.keys = bus.keys
        self.tf = tf_type()
        self.override = {convert.TF_MESSAGE: self.tf}
        self.group = ReentrantCallbackGroup()
        self.pubs: dict[str, object] = {}
        self.info: CameraInfo | None = None
        self.world: WorldInfo | None = None
        self.sim_time = 0.0
        self.published = 0
        self._lock = threading.Lock()

        def pub(topic: str, type_name: str, qos: QoSProfile) -> None:
            from services.ros2.rclpy_sink import message_class
            self.pubs[topic] = ros.create_publisher(message_class(self.override.get(type_name, type_name)),
                                                    topic, qos)

        pub("camera/image_raw", convert.IMAGE, qos_profile_sensor_data)
        camera: list[tuple[str, Callable[[object], object]]] = [("camera/image_raw", convert.image)]
        if compressed is not None:
            fmt, q = convert.compression(compressed, quality)  # a bad one fails here, at start
            import cv2  # noqa: F401  (likewise a missing OpenCV, not at the first frame)
            topic = f"camera/image_raw/{convert.COMPRESSED_SUFFIX}"
            pub(topic, convert.COMPRESSED_IMAGE, qos_profile_sensor_data)
            camera.append((topic, lambda m: convert.compressed_image(m, fmt, q)))  # type: ignore[arg-type]
        pub("camera/camera_info", convert.CAMERA_INFO, RELIABLE)
        pub("imu", convert.IMU, qos_profile_sensor_data)
        pub("odom", convert.ODOMETRY, RELIABLE)
        pub("/tf", convert.TF_MESSAGE, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        pub("/tf_static", convert.TF_MESSAGE, LATCHED)
        pub("tags", convert.TAG_DETECTIONS, RELIABLE)
        pub("cmd_vel", convert.TWIST_STAMPED, RELIABLE)
        pub("servo/feedback", convert.SERVO_FEEDBACK, RELIABLE)
        pub("servo/result", convert.SERVO_RESULT, RELIABLE)
        pub("diagnostics", convert.DIAGNOSTIC_ARRAY, RELIABLE)
        self.rejections = ros.create_publisher(ServoRejection, "servo/rejections",
                                               QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                                          durability=DurabilityPolicy.TRANSIENT_LOCAL))
        c = convert
        self.streams = [
            Stream("camera/image", Image, camera),
            Stream("camera/info", CameraInfo, [("camera/camera_info", c.camera_info)]),
            Stream("imu", Imu, [("imu", c.imu)]),
            Stream("state", State, [("odom", c.odometry), ("/tf", lambda m: c.tf_body(m))]),  # type: ignore[arg-type]
            Stream("tags", TagDetections, [("tags", c.tag_detections)]),
            Stream("cmd_vel", Twist, [("cmd_vel", c.twist_stamped)]),
            Stream("servo/feedback", Feedback, [("servo/feedback", c.servo_feedback)]),
            Stream("servo/result", Result, [("servo/result", c.servo_result)]),
        ]
        bus.counters["ros_published"] = lambda: self.published
        bus.counters["zenoh_subscriptions"] = lambda: sum(s.sub is not None for s in self.streams)
        ros.create_timer(DEMAND_PERIOD_S, self._demand, callback_group=self.group)
        ros.create_timer(DIAG_PERIOD_S, self._diagnostics, callback_group=self.group)
        ros.create_timer(1.0, self._static, callback_group=self.group)
        self.servo = ServoBridge(self)
        self.params = ParamBridge(self)

    # -- streams -------------------------------------------------------------------------------
    def _forward(self, stream: Stream, msg: object) -> None:
        """zenoh's thread: convert and publish to every topic that has a subscriber."""
        stamp = getattr(getattr(msg, "header", None), "stamp", None)
        if isinstance(stamp, float):
            self.sim_time = stamp
        if isinstance(msg, CameraInfo) and self.info is None:
            self.info = msg
        for topic, fn in stream.outputs:
            p = self.pubs[topic]
            if p.get_subscription_count() > 0:  # type: ignore[attr-defined]
                p.publish(build(fn(msg), self.override))  # type: ignore[arg-type, attr-defined]
                self.published += 1

    def _demand(self) -> None:
        """Declare a stream's zenoh subscriber while any of its topics has a ROS 2 subscriber."""
        for s in self.streams:
            wanted = any(self.pubs[t].get_subscription_count() > 0 for t, _ in s.outputs)  # type: ignore[attr-defined]
            if wanted and s.sub is None:
                s.sub = TypedSubscriber(self.bus.session, f"{self.keys.ns}/{s.suffix}", s.model,  # type: ignore[arg-type]
                                        on_message=lambda m, s=s: self._forward(s, m), logger=log)
                self.bus._entities.append(s.sub)  # counted in the bridge's own diag
                log.info("ROS 2 listens: subscribed to %s/%s", self.keys.ns, s.suffix)
            elif not wanted and s.sub is not None:
                s.sub.undeclare()
                self.bus._entities.remove(s.sub)
                s.sub = None
                log.info("nobody listens: unsubscribed from %s/%s", self.keys.ns, s.suffix)

    def _diagnostics(self) -> None:
        p = self.pubs["diagnostics"]
        if p.get_subscription_count() == 0:  # type: ignore[attr-defined]
            return
        diags = []
        for service in (*SERVICES, SERVICE_NAME):
            try:
                diags.append(self.bus.call(self.keys.diag(service), DiagnosticsRequest(), Diagnostics,
                                           timeout=0.5))
            except CallError:
                continue
        p.publish(build(convert.diagnostics(self.keys.robot, diags, self.sim_time)))  # type: ignore[attr-defined]

    def _static(self) -> None:
        """Once camera/info and sim/world are known (asked until they answer): /tf_static."""
        if self.world is not None and self.info is not None and getattr(self, "_static_done", False):
            return
        try:
            if self.info is None:
                self.info = self.bus.call(self.keys.camera_info, CameraInfoRequest(), CameraInfo, timeout=0.5)
            if self.world is None:
                self.world = self.bus.call(self.keys.sim_world, WorldRequest(), WorldInfo, timeout=0.5)
        except CallError:
            pass  # no sim (a real robot has no world): the camera mount alone, when known
        if self.info is None:
            return
        self.pubs["/tf_static"].publish(build(convert.tf_static(self.info, self.world), self.override))  # type: ignore[attr-defined]
        self._static_done = True


class ServoBridge:
    """The ROS 2 ``servo`` action on the zenoh action.

    goal callback: the ROS goal -> wire Goal (ValueError -> REJECT), then the zenoh goal is sent and
    its first event awaited: accepted -> ACCEPT, rejected -> REJECT (the controller's reason on
    ``servo/rejections`` and in the log). execute: the same event stream, feedback published, the
    result mapped (SUCCEEDED -> succeed, CANCELED after a ROS cancel -> canceled, anything else ->
    abort with the wire status in ``result.status``: PREEMPTED when a newer goal took over, as on
    the zenoh side). cancel: forwarded to ``servo/cancel`` for that goal id.
    """

    def __init__(self, bridge: Bridge) -> None:
        self.b = bridge
        self.client = ActionClient(bridge.bus.session, bridge.keys)  # type: ignore[arg-type]
        self._pending: dict[int, tuple[object, str, object]] = {}  # id(request) -> (request, goal id, events)
        self._ids: dict[int, str] = {}  # id(goal handle) -> zenoh goal id
        self._lock = threading.Lock()
        self.server = ActionServer(bridge.ros, Servo, "servo", execute_callback=self._execute,
                                   goal_callback=self._goal, cancel_callback=self._cancel,
                                   callback_group=bridge.group)

    def _reject(self, request: object, reason: str) -> GoalResponse:
        log.warning("servo goal rejected: %s", reason)
        now = self.b.ros.get_clock().now().to_msg()
        self.b.rejections.publish(ServoRejection(
            stamp=now, tag_id=int(request.tag_id), tag_family=str(request.tag_family),  # type: ignore[attr-defined]
            features=str(request.features), reason=reason))  # type: ignore[attr-defined]
        return GoalResponse.REJECT

    def _goal(self, request: object) -> GoalResponse:
        try:
            goal = convert.goal(request)
        except ValueError as exc:
            return self._reject(request, str(exc))
        try:
            events = self.client.send(goal, server_timeout=2.0)
            first: GoalEvent = next(events)
            while first.kind in ("outage", "reattached"):
                first = next(events)
        except (ServerUnavailable, ValueError) as exc:
            return self._reject(request, str(exc))
        if first.kind != "accepted" or first.accepted is None:
            events.close()
            return self._reject(request, first.text or f"the controller answered {first.kind}")
        with self._lock:
            self._pending[id(request)] = (request, first.accepted.goal_id, events)
        log.info("servo goal %s accepted (tag %d %s)", first.accepted.goal_id, goal.tag_id, goal.tag_family)
        return GoalResponse.ACCEPT

    def _cancel(self, handle: object) -> CancelResponse:
        """Accept a cancel of a running goal; the zenoh cancel is sent once the ROS goal is
        CANCELING (so that the CANCELED result it brings finds the handle ready for canceled())."""
        gid = self._ids.get(id(handle))
        if gid is None:
            return CancelResponse.REJECT
        threading.Thread(target=self._forward_cancel, args=(handle, gid), daemon=True).start()
        return CancelResponse.ACCEPT

    def _forward_cancel(self, handle: object, gid: str) -> None:
        deadline = time.monotonic() + 5.0
        while not handle.is_cancel_requested and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.005)
        try:
            r = self.client.cancel(gid, timeout=2.0)
        except CallError as exc:
            log.warning("cancel of %s failed: %s", gid, exc.reason)
            return
        if not r.ok:  # e.g. it ended just before: its own result stands
            log.info("cancel of %s: %s", gid, r.message)

    def _execute(self, handle: object) -> object:
        with self._lock:
            request, gid, events = self._pending.pop(id(handle.request))  # type: ignore[attr-defined]
            self._ids[id(handle)] = gid
        result: Result | None = None
        text = ""
        try:
            for ev in events:  # type: ignore[attr-defined]
                if ev.kind == "feedback" and ev.feedback is not None:
                    handle.publish_feedback(build(convert.servo_feedback(ev.feedback)))  # type: ignore[attr-defined]
                elif ev.kind == "result":
                    result = ev.result
                elif ev.terminal:
                    text = ev.text
        finally:
            events.close()  # type: ignore[attr-defined]
            self._ids.pop(id(handle), None)
        if result is None:
            result = Result(goal_id=gid, status="ABORTED", message=text or "no result")
        out = build(convert.servo_result(result))
        if result.status == "SUCCEEDED":
            handle.succeed()  # type: ignore[attr-defined]
        elif result.status == "CANCELED" and handle.is_cancel_requested:  # type: ignore[attr-defined]
            handle.canceled()  # type: ignore[attr-defined]
        else:
            handle.abort()  # type: ignore[attr-defined]
        log.info("servo goal %s: %s %s", gid, result.status, result.message)
        return out


ROS_TYPES = {"float": ParameterType.PARAMETER_DOUBLE, "int": ParameterType.PARAMETER_INTEGER,
             "bool": ParameterType.PARAMETER_BOOL, "str": ParameterType.PARAMETER_STRING,
             "sizes": ParameterType.PARAMETER_STRING}


class ParamBridge:
    """The controller's parameters as this node's: declared with their descriptors once the
    controller answers ``servo/params`` (asked every second until then); a set goes to the
    controller, which validates and applies it or refuses with a reason. ``sizes`` (a map) is a
    JSON string parameter. ROS 2 nests parameter names with '.', the controller with '/':
    ``search/speed`` is ``search.speed`` here."""

    def __init__(self, bridge: Bridge) -> None:
        self.b = bridge
        self.kinds: dict[str, str] = {}  # ROS 2 name -> descriptor kind
        self.wire: dict[str, str] = {}  # ROS 2 name -> the controller's name
        self._declaring = False
        bridge.ros.add_on_set_parameters_callback(self._on_set)
        self._timer = bridge.ros.create_timer(1.0, self._declare, callback_group=bridge.group)
        self._declare()

    def _declare(self) -> None:
        if self.kinds:
            self._timer.cancel()
            return
        try:
            r = self.b.bus.call(self.b.keys.servo_params, ParamsRequest(describe=True, requester="ibvs ros2"),
                                ParamsResponse, timeout=1.0)
        except CallError:
            return
        decls = []
        for name, value in r.params.items():
            d = r.descriptors.get(name)
            kind = d.type if d is not None else type(value).__name__
            ros_name = name.replace("/", ".")
            desc = ParameterDescriptor(name=ros_name,
                                       type=ROS_TYPES.get(kind, ParameterType.PARAMETER_STRING),
                                       description=d.description if d is not None else "")
            if d is not None and d.type == "float" and d.min is not None and d.max is not None:
                desc.floating_point_range = [FloatingPointRange(from_value=d.min, to_value=d.max)]
            elif d is not None and d.type == "int" and d.min is not None and d.max is not None:
                desc.integer_range = [IntegerRange(from_value=int(d.min), to_value=int(d.max), step=1)]
            if d is not None and d.choices:
                desc.additional_constraints = "one of: " + ", ".join(d.choices)
            self.kinds[ros_name] = kind
            self.wire[ros_name] = name
            decls.append((ros_name, json.dumps(value) if kind == "sizes" else value, desc))
        self._declaring = True
        try:
            for name, value, desc in decls:
                if not self.b.ros.has_parameter(name):
                    self.b.ros.declare_parameter(name, value, desc)
        finally:
            self._declaring = False
        log.info("the controller's %d parameters are ROS 2 parameters of %s", len(decls),
                 self.b.ros.get_fully_qualified_name())

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        if self._declaring:
            return SetParametersResult(successful=True)
        ours = {p.name: p.value for p in params if p.name in self.kinds}
        if not ours:
            return SetParametersResult(successful=True)
        try:
            for k in [k for k, v in ours.items() if self.kinds[k] == "sizes"]:
                ours[k] = json.loads(ours[k])
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=f"not JSON: {exc}")
        try:
            req = ParamsRequest(set={self.wire[k]: v for k, v in ours.items()}, requester="ibvs ros2")
            r = self.b.bus.call(self.b.keys.servo_params, req,
                                ParamsResponse, timeout=2.0)
        except CallError as exc:
            return SetParametersResult(successful=False, reason=f"controller: {exc.reason}")
        except ValueError as exc:  # the request itself does not fit the wire
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=r.ok, reason=r.message)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ibvs ros2", description=__doc__.split("\n")[0])
    ap.add_argument("--robot", help="robot namespace (IBVS_ROBOT)")
    ap.add_argument("--endpoint", help="zenoh router (IBVS_ENDPOINT)")
    ap.add_argument("--zenoh-config", help="zenoh client config file (IBVS_ZENOH_CONFIG)")
    ap.add_argument("--compressed", choices=convert.COMPRESSED_FORMATS,
                    help="also publish camera/image_raw/compressed (sensor_msgs/CompressedImage)")
    ap.add_argument("--quality", type=int, default=None,
                    help=f"its JPEG quality 1-100 (default {convert.JPEG_QUALITY}) or PNG level 0-9 "
                         f"(default {convert.PNG_LEVEL})")
    ap.add_argument("--log-level", default="INFO")
    a = ap.parse_args(argv)
    setup_logging(a.log_level)
    if a.quality is not None and a.compressed is None:
        ap.error("--quality is the --compressed images' quality: give --compressed too")
    settings = BusSettings.from_env(a.robot, a.endpoint, a.zenoh_config)
    with bus_and_ros(SERVICE_NAME, settings, "ibvs_bridge", f"/{settings.robot}", threads=8) as (bus, ros):
        try:
            bridge = Bridge(bus, ros, a.compressed, a.quality)
        except ValueError as exc:
            log.error("%s", exc)
            return 2
        bus.ready()
        log.info("bridging %s to ROS 2 namespace /%s (domain %s, %s)", settings.keys.ns, settings.robot,
                 os.environ.get("ROS_DOMAIN_ID", "0"), bridge.tf)
        while not bus.wait(0.2):
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
