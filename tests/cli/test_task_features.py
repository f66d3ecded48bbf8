"""The CLI and the flight metrics read features from the set (issue 15); pure, no zenoh."""

from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from schemas import CameraInfo, Feedback, Header, Pose, Quaternion, State, TagInfo, Twist, Vector3
from services.common import frames
from services.common.geometry import matrix_to_quat
from services.task_cli import metrics
from services.task_cli.cli import main as ibvs_main
from services.task_cli.cmd_task import _fmt_fb, build_goal

H = Header(stamp=0.0, seq=0)
INFO = CameraInfo(header=H, width=640, height=480, fx=268.5, fy=268.5, cx=319.5, cy=239.5, mount=Pose())
TAG = TagInfo(id=0, size=0.2, position=Vector3(), yaw=0.0)


def test_send_takes_features():
    g = build_goal(0, "36h11", 1.0, 0.0, 0.0, 0.0, None, None, None, None, None, features="points")
    assert g.features == "points"
    assert build_goal(0, "36h11", 1.0, 0.0, 0.0, 0.0, None, None, None, None, None).features == "moments"
    r = CliRunner().invoke(ibvs_main, ["task", "send", "--help"])
    assert r.exit_code == 0 and "--features" in r.output


def _fb(names, units, e, **kw):
    e_map = dict(zip(names, e, strict=True))
    return Feedback(goal_id="g", stamp=1.0, phase="SERVOING", tag_visible=True, error=e_map, s=e_map,
                    s_star=dict.fromkeys(names, 0.0), feature_units=dict(zip(names, units, strict=True)),
                    error_norm=0.012, error_rotation=0.1, command=Twist(header=H), **kw)


def test_feedback_line_names_each_feature_with_its_unit():
    line = _fmt_fb(_fb(["xn", "yn", "an", "theta"], ["m", "m", "m", "rad"], [0.1, -0.2, 0.05, 0.5]))
    assert "xn +0.100" in line and "an +0.050" in line and "theta  +28.6 deg" in line and "5.7 deg" in line
    names = [f"{a}_{c}" for c in ("tl", "tr", "br", "bl") for a in "xy"]
    line = _fmt_fb(_fb(names, ["1"] * 8, [0.0, 0.01, 0.0, -0.3, 0, 0, 0, 0], feature_set="points"))
    assert "8 points features, max |e| y_tr -0.300" in line


def test_path_length_and_border_margin():
    t_des, R_des = frames.desired_camera_pose_world(TAG, Pose(position=Vector3(z=1.0)))
    q = matrix_to_quat(tuple(map(tuple, R_des)))

    def state(p):
        return State(header=H, body=Pose(), linear_velocity=Vector3(), angular_velocity=Vector3(),
                     camera=Pose(position=Vector3(x=p[0], y=p[1], z=p[2]),
                                 orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))

    above = state(t_des)
    corners = metrics.tag_corners_px(above, TAG, INFO)
    us = sorted(u for u, _ in corners)
    assert us[0] == pytest.approx(319.5 - 26.85) and us[-1] == pytest.approx(319.5 + 26.85)
    assert metrics.border_margin_px(corners, INFO) == pytest.approx(240 - 26.85)
    path = [state(t_des + np.array([0.3, 0.0, 0.0])), state(t_des + np.array([0.3, 0.4, 0.0])), above]
    assert metrics.path_length_m(path) == pytest.approx(0.4 + 0.5)
    assert metrics.border_margin_px(metrics.tag_corners_px(state(t_des + np.array([5.0, 0, 0])), TAG, INFO),
                                    INFO) < 0


def test_plot_draws_a_points_recording_by_name(tmp_path):
    """Panel (a) takes the 8 rows and their names from the feedback, (b) the stop test's errors."""
    from pathlib import Path

    from services.task_cli.plot import _feature_label, plot_recording
    from services.task_cli.record import Entry, Recording

    ns = "ibvs/uav"
    names = [f"{a}_{c}" for c in ("tl", "tr", "br", "bl") for a in "xy"]
    fbs = [Entry(10**8 * i, _fb(names, ["1"] * 8, [0.05 * 0.9**i] * 8, feature_set="points"))
           for i in range(30)]
    rec = Recording(Path("points.mcap"), ns)
    rec.topics = {f"{ns}/servo/feedback": fbs}
    drawn = plot_recording(rec, tmp_path / "p.png")
    assert drawn[:3] == ["feature_errors", "error_norm", "commanded_velocity"]
    assert (tmp_path / "p.png").stat().st_size > 10_000
    assert _feature_label("x_tl", "1") == "$e_{x_{tl}}$ [1]" and _feature_label("an", "m") == r"$e_{a_n}$ [m]"
