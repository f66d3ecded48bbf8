"""Goal validation rules and the per-frame servo state machine, in process with the kinematic
plant (no zenoh)."""

from __future__ import annotations

import math

import pytest

from schemas import Goal, Pose, Quaternion, Vector3
from services.controller.camera import ControllerCamera
from services.controller.params import Params
from services.controller.plant import KinematicPlant, Tag, camera_info
from services.controller.servo import Servo, error_line, predicted_error
from services.controller.validation import GoalInvalid, validate_goal

CAM = ControllerCamera.from_info(camera_info())
P = Params.load(profile="default", environ={})


def goal(**kw) -> Goal:
    pose = kw.pop("pose", Pose(position=Vector3(z=1.0)))
    return Goal.model_construct(
        **{
            "tag_id": 0,
            "tag_family": "36h11",
            "pose": pose,
            "tag_size": None,
            "tolerance_translation": None,
            "tolerance_rotation": None,
            "timeout_s": None,
            **kw,
        }
    )


def q_about(axis, angle):
    s = math.sin(angle / 2)
    return Quaternion(x=axis[0] * s, y=axis[1] * s, z=axis[2] * s, w=math.cos(angle / 2))


def test_valid_goal():
    task = validate_goal(
        Goal(tag_id=18, pose=Pose(position=Vector3(x=0.1, z=1.5), orientation=q_about((0, 0, 1), 2.0))),
        P,
        CAM,
    )
    assert task.desired.s_star.an == pytest.approx(1.5) and task.desired.s_star.xn == pytest.approx(0.1)
    assert task.desired.s_star.theta == pytest.approx(2.0)
    assert task.tag_size == P["tag_size"] and task.timeout_s == P["goal_timeout"]
    assert task.tol_translation == P["tol/error/translation"]


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"tag_family": "36h12"}, "unknown tag family"),
        ({"tag_id": -1}, "negative"),
        (
            {
                "pose": Pose.model_construct(
                    position=Vector3.model_construct(x=float("nan"), y=0.0, z=1.0), orientation=Quaternion()
                )
            },
            "finite",
        ),
        ({"tag_size": float("inf")}, "tag_size must be a finite"),
        (
            {"pose": Pose(position=Vector3(z=1.0), orientation=Quaternion(x=0, y=0, z=0, w=0))},
            r"norm 0.*thesis' example goal",
        ),
        (
            {"pose": Pose(position=Vector3(z=1.0), orientation=Quaternion(x=0, y=0, z=0, w=1.01))},
            "not within 1e-3",
        ),
        (
            {"pose": Pose(position=Vector3(z=1.0), orientation=q_about((1, 0, 0), math.radians(3)))},
            "4-DOF aerial robot cannot hold a tilted camera",
        ),
        (
            {"pose": Pose(position=Vector3(z=1.0), orientation=q_about((0, 1, 0), math.pi))},
            "tilts the tag plane 180",
        ),
        ({"pose": Pose(position=Vector3(z=0.2))}, r"outside \[0.3, 10\]"),
        ({"pose": Pose(position=Vector3(z=12.0))}, r"outside \[0.3, 10\]"),
        ({"pose": Pose(position=Vector3(x=1.2, z=1.0))}, "leaves the image"),
        ({"tolerance_translation": 0.0}, "tolerance_translation must be positive"),
        ({"tolerance_rotation": -1.0}, "tolerance_rotation must be positive"),
        ({"timeout_s": 0.0}, "timeout_s must be positive"),
        ({"tag_size": -0.2}, "tag_size must be positive"),
    ],
)
def test_every_rejection_rule_has_its_reason(kw, match):
    with pytest.raises(GoalInvalid, match=match):
        validate_goal(goal(**kw), P, CAM)


def test_small_tilt_within_2_deg_is_accepted_and_no_camera_is_rejected():
    validate_goal(
        goal(pose=Pose(position=Vector3(z=1.0), orientation=q_about((1, 0, 0), math.radians(1.5)))), P, CAM
    )
    with pytest.raises(GoalInvalid, match="no camera/info"):
        validate_goal(goal(), P, None)


# -- the state machine ---------------------------------------------------------------------------


def fly(servo: Servo, plant: KinematicPlant, frames: int, hide=None, dt=1 / 30):
    """Run ``frames`` frames; ``hide(k)`` -> True hides the tag on frame k. Returns outputs."""
    outs = []
    for k in range(frames):
        plant.hidden = bool(hide and hide(k))
        out = servo.step(plant.detections(), plant.imu())
        outs.append(out)
        assert out.twist.header.seq == plant.seq and out.twist.header.stamp == plant.t
        if out.outcome is not None:
            break
        tw = out.twist
        plant.advance((tw.linear.x, tw.linear.y, tw.linear.z), tw.angular.z, dt)
    return outs


def start(profile="default", g=None, **plant_kw):
    params = Params.load(profile=profile, environ={})
    plant = KinematicPlant(**{"x": -0.9, "y": -0.5, "z": 2.0, "yaw": math.radians(18), **plant_kw})
    servo = Servo(params, ControllerCamera.from_info(plant.info))
    servo.start(validate_goal(g or Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0))), params, servo.camera))
    return servo, plant


@pytest.mark.parametrize("tilt", [False, True])
def test_large_case_converges_and_succeeds(tilt):
    servo, plant = start(tilt=tilt)
    outs = fly(servo, plant, 30 * 30)
    assert outs[-1].outcome is not None and outs[-1].outcome.status == "SUCCEEDED", outs[-1].phase
    assert outs[-1].twist.linear.x == 0.0 and outs[-1].twist.angular.z == 0.0
    assert abs(plant.x) < 0.003 and abs(plant.y) < 0.003 and abs(plant.z - 1.035) < 0.003
    assert abs(plant.yaw) < math.radians(0.3)
    speeds = [math.sqrt(o.twist.linear.x**2 + o.twist.linear.y**2 + o.twist.linear.z**2) for o in outs]
    assert max(speeds) <= 0.2 + 1e-12 and max(abs(o.twist.angular.z) for o in outs) <= 0.2 + 1e-12
    assert {o.phase for o in outs[:-1]} == {"SERVOING"} and outs[-1].phase == "CONVERGED"
    # idle afterwards: zero commands
    after = servo.step(plant.detections(), plant.imu())
    assert after.phase == "IDLE" and after.twist.linear.x == 0.0


def test_offset_and_yawed_goal():
    g = Goal(
        tag_id=0, pose=Pose(position=Vector3(x=0.1, y=-0.05, z=1.2), orientation=q_about((0, 0, 1), 2.5))
    )
    servo, plant = start(g=g, x=0.2, y=0.1, z=1.5, yaw=-0.5)
    outs = fly(servo, plant, 30 * 40)
    assert outs[-1].outcome and outs[-1].outcome.status == "SUCCEEDED"
    # theta = robot yaw - tag yaw (a tag with yaw 0 looks upright at robot yaw 0): the robot ends
    # at yaw 2.5 rad, whichever way round it turned
    assert math.remainder(plant.yaw - 2.5, 2 * math.pi) == pytest.approx(0.0, abs=0.005)


def test_thesis_profile_runs_at_the_rate_cap():
    servo, plant = start(profile="thesis")
    outs = fly(servo, plant, 90)
    updated = sum(o.updated for o in outs)
    assert updated == 60  # 20 Hz of a 30 Hz camera: two frames in three
    for a, b in zip(outs, outs[1:], strict=False):
        if not b.updated:
            assert b.command == a.command  # repeated


def test_lost_target_hold_search_abort_and_reacquire():
    servo, plant = start()
    outs = fly(servo, plant, 60)
    assert outs[-1].phase == "SERVOING"
    n = len(outs)
    # hidden for 2 s: hold (zero) for lost_hold, then search (climb, move toward the tag)
    outs2 = fly(servo, plant, 60, hide=lambda k: True)
    phases = [o.phase for o in outs2]
    hold = int(P["lost_hold"] * 30)
    assert set(phases[:hold]) == {"HOLDING"} and all(o.twist.linear.z == 0.0 for o in outs2[:hold])
    assert phases[-1] == "SEARCHING"
    last = outs2[-1].twist
    assert last.linear.z > 0.0  # climbing
    assert last.linear.x > 0.0 and last.linear.y > 0.0  # back toward the tag (it lies ahead-left)
    # reacquire: servoing resumes and succeeds
    outs3 = fly(servo, plant, 30 * 40)
    assert outs3[0].phase == "SERVOING" and outs3[-1].outcome and outs3[-1].outcome.status == "SUCCEEDED"
    assert n > 0
    # hidden for good: ABORTED "target lost" after lost_timeout, hovering
    servo2, plant2 = start()
    fly(servo2, plant2, 30)
    outs4 = fly(servo2, plant2, int(30 * (P["lost_timeout"] + 1)), hide=lambda k: True)
    assert outs4[-1].outcome and outs4[-1].outcome.status == "ABORTED"
    assert "target lost" in outs4[-1].outcome.message and outs4[-1].twist.linear.z == 0.0
    assert len(outs4) == pytest.approx(P["lost_timeout"] * 30, abs=2)


def test_target_not_found_after_acquire_timeout():
    servo, plant = start()
    outs = fly(servo, plant, 30 * 10, hide=lambda k: True)
    assert {o.phase for o in outs[:-1]} == {"ACQUIRING"}
    assert outs[-1].outcome and outs[-1].outcome.status == "ABORTED"
    assert "target not found" in outs[-1].outcome.message
    assert len(outs) == pytest.approx(P["acquire_timeout"] * 30, abs=2)


def test_goal_timeout():
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), timeout_s=2.0)
    servo, plant = start(g=g)
    outs = fly(servo, plant, 300)
    assert outs[-1].outcome and outs[-1].outcome.status == "ABORTED" and "timeout" in outs[-1].outcome.message
    assert len(outs) == pytest.approx(61, abs=2)


def test_other_tag_is_ignored():
    servo, plant = start(tags=[Tag(id=5, x=0.0), Tag(id=0, x=0.3, y=0.1)])
    outs = fly(servo, plant, 30 * 30)
    assert outs[-1].outcome and outs[-1].outcome.status == "SUCCEEDED"
    assert plant.x == pytest.approx(0.3, abs=0.005) and plant.y == pytest.approx(0.1, abs=0.005)


def test_deterministic():
    runs = []
    for _ in range(2):
        servo, plant = start(tilt=True, noise_px=0.3, seed=7)
        runs.append(
            [
                (o.twist.linear.x, o.twist.linear.y, o.twist.linear.z, o.twist.angular.z)
                for o in fly(servo, plant, 200)
            ]
        )
    assert runs[0] == runs[1]


def test_attitude_compensation_helps_at_high_speed():
    """v_max 1 m/s with a tilting plant: compensation on converges cleanly; off it wobbles more."""
    results = {}
    for comp in (True, False):
        params = Params.load(profile="default", environ={})
        params.update({"v_max": 1.0, "attitude_compensation": comp, "lambda/zero": 2.0, "lambda/inf": 1.0})
        plant = KinematicPlant(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18), tilt=True, tau=0.15)
        servo = Servo(params, ControllerCamera.from_info(plant.info))
        servo.start(validate_goal(Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0))), params, servo.camera))
        outs = fly(servo, plant, 30 * 20)
        results[comp] = (outs[-1].outcome.status if outs[-1].outcome else outs[-1].phase, len(outs))
    assert results[True][0] == "SUCCEEDED"
    assert results[False][0] != "SUCCEEDED" or results[False][1] > results[True][1]


def _servo_with(**changes):
    params = Params.load(profile="default", environ={})
    params.update(changes)
    servo = Servo(params, CAM)
    return servo, params


def test_windowed_success_averages_jumps_but_not_a_sweep():
    servo, params = _servo_with(
        **{
            "success_frames": 10,
            "success/max_factor": 4.0,
            "tol/error/translation": 1e-3,
            "success/depth_exponent": 0.0,
            "success/coast_s": 0.0,
        }
    )
    task = validate_goal(goal(), params, CAM)
    servo.start(task)
    # a detector jump of 3 mm in one frame among 0.2 mm ones: the mean (0.5 mm) passes
    errs = [(0.0, 0.0, 2e-4, 0.0)] * 9 + [(0.0, 0.0, 3e-3, 0.0)]
    oks = [servo._converged(k / 30, e, task)[0] for k, e in enumerate(errs)]
    assert oks == [False] * 9 + [True]
    # sweeping through the goal from +5 mm to -5 mm: the mean is 0 but frames are far out
    servo.start(task)
    sweep = [(0.0, 0.0, 5e-3 - i * 1e-3 * 10 / 9, 0.0) for i in range(10)]
    assert not any(servo._converged(k / 30, e, task)[0] for k, e in enumerate(sweep))
    # the tolerance scales with depth: at Z* = 2 m and exponent 2, four times looser
    servo2, params2 = _servo_with(**{"success/depth_exponent": 2.0, "tol/error/translation": 1e-3})
    task2 = validate_goal(goal(pose=Pose(position=Vector3(z=2.0))), params2, CAM)
    assert servo2.tolerance_translation(task2) == pytest.approx(4e-3)


def test_error_line_and_where_the_camera_stops():
    ramp = [(k / 30, (0.003 * k / 30, -0.004 * k / 30, 0.0, 0.0)) for k in range(10)]
    tm, mean, slope = error_line(ramp)
    assert slope == pytest.approx((0.003, -0.004, 0.0)) and tm == pytest.approx(4.5 / 30)
    # the line at the last frame (0.3 s: 1.5 mm at 5 mm/s), then 0.4 s more at 5 mm/s: 3.5 mm
    assert predicted_error(ramp, 0.4) == pytest.approx(0.005 * (9 / 30 + 0.4))
    still = [(k / 30, (1e-3, 0.0, 2e-4, 0.1)) for k in range(10)]
    assert predicted_error(still, 0.4) == pytest.approx(math.hypot(1e-3, 2e-4))
    assert error_line(ramp[:1]) is None and predicted_error(ramp[:1], 0.4) == math.inf


def test_success_waits_until_at_rest_not_while_crossing():
    """Crossing the goal at 5 mm/s inside the tolerance: every frame within 0.8 mm of it, mean
    0, so the window test alone passes; with success/coast_s 0.4 s the camera would stop 2.7 mm
    past the goal, so it does not, and the same window at rest does."""
    crossing = [(0.0, 0.0, 8e-4 - k * 5e-3 / 30, 0.0) for k in range(10)]  # +0.8 to -0.7 mm
    for coast, want in ((0.0, True), (0.4, False)):
        servo, params = _servo_with(**{"success/coast_s": coast, "success/depth_exponent": 0.0,
                                       "success_frames": 10})
        task = validate_goal(goal(), params, CAM)
        servo.start(task)
        oks = [servo._converged(k / 30, e, task) for k, e in enumerate(crossing)]
        assert oks[-1][0] is want, oks[-1]
    assert oks[-1][2] == pytest.approx(7e-4 + 5e-3 * 0.4, rel=0.01)
    servo.start(task)
    assert [servo._converged(k / 30, (0.0, 0.0, 5e-4, 0.0), task)[0] for k in range(10)][-1]


def test_the_stop_test_looks_past_the_vehicles_command_latency():
    """A vehicle whose commands act L s after their frame (RobotInfo.command_latency_s: a lockstep
    sim's --latency) goes on at the last command's velocity for L before it coasts: the predicted
    stop moves L x the slope farther. Slow enough (1.5 mm/s) to pass within 1 mm without the
    latency, it does not with 0.4 s of it."""
    slow = [(0.0, 0.0, 5e-4 - k * 1.5e-3 / 30, 0.0) for k in range(10)]  # +0.5 to +0.05 mm
    preds = {}
    for latency, want in ((0.0, True), (0.4, False)):
        servo, params = _servo_with(**{"success/coast_s": 0.4, "success/depth_exponent": 0.0,
                                       "success_frames": 10, "tol/error/translation": 1e-3})
        servo.set_command_latency(latency)
        task = validate_goal(goal(), params, CAM)
        servo.start(task)
        ok, _, preds[latency] = [servo._converged(k / 30, e, task) for k, e in enumerate(slow)][-1]
        assert ok is want, (latency, preds[latency])
    window = [(k / 30, e) for k, e in enumerate(slow)]
    assert preds[0.0] == pytest.approx(predicted_error(window, 0.4))
    assert preds[0.4] == pytest.approx(predicted_error(window, 0.8))


def test_never_at_rest_succeeds_after_the_patience():
    """Never at rest (frame-to-frame swings of +-1.5 mm, as gusts and noise make them): the
    window test holds (mean 0, every frame within 4x the 1 mm tolerance) but the line through the
    window always says the camera would stop 1.5 mm off; success comes success/coast_patience_s
    (sim) after the window test first held instead of a timeout."""
    servo, params = _servo_with(**{"success/coast_s": 0.4, "success/coast_patience_s": 1.0,
                                   "success/depth_exponent": 0.0, "success_frames": 10})
    task = validate_goal(goal(), params, CAM)
    servo.start(task)
    oks, preds = [], []
    for k in range(120):
        e = (0.0, 0.0, 1.5e-3 if k % 2 == 0 else -1.5e-3, 0.0)
        ok, _, pred = servo._converged(k / 30, e, task)
        oks.append(ok)
        preds.append(pred)
    assert min(preds[9:]) > params["tol/error/translation"]
    assert oks.index(True) == 9 + 30, oks.index(True)  # 1 s after the first full window


def test_at_rest_success_stays_where_it_stopped():
    """A kinematic plant with the sim's velocity lag (tau 0.3 s) coasts on the zero commands after
    the result: with the predicted-stop test (coast_s 0.4 s) it ends within 1 mm of where it was
    at the result; with the error test alone (coast_s 0) it was crossing and went 3.5 mm on."""
    coast = {}
    for coast_s in (0.0, 0.4):
        servo, plant = start(tau=0.3)
        servo.params.update({"success/coast_s": coast_s})
        outs = fly(servo, plant, 30 * 40)
        assert outs[-1].outcome is not None and outs[-1].outcome.status == "SUCCEEDED"
        at_result = (plant.x, plant.y, plant.z)
        for _ in range(60):  # 2 s of zero commands
            plant.advance((0.0, 0.0, 0.0), 0.0, 1 / 30)
        coast[coast_s] = math.dist(at_result, (plant.x, plant.y, plant.z))
    assert coast[0.4] < 1e-3 and coast[0.0] > 2e-3, coast


def test_hold_goal_succeeds_then_keeps_servoing():
    """Goal.hold: SUCCEEDED is reported once, the servo stays on in phase HOLD, brings the robot
    back after a push (wind) and no goal timeout ends it; stop() (cancel) ends it."""
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)), hold=True, timeout_s=30.0)
    servo, plant = start(g=g)
    outs = fly(servo, plant, 30 * 30)
    assert outs[-1].outcome is not None and outs[-1].outcome.status == "SUCCEEDED"
    assert outs[-1].phase == "HOLD" and servo.active
    plant.x += 0.03  # a 3 cm push
    later = []
    for _ in range(30 * 40):  # past the goal's 30 s timeout
        out = servo.step(plant.detections(), plant.imu())
        later.append(out)
        tw = out.twist
        plant.advance((tw.linear.x, tw.linear.y, tw.linear.z), tw.angular.z, 1 / 30)
    assert all(o.outcome is None and o.phase == "HOLD" for o in later)
    assert max(abs(o.twist.linear.x) + abs(o.twist.linear.y) for o in later[:30]) > 0.01  # it acted
    assert abs(plant.x) < 0.003 and abs(plant.y) < 0.003 and later[-1].error_norm < 1e-3
    servo.stop()
    assert servo.step(plant.detections(), plant.imu()).phase == "IDLE"


def test_thesis_success_is_instantaneous():
    servo, params = _servo_with(**{"success_frames": 1})
    task = validate_goal(goal(), params, CAM)
    servo.start(task)
    tol = params["tol/error/translation"]
    assert servo._converged(0.0, (0.0, 0.0, tol / 2, 0.0), task)[0]
    assert Params.load(profile="thesis", environ={})["success_frames"] == 1


def test_bad_inputs_are_survived():
    from schemas import Header, Imu, Point2, Quaternion, TagDetection, TagDetections

    servo, plant = start()

    def tags(corners):
        return TagDetections(
            header=Header(stamp=plant.t, seq=plant.seq),
            detections=[
                TagDetection(id=0, corners=[Point2(u=u, v=v) for u, v in corners], center=Point2(u=0, v=0))
            ],
        )

    imu = plant.imu()
    bad_imu = Imu(
        header=imu.header, orientation=Quaternion(x=0, y=0, z=0, w=0), angular_velocity=imu.angular_velocity
    )
    for corners in (
        [(1.0, 1.0)] * 4,
        [(1e300, 1e300), (-1e300, 1e300), (1e300, -1e300), (0, 0)],
        [(0, 0), (1, 0), (2, 0), (3, 0)],
    ):
        out = servo.step(tags(corners), bad_imu)
        assert out.phase in ("ACQUIRING", "HOLDING") and out.twist.linear.x == 0.0
    out = servo.step(plant.detections(), bad_imu)  # an IMU that is no rotation: no compensation
    assert out.phase == "SERVOING" and math.isfinite(out.twist.linear.x)
