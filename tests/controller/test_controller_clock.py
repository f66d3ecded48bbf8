"""Sim-time spans are exact whole camera periods, whatever the episode's clock offset."""

from __future__ import annotations

from services.controller.camera import ControllerCamera
from services.controller.params import Params
from services.controller.plant import camera_info
from services.controller.servo import Servo


def test_span_is_the_same_in_every_episode():
    servo = Servo(Params.load(profile="default"), ControllerCamera.from_info(camera_info()))
    period = 1.0 / 30.0
    spans = set()
    for t0 in (0.1, 3.3666666666666667, 1234.5, 98765.43333333333):
        a = t0 + 7 * period
        b = t0 + 3 * period
        spans.add(servo.span(a, b))
        assert servo.span(b, b) == 0.0
    assert spans == {4 / 30.0}


def test_span_leaves_off_grid_differences_alone():
    servo = Servo(Params.load(profile="default"), ControllerCamera.from_info(camera_info()))
    assert servo.span(1.0125, 1.0) == 1.0125 - 1.0  # not a whole period: a real camera's jitter
    assert Servo(Params.load(profile="default")).span(2.0, 1.5) == 0.5  # no camera yet
