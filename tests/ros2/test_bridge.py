"""`ibvs ros2` against real ROS 2 Jazzy (rclpy + Fast DDS in .venv-ros2) and a lockstep stack (issue 22).

The ROS 2 side is tests/ros2/ros_side.py in a subprocess: rclpy subscriptions, an rclpy action
client, the parameter services. Loopback only: the bridge's and the clients' UDP sockets are
checked with ``ss -uanp``.
"""

from __future__ import annotations

import json
import math
import subprocess
import time
from collections.abc import Iterator

import pytest
from ibvs_testing import kill_router, start_router_again, stop_proc
from ros2_testing import ROS_SIDE, beyond_loopback, ros2_python, ros_env, ros_side, sockets, start_bridge

from schemas import (
    CameraInfo,
    CameraInfoRequest,
    Diagnostics,
    DiagnosticsRequest,
    Feedback,
    Pose,
    ResetRequest,
    ResetResponse,
    State,
    Vector3,
    WorldInfo,
    WorldRequest,
)
from services.common import frames
from services.common.bus import wait_for_liveliness
from services.common.cli_session import cli_node
from services.task_cli import metrics
from services.task_cli.stack import Stack, StackConfig

TYPES = {"camera/image_raw": "sensor_msgs/msg/Image",
         "camera/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
         "camera/camera_info": "sensor_msgs/msg/CameraInfo",
         "imu": "sensor_msgs/msg/Imu", "odom": "nav_msgs/msg/Odometry",
         "tags": "ibvs_interfaces/msg/TagDetections", "cmd_vel": "geometry_msgs/msg/TwistStamped",
         "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
         # tf2_msgs is no wheel: the bridge's stand-in of the identical definition
         "/tf": "ibvs_interfaces/msg/TFMessage", "/tf_static": "ibvs_interfaces/msg/TFMessage"}
# action_msgs/GoalStatus
SUCCEEDED, CANCELED, ABORTED = 4, 5, 6
LARGE = "-0.9,-0.5,2.0,18"  # the thesis' large displacement (x, y, z, yaw deg)
SMALL = "-0.2,0.2,1.4,10"  # and its small one


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Iterator[tuple[Stack, object]]:
    log = tmp_path_factory.mktemp("ros2") / "bridge.log"
    # stale timeout 15 s: the controller keeps a goal through the router restart of the last test
    cfg = StackConfig(mode="lockstep", log_level="INFO", env={"IBVS_CTRL_STALE_TIMEOUT": "15.0"})
    with Stack(cfg) as s:
        bridge = start_bridge(s.endpoint, s.config.robot, log, "--compressed", "jpeg")
        try:
            with cli_node(s.settings) as node:
                assert wait_for_liveliness(node.session, node.keys.alive("ros2"), 60), log.read_text()
            yield s, bridge
        finally:
            stop_proc(bridge)
            print(log.read_text()[-3000:])


def reset(s: Stack, start: str = LARGE) -> None:
    x, y, z, yaw = (float(v) for v in start.split(","))
    with cli_node(s.settings) as node:
        r = node.call(node.keys.sim_reset, ResetRequest(x=x, y=y, z=z, yaw=math.radians(yaw)),
                      ResetResponse, timeout=10)
    assert r.ok, r.message


def bridge_diag(s: Stack) -> Diagnostics:
    with cli_node(s.settings) as node:
        return node.call(node.keys.diag("ros2"), DiagnosticsRequest(), Diagnostics, timeout=5)


def bridge_subscriptions(s: Stack) -> float:
    return bridge_diag(s).counters["zenoh_subscriptions"]


def test_topics_types_rates_frames_and_loopback(stack) -> None:
    s, bridge = stack
    topics = ["camera/image_raw", "camera/image_raw/compressed", "camera/camera_info", "imu", "odom", "tags",
              "cmd_vel", "diagnostics", "/tf", "/tf_static"]
    out = ros_side("listen", "--topics", ",".join(topics), "--seconds", "4")
    t = out["topics"]
    # The slow ones: /tf_static (latched, once the bridge has asked camera/info and sim/world, 0.5 s
    # each, once a second), diagnostics and camera_info (1 Hz, each only once the bridge's publisher
    # has matched a subscriber, DDS discovery, and its demand timer has declared the zenoh side).
    # Clean-clone CI runs on the loaded box got none of one of them in the 4 s window (each once):
    # listen for such a topic alone until it comes.
    for name in ("/tf_static", "diagnostics", "camera/camera_info"):
        if t[name]["count"] == 0:
            t[name] = ros_side("listen", "--topics", name, "--seconds", "30", "--until", "1")["topics"][name]
    for name in topics:
        assert t[name]["types"] == [TYPES[name]], (name, t[name]["types"])
        assert t[name]["count"] > 0, (name, t[name])
    # the camera streams at the sim's rate (lockstep: as fast as the loop closes; >= 5 Hz here)
    assert t["camera/image_raw"]["rate_hz"] > 5 and t["imu"]["rate_hz"] > 5
    img = t["camera/image_raw"]["sample"]
    assert (img["w"], img["h"], img["enc"], img["step"], img["n"]) == (640, 480, "mono8", 640, 640 * 480)
    assert img["frame"] == "camera_optical_frame"
    # --compressed jpeg: image_transport's topic and format, decoded by OpenCV to the same frame size
    jpg = t["camera/image_raw/compressed"]
    assert jpg["rate_hz"] > 5
    assert jpg["sample"]["format"] == "mono8; jpeg compressed " and jpg["sample"]["shape"] == [480, 640]
    assert jpg["sample"]["frame"] == "camera_optical_frame" and 0 < jpg["sample"]["n"] < 640 * 480 // 4
    with cli_node(s.settings) as node:
        info = node.call(node.keys.camera_info, CameraInfoRequest(), CameraInfo, timeout=5)
    ci = t["camera/camera_info"]["sample"]
    assert ci["k"] == [info.fx, 0.0, info.cx, 0.0, info.fy, info.cy, 0.0, 0.0, 1.0]
    assert ci["d"] == list(info.distortion) and ci["model"] == "plumb_bob"
    assert t["odom"]["sample"]["frame"] == "map" and t["odom"]["sample"]["child"] == "base_link"
    assert t["imu"]["sample"]["frame"] == "base_link"
    assert t["tags"]["sample"]["frame"] == "camera_optical_frame"
    assert t["/tf"]["sample"]["pairs"] == [["map", "base_link"]]
    static = t["/tf_static"]["sample"]["pairs"]
    assert ["base_link", "camera_optical_frame"] in static and ["map", "tag_0"] in static
    assert {f"{s.config.robot}/{n}" for n in ("robot", "detector", "controller", "ros2")} <= set(
        t["diagnostics"]["sample"]["names"])
    # loopback only: every UDP socket of the bridge (DDS) is on 127.0.0.1 or the multicast group
    # joined on lo, and so is its TCP one (zenoh)
    socks = sockets(bridge.pid)
    assert {p for p, _ in socks} == {"udp", "tcp"}, socks
    assert not beyond_loopback(bridge.pid), socks
    # the listener is gone: nobody listens, so the bridge drops its zenoh subscribers
    deadline = time.monotonic() + 10
    while bridge_subscriptions(s) != 0 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert bridge_subscriptions(s) == 0


def camera_error(s: Stack, depth: float) -> metrics.PoseError:
    with cli_node(s.settings) as node:
        world = node.call(node.keys.sim_world, WorldRequest(), WorldInfo)
        st = node.subscriber(node.keys.state, State, latest_only=True).recv(timeout=5)
    assert st is not None
    tag = next(t for t in world.tags if t.id == 0)
    return metrics.camera_error(st, frames.desired_camera_pose_world(tag, Pose(position=Vector3(z=depth))))


def test_servo_action_succeeds_on_ground_truth(stack) -> None:
    s, _ = stack
    reset(s)
    out = ros_side("servo", "--tag", "0", "--depth", "1.0", "--timeout", "60")
    (g,) = out["goals"]
    assert g["accepted"] and g["ros_status"] == SUCCEEDED and g["status"] == "SUCCEEDED", g
    assert g["feedback"] > 10 and "SERVOING" in g["phases"], g
    assert g["final_error"] < 0.01 and g["iterations"] > 0
    err = camera_error(s, 1.0)
    assert err.position_m < 0.01 and err.angle_deg < 1.0, err


def test_servo_cancel_is_canceled(stack) -> None:
    s, _ = stack
    reset(s)
    out = ros_side("servo", "--tag", "0", "--cancel-after", "5")
    (g,) = out["goals"]
    assert out["cancel_accepted"], out
    assert g["ros_status"] == CANCELED and g["status"] == "CANCELED", g


def test_servo_preempted_by_a_newer_goal(stack) -> None:
    s, _ = stack
    reset(s)
    out = ros_side("servo", "--tag", "0", "--preempt")
    first, second = out["goals"]
    assert first["accepted"] and second["accepted"]
    assert first["ros_status"] == ABORTED and first["status"] == "PREEMPTED", first
    assert second["ros_status"] == SUCCEEDED, second


def test_bad_goals_rejected_with_the_reason(stack) -> None:
    out = ros_side("rejects", "--bad", "family=99h9", "--bad", "nan", "--bad", "tag=999")
    reasons = {"family=99h9": "tag_family",  # refused by the wire model, in the bridge
               "nan": "finite",  # a NaN pose: likewise
               "tag=999": "outside the 36h11 family"}  # refused by the controller itself
    for g in out["goals"]:
        assert g["answered"] and not g["accepted"], g
        assert any(reasons[g["bad"]] in r for r in g["reasons"]), g
    assert len(out["goals"]) == 3


def test_parameters_validated_by_the_controller(stack) -> None:
    out = ros_side("params", "--get", "v_max,search.speed,interaction",
                   "--set", "v_max=0.3", "--set", "v_max=50.0", "--set", "interaction=\"sideways\"",
                   "--set", "interaction=\"current\"", "--set", "v_max=0.2")
    assert {"v_max", "search.speed", "interaction"} <= set(out["names"])
    ok, too_fast, bad_choice, ok2, ok3 = out["set"]
    assert ok["ok"] and ok2["ok"] and ok3["ok"], out["set"]
    # refused by the descriptor's range (the robot's ceiling, told by the controller's descriptor)
    assert not too_fast["ok"] and too_fast["reason"], too_fast
    # refused by the controller itself, with its reason
    assert not bad_choice["ok"] and "sideways" in bad_choice["reason"], bad_choice
    assert out["get"][2] == "current" and out["get_after"] == [pytest.approx(0.2), out["get"][1], "current"]


def test_bridge_rides_out_a_router_restart(stack) -> None:
    """Last in the module: it restarts the module's router. A Servo goal from rclpy is in flight
    when the router is killed; a new one comes up on the same port. The bridge reconnects by
    itself: the goal gets feedback again and SUCCEEDS (the bridge's zenoh ActionClient rode the
    outage out), the topics flow again and a new goal reaches the controller (refused with its
    reason: the goal path is back)."""
    s, bridge = stack
    reset(s, SMALL)  # a short flight: the outage is what this test is about
    with cli_node(s.settings) as node:
        fb = node.subscriber(node.keys.servo_feedback, Feedback)
        client = subprocess.Popen([str(ros2_python()), str(ROS_SIDE), "servo", "--tag", "0", "--depth", "1.0",
                                   "--timeout", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                  env=ros_env(), text=True)
        seen, deadline = 0, time.monotonic() + 60
        while seen < 10:  # the goal is flying
            assert client.poll() is None and time.monotonic() < deadline, client.communicate()
            seen += fb.recv(timeout=1) is not None
    kill_router(s)
    time.sleep(1.0)  # an outage, not a blip
    start_router_again(s)
    t_back = time.monotonic()
    out, err = client.communicate(timeout=240)
    assert client.returncode == 0, err[-3000:]
    (g,) = json.loads(out)["goals"]
    assert g["ros_status"] == SUCCEEDED and g["status"] == "SUCCEEDED", g
    assert g["t_last_fb"] > t_back, g  # feedback through the bridge after the router came back
    assert bridge.poll() is None
    # a new ROS 2 process: DDS discovery, then the bridge's demand timer declares the zenoh
    # subscribers; on a loaded box that alone took most of a 2 s window, so wait for the frames
    out = ros_side("listen", "--topics", "camera/image_raw,/tf", "--seconds", "30", "--until", "3")
    t = out["topics"]
    assert t["camera/image_raw"]["count"] >= 3 and t["/tf"]["count"] >= 3, (out, bridge_diag(s))
    (bad,) = ros_side("rejects", "--bad", "tag=999")["goals"]
    assert not bad["accepted"] and any("outside the 36h11 family" in r for r in bad["reasons"]), bad
