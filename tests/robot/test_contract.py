"""The robot contract (services/robot/contract.py, docs/robot.md): the parts every vehicle and camera
get right once. Pure parts without zenoh; the bus parts against a real router, with a vehicle made of
the contract itself (what a driver is) and a controller's real Commander."""

from __future__ import annotations

import time

import pytest
from robot_testing import INFO, ContractVehicle

from schemas import (
    CameraInfo,
    Header,
    Image,
    Pose,
    RobotInfo,
    RobotInfoRequest,
    Twist,
    Vector3,
    parts_alive,
    role_tokens,
)
from services.common.bus import CallError, Node
from services.robot import drivers
from services.robot.capabilities import capability_gap
from services.robot.commander import Commander
from services.robot.contract import CameraContract, CommandWatchdog, check_command


def twist(vx: float = 0.0, wz: float = 0.0, commander: str = "", seq: int = 0) -> Twist:
    return Twist(header=Header(stamp=0.0, seq=seq, frame_id="body"), linear=Vector3(x=vx),
                 angular=Vector3(z=wz), commander=commander)


def test_ceiling_names_the_limit() -> None:
    assert check_command(twist(0.99, 0.49), INFO) is None
    assert "exceeds 1.0 m/s" in check_command(twist(1.01), INFO)
    assert "exceeds 0.5 rad/s" in check_command(twist(wz=-0.6), INFO)


def test_watchdog_trips_once_and_only_a_command_releases_it() -> None:
    wd = CommandWatchdog(0.5, t0=10.0)
    assert not wd.expired(10.5)  # exactly the timeout: still fresh (the sim's historical > test)
    assert wd.expired(10.5 + 1e-6) and wd.expired(11.0) and wd.trips == 1
    assert wd.feed(11.2) and not wd.expired(11.6)
    assert wd.expired(11.8) and wd.trips == 2
    wd.reset(20.0)
    assert not wd.tripped and not wd.expired(20.4)
    with pytest.raises(ValueError):
        CommandWatchdog(0.0)


def test_parts_by_role() -> None:
    assert role_tokens("camera") == ("camera", "robot") and role_tokens("detector") == ("detector",)
    assert parts_alive({"robot", "detector"}) == {"camera": True, "vehicle": True, "detector": True,
                                                  "controller": False}
    assert parts_alive({"camera"}) == {"camera": True, "vehicle": False, "detector": False,
                                       "controller": False}
    with pytest.raises(ValueError):
        role_tokens("sim")


def test_capability_gaps_say_why() -> None:
    from services.sim.simulator import ROBOT_INFO as sim

    assert RobotInfo(max_speed=1.0, max_yaw_rate=1.0).provides == []  # saying nothing claims nothing
    assert capability_gap(sim, "state") is None and capability_gap(sim, "reset") is None
    gap = capability_gap(INFO, "state")
    assert "has no ground truth" in gap and "(test:" in gap
    assert "no vehicle answers robot/info" in capability_gap(None, "reset")


def test_driver_registry_and_unknown_driver() -> None:
    sim = drivers.get("sim")
    launch = drivers.Launch(robot="uav", mode="lockstep", start="0,0,1,0", args=("--seed", "3"))
    [child] = sim.children(launch)
    assert child.token == "robot" and child.argv == ["sim", "--mode", "lockstep", "--start", "0,0,1,0",
                                                     "--seed", "3"]
    with pytest.raises(ValueError, match="unknown robot driver 'nope'"):
        drivers.get("nope")


def _until(pred, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_vehicle_obeys_its_commander_within_the_ceiling_and_stops_on_its_watchdog(settings, node) -> None:
    now = [100.0]
    v = ContractVehicle(settings, clock=lambda: now[0])
    try:
        info = node.call(node.keys.robot_info, RobotInfoRequest(), RobotInfo)
        assert info == INFO
        pub = node.publisher(node.keys.cmd_vel, Twist)
        pub.put(twist(0.2, commander="0-nobody"))  # no commander token yet: foreign
        assert _until(lambda: v.contract.foreign == 1)
        assert v.contract.command_for() is None
        cmdr = Commander(node.session, node.keys)
        assert _until(lambda: v.contract.lock.current == cmdr.id)
        pub.put(cmdr.stamp(twist(5.0)))  # beyond the ceiling: rejected, never the setpoint
        assert _until(lambda: v.contract.rejected == 1)
        assert v.contract.command_for() is None
        pub.put(cmdr.stamp(twist(0.3, seq=7)))
        assert _until(lambda: v.contract.commands == 1)
        assert v.contract.command_for().header.seq == 7
        pub.put(twist(0.9, commander="00000000000000000000-rogue"))  # forged, no token: foreign
        assert _until(lambda: v.contract.foreign == 2)
        assert v.contract.command_for().linear.x == pytest.approx(0.3)
        now[0] += 0.31  # the vehicle's own clock passes watchdog_s: stop, and stay stopped
        assert v.contract.command_for() is None and v.contract.watchdog.trips == 1
        now[0] -= 0.2  # even if the clock were read earlier again, the stale setpoint is gone
        assert v.contract.command_for() is None
        cmdr.undeclare()
    finally:
        v.close()


def test_camera_contract_serves_and_repeats_camera_info(settings, node) -> None:
    info = CameraInfo(header=Header(stamp=0.0, seq=0, frame_id="camera_optical"), width=8, height=4,
                      fx=10.0, fy=10.0, cx=3.5, cy=1.5, mount=Pose())
    got: list[CameraInfo] = []
    node.subscriber(node.keys.camera_info, CameraInfo, on_message=got.append)
    frames: list[Image] = []
    node.subscriber(node.keys.camera_image, Image, on_message=frames.append)
    with Node("camera", settings, handle_signals=False, wait_s=10) as cam_node:
        cam = CameraContract(cam_node, info, info_period_s=0.1)
        replies: list[CameraInfo] = []

        def served() -> bool:  # the queryable reaches the router a moment after it is declared
            try:
                replies.append(node.call(node.keys.camera_info, None, CameraInfo, timeout=1.0))
            except CallError as exc:
                if not exc.no_server:
                    raise
            return bool(replies)

        assert _until(served)
        assert replies[0] == info
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            cam.periodic()
            time.sleep(0.01)
        cam.publish(Image(header=Header(stamp=1.0, seq=1), width=8, height=4, data=bytes(32)))
        assert _until(lambda: len(frames) == 1)
    assert 3 <= len(got) <= 7, len(got)  # every 0.1 s over 0.5 s
