"""`ibvs up --driver ros2`: a ROS 2 drone is the robot (issue 22).

The drone: the lockstep sim in its own namespace (``drone``), its camera and IMU re-published
through ROS 2 by ``ibvs ros2`` (/drone/camera/image_raw, /drone/camera/camera_info, /drone/imu)
and its velocity input a ROS 2 TwistStamped topic (/drone/cmd_vel_in, tests/ros2/ros_side.py
drone-cmd: the frame found by the command's stamp). The robot ``uav`` is that drone through the
ROS 2 driver only: detector and controller see nothing of the sim, and the goal is checked on the
sim's ground truth.
"""

from __future__ import annotations

import math
import subprocess

from ibvs_testing import stop_proc
from ros2_testing import DOMAIN, ROS_SIDE, ros2_python, ros_env, start_bridge

from schemas import (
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
from services.common.protocol import ActionClient
from services.task_cli import metrics
from services.task_cli.stack import Stack, StackConfig

SIM_MOUNT = "0,0,-0.035,0.7071067811865476,-0.7071067811865476,0,0"  # the sim's camera, looking down


def test_ros2_drone_flies_as_the_robot(tmp_path) -> None:
    py = ros2_python()
    drone_cfg = StackConfig(mode="lockstep", robot="drone", services=("robot",), log_dir=tmp_path / "drone")
    with Stack(drone_cfg) as sim:
        bridge = start_bridge(sim.endpoint, "drone", tmp_path / "bridge.log")
        drone = subprocess.Popen([str(py), str(ROS_SIDE), "--ns", "drone", "drone-cmd", "--topic",
                                  "/drone/cmd_vel_in", "--endpoint", sim.endpoint],
                                 stdout=subprocess.PIPE, stderr=(tmp_path / "drone.log").open("w"),
                                 env=ros_env(), text=True)
        try:
            with cli_node(sim.settings) as node:
                assert wait_for_liveliness(node.session, node.keys.alive("ros2"), 60)
            cfg = StackConfig(robot="uav", driver="ros2", endpoint=sim.endpoint, start_router=False,
                              log_dir=tmp_path / "uav", env={"ROS_DOMAIN_ID": str(DOMAIN)},
                              driver_args=("--image-topic", "/drone/camera/image_raw",
                                           "--info-topic", "/drone/camera/camera_info",
                                           "--imu-topic", "/drone/imu", "--cmd-topic", "/drone/cmd_vel_in",
                                           "--mount", SIM_MOUNT, "--max-speed", "2.0",
                                           "--max-yaw-rate", "3.14"))
            with Stack(cfg) as uav:
                with cli_node(uav.settings) as node:
                    info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo, timeout=10)
                    assert info.kind == "ros2" and "state" not in info.provides
                with cli_node(sim.settings) as node:
                    start = ResetRequest(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18))  # the large case
                    r = node.call(node.keys.sim_reset, start, ResetResponse, timeout=10)
                    assert r.ok, r.message
                with cli_node(uav.settings) as node:
                    goal = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), timeout_s=60)
                    events = list(ActionClient(node.session, node.keys).send(goal, server_timeout=20))
                res = events[-1]
                assert res.kind == "result" and res.result is not None, ([e.kind for e in events], res.text,
                                                                          (tmp_path / "uav").glob("*.log"))
                assert res.result.status == "SUCCEEDED", res.result
                assert sum(e.kind == "feedback" for e in events) > 10
                with cli_node(sim.settings) as node:
                    world = node.call(node.keys.sim_world, WorldRequest(), WorldInfo)
                    st = node.subscriber(node.keys.state, State, latest_only=True).recv(timeout=5)
                assert st is not None
                tag = next(t for t in world.tags if t.id == 0)
                err = metrics.camera_error(st, frames.desired_camera_pose_world(tag, goal.pose))
                assert err.position_m < 0.02 and err.angle_deg < 2.0, err
        finally:
            stop_proc(drone)
            stop_proc(bridge)
