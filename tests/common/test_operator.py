"""The operator facade (issue 26): one goal and one reset from every front end, degrees at the
human edge and radians on the wire; bad input named before anything is sent. Pure, no zenoh."""

from __future__ import annotations

import math

import pytest

from services.common.operator import OperatorInputError, build_goal, goal_pose, reset_request
from services.foxglove.live import GoalCall, ResetCall
from services.task_cli.cmd_task import build_goal as cli_goal
from services.view.form import goal_from_form, reset_from_form


def test_the_cli_the_view_and_foxglove_build_the_same_goal():
    want = build_goal(7, depth=1.3, x=0.1, y=-0.2, yaw_deg=30.0, features="points")
    cli = cli_goal(7, "36h11", 1.3, 0.1, -0.2, 30.0, None, None, None, None, None, features="points")
    view = goal_from_form({"tag_id": 7, "depth": "1.3", "x": "0.1", "y": "-0.2", "yaw": "30",
                           "features": "points"}, None)
    fox = GoalCall(tag_id=7, depth=1.3, x=0.1, y=-0.2, yaw=30.0, features="points").goal()
    assert cli == view == fox == want
    q = want.pose.orientation
    assert (q.z, q.w) == pytest.approx((math.sin(math.radians(15)), math.cos(math.radians(15))))
    assert goal_pose(1.3, 0.1, -0.2, 30.0) == want.pose


def test_the_view_and_foxglove_reset_in_degrees_like_ibvs_reset():
    want = reset_request(0.5, -1.0, 2.0, 90.0)
    assert want.yaw == pytest.approx(math.pi / 2)
    assert reset_from_form({"x": "0.5", "y": "-1", "z": "2", "yaw": "90"}) == want
    call = ResetCall(x=0.5, y=-1.0, z=2.0, yaw=90.0)
    assert reset_request(call.x, call.y, call.z, call.yaw) == want


def test_default_feature_set_and_bad_input_named():
    assert build_goal(0).features == "moments" and build_goal(0).pose.position.z == 1.0
    with pytest.raises(OperatorInputError, match=r"goal: family: unknown tag family 'x9'") as e:
        build_goal(0, family="x9")
    assert e.value.arg == "family"
    with pytest.raises(OperatorInputError, match=r"goal: tag_id: the 16h5 family has ids 0-29"):
        build_goal(30, family="16h5")
    with pytest.raises(OperatorInputError, match=r"goal: features: "):
        build_goal(0, features="x" * 1000)
    with pytest.raises(OperatorInputError, match=r"reset: "):
        reset_request(0.0, 0.0, math.inf, 0.0)
