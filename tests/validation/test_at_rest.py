"""Issue 24, where the robot stays: the full stack in lockstep (sim, detector, controller), the
result is declared at rest, so the ground truth 2 s after it (``FlightReport.rest_*``) is where
the result said the robot was. Before the at-rest test (``success/coast_s``) the small case
succeeded at 11 mm/s, 1.2 mm off, and came to rest 4.6 mm off."""

from __future__ import annotations

from schemas import Goal, Pose, Quaternion, Vector3
from services.common.cli_session import cli_node
from services.task_cli.flight import REST_S, THESIS_SCENARIOS, fly
from services.task_cli.stack import Stack, StackConfig

GOAL = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0), orientation=Quaternion()), timeout_s=60.0)


def test_success_is_at_rest_and_the_robot_stays_there():
    with Stack(StackConfig(mode="lockstep")) as stack, cli_node(stack.settings, "test") as node:
        rep = fly(node, THESIS_SCENARIOS["small"], goal=GOAL)
    assert rep.status == "SUCCEEDED", rep
    assert rep.states[-1].header.stamp >= rep.reset_stamp + rep.duration_s + REST_S  # flown that long
    assert rep.speed_at_result_m_s is not None and rep.speed_at_result_m_s < 0.004, rep.speed_at_result_m_s
    assert rep.rest_position_error_mm is not None and rep.final_position_error_mm is not None
    # at 1 m: within 2 mm at rest (issue 24), and no coasting away after the result (it was
    # 3.4 mm farther at rest than at the result before)
    assert rep.rest_position_error_mm < 2.0, rep.summary()
    assert rep.rest_position_error_mm < rep.final_position_error_mm + 0.5, rep.summary()
    assert rep.rest_angle_error_deg is not None and rep.rest_angle_error_deg < 0.2, rep.summary()
