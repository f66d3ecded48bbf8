"""`ibvs up --driver ros2`: a ROS 2 drone is the robot (issue 22).

The drone: the lockstep sim in its own namespace (``drone``), its camera and IMU re-published
through ROS 2 by ``ibvs ros2`` (/drone/camera/image_raw, /drone/camera/camera_info, /drone/imu)
and its velocity input a ROS 2 TwistStamped topic (/drone/cmd_vel_in, tests/ros2/ros_side.py
drone-cmd: the frame found by the command's stamp). The robot ``uav`` is that drone through the
ROS 2 driver only: detector and controller see nothing of the sim, and the goal is checked on the
sim's ground truth. Then the same flight while a second ROS 2 publisher floods the camera topic.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from ibvs_testing import stop_proc
from ros2_testing import DOMAIN, ROS_SIDE, beyond_loopback, ros2_python, ros_env, sockets, start_bridge

from schemas import (
    Diagnostics,
    DiagnosticsRequest,
    Goal,
    Pose,
    ResetRequest,
    ResetResponse,
    RobotInfo,
    RobotInfoRequest,
    State,
    Vector3,
    WorldInfo,
    WorldRequest,
)
from services.common import frames
from services.common.bus import wait_for_liveliness
from services.common.cli_session import cli_node
from services.common.protocol import ActionClient, GoalEvent
from services.task_cli import metrics
from services.task_cli.stack import Stack, StackConfig

COMMAND_LATENCY_S = 0.01
SIM_MOUNT = "0,0,-0.035,0.7071067811865476,-0.7071067811865476,0,0"  # the sim's camera, looking down


@dataclass
class Drone:
    sim: Stack  # the drone: a lockstep sim in namespace "drone" and its bridge to ROS 2
    uav: Stack  # the robot "uav": detector, controller and `ibvs ros2-robot` on the drone's topics
    tmp: Path


def ros2_proc(*args: str, log: Path, **env: str) -> subprocess.Popen:
    """tests/ros2/ros_side.py ARGS under .venv-ros2 (JSON on stdout when it ends)."""
    return subprocess.Popen([str(ros2_python()), str(ROS_SIDE), *args], stdout=subprocess.PIPE,
                            stderr=log.open("w"), env=ros_env(**env), text=True)


def _login(stack: Stack, user: str) -> dict[str, str]:
    cred = stack.credential(user)
    return {"ZENOH_CONFIG": str(cred)} if cred is not None else {}


@pytest.fixture(scope="module")
def drone(tmp_path_factory) -> Iterator[Drone]:
    tmp = tmp_path_factory.mktemp("ros2-drone")
    drone_cfg = StackConfig(mode="lockstep", robot="drone", services=("robot",), log_dir=tmp / "drone")
    with Stack(drone_cfg) as sim:
        bridge = start_bridge(sim.endpoint, "drone", tmp / "bridge.log")
        cmd = ros2_proc("--ns", "drone", "drone-cmd", "--topic", "/drone/cmd_vel_in",
                        "--endpoint", sim.endpoint, log=tmp / "drone.log",
                        # it stands in for the drone's controller: it puts cmd_vel (closed bus)
                        **_login(sim, "controller"))
        try:
            with cli_node(sim.settings) as node:
                assert wait_for_liveliness(node.session, node.keys.alive("ros2"), 60)
            cfg = StackConfig(robot="uav", driver="ros2", endpoint=sim.endpoint, start_router=False,
                              log_dir=tmp / "uav", env={"ROS_DOMAIN_ID": str(DOMAIN)},
                              driver_args=("--image-topic", "/drone/camera/image_raw",
                                           "--info-topic", "/drone/camera/camera_info",
                                           "--imu-topic", "/drone/imu", "--cmd-topic", "/drone/cmd_vel_in",
                                           "--mount", SIM_MOUNT, "--max-speed", "2.0",
                                           "--max-yaw-rate", "3.14",
                                           # the bridge's hop, stated (robot/info -> the stop test)
                                           "--command-latency", str(COMMAND_LATENCY_S)))
            with Stack(cfg) as uav:
                yield Drone(sim, uav, tmp)
        finally:
            stop_proc(cmd)
            print("drone-cmd:", cmd.stdout.read() if cmd.stdout else "")
            stop_proc(bridge)


def diag(stack: Stack, service: str) -> dict[str, float]:
    with cli_node(stack.settings) as node:
        return node.call(node.keys.diag(service), DiagnosticsRequest(), Diagnostics, timeout=10).counters


def fly_large_case(d: Drone) -> list[GoalEvent]:
    """The thesis' large case on the uav (through ROS 2 only), checked on the drone's ground truth."""
    with cli_node(d.sim.settings) as node:
        start = ResetRequest(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18))
        r = node.call(node.keys.sim_reset, start, ResetResponse, timeout=10)
        assert r.ok, r.message
    with cli_node(d.uav.settings) as node:
        goal = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), timeout_s=60)
        events = list(ActionClient(node.session, node.keys).send(goal, server_timeout=20))
    res = events[-1]
    assert res.kind == "result" and res.result is not None, ([e.kind for e in events], res.text)
    assert res.result.status == "SUCCEEDED", res.result
    assert sum(e.kind == "feedback" for e in events) > 10
    with cli_node(d.sim.settings) as node:
        world = node.call(node.keys.sim_world, WorldRequest(), WorldInfo)
        st = node.subscriber(node.keys.state, State, latest_only=True).recv(timeout=5)
    assert st is not None
    tag = next(t for t in world.tags if t.id == 0)
    err = metrics.camera_error(st, frames.desired_camera_pose_world(tag, goal.pose))
    assert err.position_m < 0.02 and err.angle_deg < 2.0, err
    return events


def test_ros2_drone_flies_as_the_robot(drone: Drone) -> None:
    with cli_node(drone.uav.settings) as node:
        info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=10)
    assert info.kind == "ros2" and "state" not in info.provides
    assert info.command_latency_s == pytest.approx(COMMAND_LATENCY_S)  # what --command-latency said
    fly_large_case(drone)
    controller_log = drone.uav.child("controller").log_path.read_text()
    assert "commands act 10.0 ms after their frame's capture" in controller_log  # the stop test took it
    # the ROS 2 driver's own sockets: DDS on 127.0.0.1 (and the multicast group on lo), zenoh too
    robot = drone.uav.child("ros2-robot").proc.pid
    assert sockets(robot) and not beyond_loopback(robot), sockets(robot)


def test_a_flood_on_the_camera_topic_is_dropped_and_the_goal_still_flies(drone: Drone) -> None:
    """A second publisher on /drone/camera/image_raw, as fast as it can: the drone's frame again
    and again, and junk. Depth 1 keeps the robot from queuing it, the repeats are dropped as not
    newer and the junk as unusable, both counted; the drone's frames still reach the controller,
    none twice, and the goal succeeds on ground truth. (Not asserted: that no frame was lost.
    The camera topic is best effort, and on a loaded box Fast DDS drops a frame now and then with
    no flood at all; the lockstep sim then goes on after its timeout, a miss. Misses are printed.)"""
    sim0, robot0 = diag(drone.sim, "robot"), diag(drone.uav, "robot")
    flooder = ros2_proc("--ns", "drone", "flood", "--topic", "/drone/camera/image_raw",
                        "--endpoint", drone.sim.endpoint, log=drone.tmp / "flood.log")
    try:
        fly_large_case(drone)
        sim1, robot1 = diag(drone.sim, "robot"), diag(drone.uav, "robot")
        flood_socks = sockets(flooder.pid)
        assert flood_socks and not beyond_loopback(flooder.pid), flood_socks
    finally:
        flooder.send_signal(signal.SIGTERM)
        out, _ = flooder.communicate(timeout=30)
    sent = json.loads(out)
    delta = {k: robot1[k] - robot0[k] for k in ("ros_frames", "stale_frames", "bad_ros_messages",
                                                "frames_published")}
    frames_flown = sim1["frames_published"] - sim0["frames_published"]
    print("flood:", sent, "robot:", delta, "sim frames:", frames_flown)
    print("sim misses during the flood:", sim1["misses"] - sim0["misses"])
    # never more frames than the drone made (+ the ones in flight at the two snapshots): no repeat
    # was passed on; and most of them reached the controller: the flood did not starve the robot
    assert frames_flown / 2 < delta["frames_published"] <= frames_flown + 2, (delta, frames_flown)
    assert sent["frames"] > frames_flown and sent["junk"] > frames_flown, (sent, frames_flown)
    assert delta["stale_frames"] > 0 and delta["bad_ros_messages"] > 0, delta
