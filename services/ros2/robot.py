"""``ibvs up --driver ros2`` (``ibvs ros2-robot``): a ROS 2 drone is the robot (runs under .venv-ros2).

ROS 2 -> zenoh (the camera and the vehicle of docs/robot.md, one process, token ``alive/robot``):

- ``--image-topic`` sensor_msgs/Image (mono8, rgb8, bgr8, ...: made mono8) -> ``camera/image``;
  subscribed best-effort with depth 1, so a publisher flooding it leaves one frame waiting, never a
  backlog (the newest frame is what the detector wants); a frame not newer than the last one (a
  second publisher, a re-sent frame) is dropped (:mod:`services.ros2.newest`); counters
  ``ros_frames`` (taken from ROS 2), ``stale_frames``, ``bad_ros_messages``, ``frames_published``
  in ``diag/robot``;
- ``--info-topic`` sensor_msgs/CameraInfo -> ``camera/info`` (published every second and served:
  :class:`~services.robot.contract.CameraContract`); the mount, which CameraInfo does not carry,
  from ``--mount``;
- ``--imu-topic`` sensor_msgs/Imu -> ``imu``.

zenoh -> ROS 2: ``cmd_vel`` through :class:`~services.robot.contract.VehicleContract` (only the
commander's, within ``robot/info``'s ceiling) -> ``--cmd-topic`` as TwistStamped (or Twist with
``--cmd-type twist``), frame = the command's own (``base_stabilized`` for the heading frame the
controller commands by default, ``base_link`` for body) or ``--cmd-frame``; published as it
arrives. The watchdog: no valid command for ``--watchdog`` s -> one zero command (hover), and
nothing more until a new command. Stamps: the ROS header's, in seconds (``RobotInfo.clock`` =
monotonic: a ROS 2 drone's stamps are its system clock or sim time, the same for all its topics).
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import rclpy
from geometry_msgs.msg import Twist as RosTwist
from geometry_msgs.msg import TwistStamped
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo as RosCameraInfo
from sensor_msgs.msg import Image as RosImage
from sensor_msgs.msg import Imu as RosImu

from schemas import MAX_COMMAND_LATENCY_S, ROBOT, CameraInfo, Imu, Pose, RobotInfo, Twist
from services.common.bus import BusSettings, Node, RateLimitedLog, ServeError
from services.common.logs import setup_logging
from services.robot.contract import CameraContract, VehicleContract
from services.ros2 import convert
from services.ros2.newest import NewestOnly
from services.ros2.rclpy_sink import build
from services.ros2.session import bus_and_ros

log = logging.getLogger("ibvs.ros2.robot")
LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
WATCHDOG_PERIOD_S = 0.05


def parse_mount(text: str) -> Pose:
    """``X,Y,Z,QX,QY,QZ,QW``: the camera optical frame in the body (FLU) frame, m and a quaternion."""
    v = [float(x) for x in text.split(",")]
    if len(v) != 7:
        raise argparse.ArgumentTypeError(f"--mount wants X,Y,Z,QX,QY,QZ,QW, got {text!r}")
    return Pose.model_validate({"position": dict(zip("xyz", v[:3], strict=True)),
                                "orientation": dict(zip("xyzw", v[3:], strict=True))})


class Ros2Robot:
    """The wiring: ROS 2 subscriptions -> the contract's publishers; the contract's commands -> ROS 2."""

    def __init__(self, bus: Node, ros: rclpy.node.Node, a: argparse.Namespace) -> None:
        self.bus, self.ros, self.a = bus, ros, a
        self.mount = parse_mount(a.mount)
        self.info: CameraInfo | None = None
        self.seq = 0
        self.imu_seq = 0
        self.bad = 0
        self.frames_in = 0  # images taken from the subscription (what depth 1 let through)
        self.newest = NewestOnly()
        self._warn = RateLimitedLog(log, 2.0)
        self.camera = CameraContract(bus, self._info_or_refuse)
        self.pub_imu = bus.publisher(bus.keys.imu, Imu, reliable=False)
        info = RobotInfo(name=a.name, kind="ros2", max_speed=a.max_speed, max_yaw_rate=a.max_yaw_rate,
                         clock="monotonic", provides=[], watchdog_s=a.watchdog,
                         command_latency_s=a.command_latency)
        self.vehicle = VehicleContract(bus, info, on_command=self._on_command)
        self.stopped = True  # no command yet: the drone holds (its driver's own default)
        self._mutex = threading.Lock()
        bus.counters["bad_ros_messages"] = lambda: self.bad
        bus.counters["ros_frames"] = lambda: self.frames_in
        bus.counters["stale_frames"] = lambda: self.newest.stale
        bus.counters["frames_published"] = lambda: self.seq
        cmd_cls = TwistStamped if a.cmd_type == "twist_stamped" else RosTwist
        self.pub_cmd = ros.create_publisher(cmd_cls, a.cmd_topic, RELIABLE)
        ros.create_subscription(RosImage, a.image_topic, self._on_image, LATEST)
        ros.create_subscription(RosCameraInfo, a.info_topic, self._on_info, RELIABLE)
        ros.create_subscription(RosImu, a.imu_topic, self._on_imu, QoSProfile(depth=50,
                                reliability=ReliabilityPolicy.BEST_EFFORT))

    def _info_or_refuse(self) -> CameraInfo:
        """camera/info until the drone's first CameraInfo: a clear refusal, not a handler crash."""
        if self.info is None:
            raise ServeError(f"no sensor_msgs/CameraInfo on {self.a.info_topic} yet")
        return self.info

    # -- ROS 2 -> zenoh (the executor's threads) ----------------------------------------------------
    def _bad(self, what: str, exc: Exception) -> None:
        self.bad += 1
        self._warn.warning("unusable %s from ROS 2 (#%d): %s", what, self.bad, exc)

    def _on_info(self, m: RosCameraInfo) -> None:
        try:
            info = convert.camera_info_from_ros(m, self.mount, self.a.rate)
        except ValueError as exc:
            return self._bad("camera_info", exc)
        old = self.info
        if old is None or (info.fx, info.fy, info.cx, info.cy, info.width, info.distortion) != (
                old.fx, old.fy, old.cx, old.cy, old.width, old.distortion):
            log.info("camera: %dx%d fx=%.2f fy=%.2f cx=%.2f cy=%.2f", info.width, info.height, info.fx,
                     info.fy, info.cx, info.cy)
            self.camera.set_info(info)
        self.info = info

    def _on_image(self, m: RosImage) -> None:
        self.frames_in += 1
        if self.info is None:
            return  # no intrinsics yet: the detector could not use it
        t = convert.seconds(m.header.stamp)
        jumps = self.newest.clock_jumps
        if not self.newest.admit(t):
            return  # seen before: nothing new for the detector (counted)
        if self.newest.clock_jumps != jumps:
            log.warning("camera stamps went back from %.3f to %.3f s: a restarted clock, taken",
                        self.newest.last_s, t)
        try:
            img = convert.image_from_ros(m, self.seq)
        except ValueError as exc:
            return self._bad("image", exc)
        self.newest.took(t)
        self.seq += 1
        self.camera.publish(img)

    def _on_imu(self, m: RosImu) -> None:
        try:
            imu = convert.imu_from_ros(m, self.imu_seq)
        except ValueError as exc:
            return self._bad("imu", exc)
        self.imu_seq += 1
        self.pub_imu.put(imu)

    # -- zenoh -> ROS 2 ----------------------------------------------------------------------------
    def _publish(self, t: Twist) -> None:
        ts = convert.twist_out(t, self.a.cmd_frame)
        msg = build(ts if self.a.cmd_type == "twist_stamped" else ts.fields["twist"])  # type: ignore[arg-type]
        self.pub_cmd.publish(msg)

    def _on_command(self, cmd: Twist) -> None:  # zenoh's thread
        v = self.vehicle
        if not v.admit(cmd):
            return
        with self._mutex:
            v.commands += 1
            if v.watchdog.feed(time.monotonic()):
                log.info("command received: watchdog released")
            self.stopped = False
            self._publish(cmd)

    def tick(self) -> None:
        """Watchdog and the periodic robot/info + camera/info."""
        now = time.monotonic()
        with self._mutex:
            if not self.stopped and self.vehicle.watchdog.expired(now):
                self.stopped = True
                log.warning("watchdog: no valid cmd_vel for %.2f s: commanding zero velocity",
                            self.a.watchdog)
                self._publish(Twist(header={"stamp": 0.0, "seq": 0, "frame_id": "heading"}))
        self.vehicle.periodic(now)
        if self.info is not None:
            self.camera.periodic(now)


def _latency_s(text: str) -> float:
    """--command-latency: seconds, within RobotInfo.command_latency_s's bounds."""
    v = float(text)
    if not 0.0 <= v <= MAX_COMMAND_LATENCY_S:
        raise argparse.ArgumentTypeError(f"{text}: 0 .. {MAX_COMMAND_LATENCY_S:g} s")
    return v


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="ibvs ros2-robot", description=__doc__.split("\n")[0])
    ap.add_argument("--robot", help="zenoh robot namespace (IBVS_ROBOT)")
    ap.add_argument("--endpoint", help="zenoh router (IBVS_ENDPOINT)")
    ap.add_argument("--image-topic", default="camera/image_raw")
    ap.add_argument("--info-topic", default="camera/camera_info")
    ap.add_argument("--imu-topic", default="imu")
    ap.add_argument("--cmd-topic", default="cmd_vel")
    ap.add_argument("--cmd-type", choices=("twist_stamped", "twist"), default="twist_stamped")
    ap.add_argument("--cmd-frame", default="", help="frame_id of the commands (default: the command's own)")
    ap.add_argument("--ros-namespace", default="", help="ROS 2 namespace of the drone's topics")
    ap.add_argument("--mount", default="0,0,-0.035,0.7071067811865476,-0.7071067811865476,0,0",
                    help="camera optical frame in the body: X,Y,Z,QX,QY,QZ,QW (default: the sim's, down)")
    ap.add_argument("--rate", type=float, default=30.0, help="nominal frame rate, Hz")
    ap.add_argument("--name", default="ros2-drone")
    ap.add_argument("--max-speed", type=float, default=1.0, help="ceiling, m/s")
    ap.add_argument("--max-yaw-rate", type=float, default=1.0, help="ceiling, rad/s")
    ap.add_argument("--watchdog", type=float, default=0.5, help="s without a valid cmd_vel -> zero velocity")
    ap.add_argument("--command-latency", type=_latency_s, default=0.0,
                    help=f"s from a frame's capture until its command acts, if known "
                    f"(0..{MAX_COMMAND_LATENCY_S:g}; robot/info: the controller's stop test looks that far)")
    ap.add_argument("--log-level", default="INFO")
    a = ap.parse_args(argv)
    setup_logging(a.log_level)
    settings = BusSettings.from_env(a.robot, a.endpoint)
    with bus_and_ros(ROBOT, settings, "ibvs_robot", a.ros_namespace or "/", threads=3) as (bus, ros):
        robot = Ros2Robot(bus, ros, a)
        log.info("ROS 2 drone on %s, %s, %s -> %s; %s -> %s (%s); waiting for its CameraInfo",
                 a.image_topic, a.info_topic, a.imu_topic, settings.keys.ns, settings.keys.cmd_vel,
                 a.cmd_topic, a.cmd_type)
        while not bus.wait(WATCHDOG_PERIOD_S):
            robot.tick()
            if robot.info is not None and robot.seq > 0:
                bus.ready()  # alive/robot once the camera is really there (intrinsics and a frame)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
