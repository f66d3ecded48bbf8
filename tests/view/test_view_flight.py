"""The web console in a real headless Chromium against a real lockstep stack.

Camera picture live and changing, a click selects tag 0, Servo flies to SUCCEEDED (checked on the
sim's ground truth), Cancel mid-flight, bad input sends nothing, REJECTED shows the reason, two
pages see one flight and closing one changes nothing.
"""

from __future__ import annotations

import math
import time
import uuid
from collections.abc import Iterator

import pytest

from schemas import (
    Pose,
    ResetRequest,
    ResetResponse,
    Result,
    ServoStatus,
    State,
    StatusRequest,
    TagDetections,
    Vector3,
    WorldInfo,
    WorldRequest,
)
from services.common.bus import Node
from services.common.frames import desired_camera_pose_world
from services.common.operator import yaw_quaternion
from services.task_cli.metrics import camera_error
from services.task_cli.stack import Stack, StackConfig

FLIGHT_TIMEOUT_MS = 150_000


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    cfg = StackConfig(mode="lockstep", robot=f"v{uuid.uuid4().hex[:8]}", log_level="WARNING",
                      log_dir=tmp_path_factory.mktemp("stack"))
    with Stack(cfg) as s:
        yield s


@pytest.fixture(scope="module")
def view(stack: Stack, tmp_path_factory: pytest.TempPathFactory, view_launcher) -> Iterator:  # noqa: ANN001
    from ibvs_testing import stop_proc

    v = view_launcher(stack.endpoint, stack.config.robot, tmp_path_factory.mktemp("view") / "view.log")
    try:
        yield v
    finally:
        stop_proc(v.proc)


@pytest.fixture(scope="module")
def bus(stack: Stack) -> Iterator[Node]:
    with Node("test", stack.settings, liveliness=False, handle_signals=False, wait_s=10) as n:
        yield n


@pytest.fixture
def page(browser, view):  # noqa: ANN001, ANN201 - playwright types
    p = browser.new_page()
    p.goto(view.url)
    yield p
    p.close()


def _expect():  # noqa: ANN202
    from playwright.sync_api import expect as pw_expect

    return pw_expect


def reset(bus: Node, x: float, y: float, z: float, yaw_deg: float) -> None:
    r = bus.call(bus.keys.sim_reset, ResetRequest(x=x, y=y, z=z, yaw=math.radians(yaw_deg)), ResetResponse,
                 timeout=15)
    assert r.ok, r.message


def latest_tags(bus: Node, tag_id: int, timeout: float = 20.0) -> TagDetections:
    """A detections message with ``tag_id`` in it, taken at least one frame after the call."""
    sub = bus.subscriber(bus.keys.tags, TagDetections, latest_only=True)
    try:
        deadline = time.monotonic() + timeout
        skipped = 0
        while time.monotonic() < deadline:
            msg = sub.recv(timeout=1.0)
            if msg is None:
                continue
            skipped += 1
            if skipped >= 3 and any(d.id == tag_id for d in msg.detections):
                return msg
        raise AssertionError(f"tag {tag_id} not detected within {timeout} s")
    finally:
        sub.undeclare()


def click_pixel(page, u: float, v: float, width: int, height: int) -> None:  # noqa: ANN001
    """Click image pixel (u, v) (OpenCV pixel-centre convention) by plain scaling of the box."""
    box = page.get_by_test_id("camera").bounding_box()
    page.mouse.click(box["x"] + (u + 0.5) * box["width"] / width,
                     box["y"] + (v + 0.5) * box["height"] / height)


def click_tag(page, bus: Node, tag_id: int) -> None:  # noqa: ANN001
    msg = latest_tags(bus, tag_id)
    det = next(d for d in msg.detections if d.id == tag_id)
    # the page must know the same detections before the click is judged
    page.wait_for_function("(window.ibvsView.tags || {detections: []}).detections"
                           f".some(d => d.id === {tag_id})")
    click_pixel(page, det.center.u, det.center.v, msg.image_width, msg.image_height)


def servo_status(bus: Node) -> ServoStatus:
    return bus.call(bus.keys.servo_status, StatusRequest(), ServoStatus, timeout=5)


def wait_idle(bus: Node, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while servo_status(bus).active:
        assert time.monotonic() < deadline, "a goal is still active"
        time.sleep(0.2)


def ground_truth_error(bus: Node, tag_id: int, goal_pose: Pose) -> tuple[float, float]:
    world = bus.call(bus.keys.sim_world, WorldRequest(), WorldInfo, timeout=5)
    tag = next(t for t in world.tags if t.id == tag_id)
    sub = bus.subscriber(bus.keys.state, State, latest_only=True)
    try:
        st = sub.recv(timeout=5.0)
        assert st is not None, "no state from the sim"
    finally:
        sub.undeclare()
    err = camera_error(st, desired_camera_pose_world(tag, goal_pose))
    return err.position_m, abs(err.yaw_deg)


def test_page_is_the_picture_live_and_changes(page, bus: Node) -> None:  # noqa: ANN001
    expect = _expect()
    reset(bus, 0.0, 0.0, 1.2, 0.0)
    expect(page.get_by_test_id("stack")).to_have_text("stack up")
    page.wait_for_function("window.ibvsView.frames >= 3")
    # the element's box is the picture: intrinsic size = the frame, uniform scale, no letterbox
    size = page.evaluate("(() => { const c = document.querySelector('[data-testid=camera]');"
                         " return [c.width, c.height]; })()")
    assert size == [640, 480]
    box = page.get_by_test_id("camera").bounding_box()
    assert abs(box["width"] / box["height"] - 640 / 480) < 0.01, box
    before = page.evaluate("document.querySelector('[data-testid=camera]').toDataURL()")
    seq0 = page.evaluate("window.ibvsView.lastSeq")
    # move the robot from the page's own Reset form: the picture and the ground truth follow
    page.get_by_label("x world (m)").fill("0.3")
    page.get_by_label("yaw world (deg)").fill("25")
    page.get_by_role("button", name="Reset").click()
    expect(page.get_by_test_id("reset-message")).to_contain_text("reset: episode")
    expect(page.get_by_test_id("truth")).to_contain_text("x 0.300 m")
    page.wait_for_function(f"window.ibvsView.lastSeq > {seq0} + 3")
    after = page.evaluate("document.querySelector('[data-testid=camera]').toDataURL()")
    assert after != before
    # a bad reset is refused with the reason
    page.get_by_label("z world (m)").fill("high")
    page.get_by_role("button", name="Reset").click()
    expect(page.get_by_test_id("reset-message")).to_contain_text("not a number")


def test_click_selects_and_servo_succeeds_on_ground_truth(page, bus: Node, browser, view) -> None:  # noqa: ANN001
    expect = _expect()
    wait_idle(bus)
    reset(bus, 0.25, -0.15, 1.4, 15.0)
    other = browser.new_page()  # a second tab watches the same flight
    other.goto(view.url)
    try:
        click_pixel(page, 20, 20, 640, 480)  # ground, no tag
        expect(page.get_by_test_id("selected-tag")).to_have_text("none")
        click_tag(page, bus, 0)
        expect(page.get_by_test_id("selected-tag")).to_have_text("tag 0")
        page.get_by_label("depth (m)").fill("1.0")
        page.get_by_role("button", name="Servo").click()
        expect(page.get_by_test_id("message")).to_contain_text("goal sent: tag 0")
        status = page.get_by_test_id("status")
        expect(status).to_contain_text("tag 0", timeout=30_000)
        # while it runs: per-axis errors on both pages, the desired outline, chart points
        expect(other.get_by_test_id("status")).to_contain_text("xn ", timeout=30_000)
        page.wait_for_function("window.ibvsView.points.length > 5 && "
                               "(window.ibvsView.servo.s_star_corners || []).length === 4")
        expect(status).to_contain_text("SUCCEEDED", timeout=FLIGHT_TIMEOUT_MS)
        expect(status).to_contain_text("duration")
        expect(other.get_by_test_id("status")).to_contain_text("SUCCEEDED")
    finally:
        other.close()
    goal_pose = Pose(position=Vector3(z=1.0), orientation=yaw_quaternion(0.0))
    pos_m, yaw_deg = ground_truth_error(bus, 0, goal_pose)
    assert pos_m < 0.02 and yaw_deg < 1.0, (pos_m, yaw_deg)
    assert servo_status(bus).last_result.status == "SUCCEEDED"


def test_closing_a_tab_mid_flight_changes_nothing(page, bus: Node, browser, view) -> None:  # noqa: ANN001
    expect = _expect()
    wait_idle(bus)
    reset(bus, -0.2, 0.2, 1.6, -20.0)
    other = browser.new_page()
    other.goto(view.url)
    click_tag(other, bus, 0)
    expect(other.get_by_test_id("selected-tag")).to_have_text("tag 0")
    other.get_by_label("yaw (deg)").fill("10")
    other.get_by_role("button", name="Servo").click()
    expect(other.get_by_test_id("status")).to_contain_text("SERVOING", timeout=30_000)
    other.close()  # the tab that sent the goal goes away mid-flight
    expect(page.get_by_test_id("status")).to_contain_text("SUCCEEDED", timeout=FLIGHT_TIMEOUT_MS)
    goal_pose = Pose(position=Vector3(z=1.0), orientation=yaw_quaternion(math.radians(10.0)))
    pos_m, yaw_deg = ground_truth_error(bus, 0, goal_pose)
    assert pos_m < 0.02 and yaw_deg < 1.0, (pos_m, yaw_deg)


def test_cancel_mid_flight(page, bus: Node) -> None:  # noqa: ANN001
    expect = _expect()
    wait_idle(bus)
    reset(bus, -0.5, 0.3, 2.2, 40.0)
    click_tag(page, bus, 0)
    page.get_by_role("button", name="Servo").click()
    status = page.get_by_test_id("status")
    expect(status).to_contain_text("SERVOING", timeout=30_000)
    page.get_by_role("button", name="Cancel").click()
    expect(page.get_by_test_id("message")).to_contain_text("canceled goal")
    expect(status).to_contain_text("CANCELED")
    assert servo_status(bus).last_result.status == "CANCELED"


def test_bad_input_sends_nothing(page, bus: Node, view) -> None:  # noqa: ANN001
    expect = _expect()
    wait_idle(bus)
    last = servo_status(bus).last_result
    sent = view.stats()["goals_sent"]
    results = bus.subscriber(bus.keys.servo_result, Result)
    try:
        msg = page.get_by_test_id("message")
        servo = page.get_by_role("button", name="Servo")
        servo.click()  # nothing selected yet on this page
        expect(msg).to_contain_text("no tag selected")
        reset(bus, 0.0, 0.0, 1.2, 0.0)
        click_tag(page, bus, 0)
        page.get_by_label("depth (m)").fill("0.05")
        servo.click()
        expect(msg).to_contain_text("outside the controller's range")
        page.get_by_label("depth (m)").fill("one")
        servo.click()
        expect(msg).to_contain_text("depth (m): 'one' is not a number")
        page.get_by_label("depth (m)").fill("1.0")
        page.get_by_label("x (m)").fill("")
        servo.click()
        expect(msg).to_contain_text("x (m): a number is required")
        time.sleep(0.5)
        assert results.drain() == []
    finally:
        results.undeclare()
    assert view.stats()["goals_sent"] == sent
    assert servo_status(bus).last_result == last


def test_rejected_goal_shows_the_controllers_reason(page, bus: Node) -> None:  # noqa: ANN001
    expect = _expect()
    wait_idle(bus)
    reset(bus, 0.0, 0.0, 1.2, 0.0)
    click_tag(page, bus, 0)
    page.get_by_label("x (m)").fill("5")  # the tag would be far outside the picture at the goal
    page.get_by_role("button", name="Servo").click()
    status = page.get_by_test_id("status")
    expect(status).to_contain_text("REJECTED: ")
    last = servo_status(bus).last_result
    assert last.status == "REJECTED" and last.message  # the controller's own words, shown as such
    expect(status).to_have_text(f"REJECTED: {last.message}")


def test_assets_are_served_by_the_package(view) -> None:
    import re
    import urllib.request

    for asset in ("", "static/view.js", "static/view.css"):
        with urllib.request.urlopen(view.url + asset, timeout=5) as r:
            assert r.status == 200
            assert not re.search(r"https?://", r.read().decode())  # no CDN: machines here are offline
