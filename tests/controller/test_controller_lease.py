"""The controller's answers and the vehicle's lease, against a real lockstep sim and detector.

A lockstep sim waits for each frame's ``cmd_vel``. A controller answers every frame, also before the
vehicle has granted it the lease (a fresh stack: the controller is up before the sim; another
commander holds the robot); those answers are refused. Once it wins the lease it must answer the
frame again, or the sim waits out its whole lockstep timeout for an answer already given (a
measured 2 s stall at the start of every fresh stack's first flight)."""

from __future__ import annotations

from ibvs_testing import wait_until

from schemas import Diagnostics, DiagnosticsRequest, ResetRequest, ResetResponse
from services.robot.commander import Commander

SMALL = ("--width", "320", "--height", "240")


def robot_counters(node) -> dict[str, float]:
    return node.call(node.keys.diag("robot"), DiagnosticsRequest(), Diagnostics, timeout=10).counters


def test_an_answer_refused_before_the_lease_is_sent_again_once_it_is_won(spawn, node):
    # a long lockstep timeout: without the second answer the frame waits 60 s (a miss), not ~0.2 s
    spawn("sim", "--mode", "lockstep", "--lockstep-timeout", "60", "--start", "0,0,1.2,0", *SMALL)
    spawn.wait_alive(node, "robot")
    holder = Commander(node.session, node.keys)  # the test holds the robot: the controller is refused
    assert holder.held, holder.why
    spawn("detector")
    ctrl = spawn("controller")
    spawn.wait_alive(node, "detector")
    spawn.wait_alive(node, "controller")
    # a reset publishes the episode's first frame, which both services now see
    r = node.call(node.keys.sim_reset, ResetRequest(x=0.0, y=0.0, z=1.2, yaw=0.0), ResetResponse, timeout=10)
    assert r.ok, r.message
    assert wait_until(lambda: robot_counters(node)["foreign"] >= 1, 20.0), "the controller's refused answer"
    c0 = robot_counters(node)
    holder.undeclare()  # released: the controller's commander asks again within 0.2 s
    assert wait_until(lambda: robot_counters(node)["frames_published"] >= c0["frames_published"] + 5, 20.0), \
        f"the frames went on after the lease changed hands: {robot_counters(node)}"
    c1 = robot_counters(node)
    assert c1["misses"] == 0, c1  # every frame got its answer; none waited out the lockstep timeout
    assert "refused before, sent again" in spawn.log_of(ctrl), spawn.log_of(ctrl)[-2000:]
