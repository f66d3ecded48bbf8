"""The view's pure parts: form checking and the page messages (no zenoh, no browser)."""

from __future__ import annotations

import math

import pytest

from schemas import Features, Feedback, Header, Point2, State, TagDetection, TagDetections, Twist, Vector3
from schemas.messages import Pose, Quaternion
from services.view import page
from services.view.form import FormError, depth_range, goal_from_form, reset_from_form

FORM = {"tag_id": 0, "depth": "1.0", "x": "0", "y": "0", "yaw": "0"}


def test_defaults_make_the_cli_goal() -> None:
    g = goal_from_form(FORM, (0.3, 10.0))
    assert g.tag_id == 0 and g.tag_family == "36h11"
    assert g.pose.position.as_list() == [0.0, 0.0, 1.0]
    assert g.pose.orientation.as_list() == [0.0, 0.0, 0.0, 1.0]


def test_yaw_is_degrees_about_the_optical_axis() -> None:
    g = goal_from_form({**FORM, "yaw": "90", "x": " 0.1 ", "y": -0.2}, None)
    q = g.pose.orientation
    assert q.z == pytest.approx(math.sin(math.pi / 4)) and q.w == pytest.approx(math.cos(math.pi / 4))
    assert (g.pose.position.x, g.pose.position.y) == (0.1, -0.2)


@pytest.mark.parametrize(("change", "message"), [
    ({"tag_id": None}, "no tag selected"),
    ({"tag_id": -1}, "tag id -1"),
    ({"tag_id": "0"}, "tag id '0'"),
    ({"depth": "abc"}, "depth (m): 'abc' is not a number"),
    ({"depth": ""}, "depth (m): a number is required"),
    ({"depth": "nan"}, "depth (m): 'nan' is not a finite number"),
    ({"x": "1e999"}, "x (m): '1e999' is not a finite number"),
    ({"yaw": True}, "yaw (deg): a number is required"),
    ({"depth": "0.1"}, "depth (m): 0.1 is outside the controller's range [0.3, 10] m"),
    ({"depth": "12"}, "outside the controller's range"),
])
def test_bad_goal_input_is_one_message(change: dict, message: str) -> None:
    with pytest.raises(FormError, match=message.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        goal_from_form({**FORM, **change}, (0.3, 10.0))


def test_depth_range_from_the_controllers_params() -> None:
    assert depth_range({"min_depth": 0.3, "max_depth": 10.0, "v_max": 0.2}) == (0.3, 10.0)
    assert depth_range({"v_max": 0.2}) is None
    assert depth_range({"min_depth": True, "max_depth": 1.0}) is None


def test_reset_form() -> None:
    r = reset_from_form({"x": "0.5", "y": "-1", "z": "2", "yaw": "180"})
    assert (r.x, r.y, r.z) == (0.5, -1.0, 2.0) and r.yaw == pytest.approx(math.pi)
    with pytest.raises(FormError, match="z world"):
        reset_from_form({"x": "0", "y": "0", "z": "up", "yaw": "0"})


def test_frame_packet_round_trip() -> None:
    pkt = page.frame_packet(7, 1.5, 640, 480, b"\xff\xd8jpeg")
    head, jpeg = page.parse_frame_packet(pkt)
    assert head == {"seq": 7, "stamp": 1.5, "width": 640, "height": 480} and jpeg == b"\xff\xd8jpeg"


def test_feedback_point_reads_features_by_name() -> None:
    fb = Feedback(goal_id="g1", stamp=2.0, phase="SERVOING", tag_visible=True,
                  error=Features(xn=0.1, yn=-0.2, an=0.3, theta=0.4), error_norm=0.37,
                  s=Features(), s_star=Features(),
                  command=Twist(header=Header(stamp=2.0, seq=3), linear=Vector3(x=0.1, y=0.2, z=0.3),
                                angular=Vector3(z=0.05)),
                  s_star_corners=[Point2(u=1, v=2), Point2(u=3, v=2), Point2(u=3, v=4), Point2(u=1, v=4)])
    pt = page.feedback_point(fb)
    assert dict(zip(pt["names"], pt["e"], strict=True)) == {r[0]: r[4] for r in fb.feature_rows()}
    assert pt["units"] == [r[1] for r in fb.feature_rows()]
    assert pt["v"] == {"vx": 0.1, "vy": 0.2, "vz": 0.3, "wz": 0.05}
    assert pt["s_star_corners"] == [[1, 2], [3, 2], [3, 4], [1, 4]]
    running = page.running_slot(fb, 0)
    assert running["state"] == "running" and running["tag_id"] == 0 and "kind" not in running


def test_tags_and_state_slots() -> None:
    det = TagDetection(id=3, corners=[Point2(u=0, v=0), Point2(u=1, v=0), Point2(u=1, v=1), Point2(u=0, v=1)],
                       center=Point2(u=0.5, v=0.5))
    slot = page.tags_slot(TagDetections(header=Header(stamp=1.0, seq=9), detections=[det], image_width=640,
                                        image_height=480))
    assert slot["detections"][0]["id"] == 3 and slot["detections"][0]["corners"][2] == [1, 1]
    yaw = math.radians(30)
    st = State(header=Header(stamp=1.0, seq=1),
               body=Pose(position=Vector3(x=1, y=2, z=3),
                         orientation=Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2))),
               linear_velocity=Vector3(), angular_velocity=Vector3(), camera=Pose())
    s = page.state_slot(st)
    assert (s["x"], s["y"], s["z"]) == (1, 2, 3) and s["yaw_deg"] == pytest.approx(30.0)


class _Socket:
    """What the page sender uses of aiohttp's WebSocketResponse; ``fail``: what each send raises."""

    def __init__(self, fail: BaseException) -> None:
        self.fail, self.closed, self.codes = fail, False, []

    async def send_str(self, _text: str) -> None:
        raise self.fail

    async def send_bytes(self, _data: bytes) -> None:
        raise self.fail

    async def close(self, code: int, message: bytes) -> None:
        self.codes.append(code)
        self.closed = True


@pytest.mark.parametrize(("fail", "codes"), [(TypeError("not JSON serializable"), [1011]),
                                             (ConnectionResetError("Cannot write to closing transport"), [])])
def test_a_page_whose_send_fails_is_closed_not_left_unfed(fail: BaseException, codes: list[int],
                                                          caplog: pytest.LogCaptureFixture) -> None:
    """A send that fails for any reason but the socket's own closes the page's socket (1011: the
    page says it lost the server and reconnects), logged; a socket that closed under the send is
    left to its handler. Either way the sender ends: no page stays connected and never hears."""
    import asyncio

    from services.view.server import Hub, PageClient

    async def run() -> _Socket:
        hub = Hub(asyncio.get_running_loop())
        ws = _Socket(fail)
        c = PageClient(ws)  # type: ignore[arg-type]
        hub.add(c)
        hub.slot("servo", {"state": "idle"})
        await asyncio.wait_for(hub.sender(c), 5.0)
        return ws

    ws = asyncio.run(run())
    assert ws.codes == codes
    assert ("sending to a page failed" in caplog.text) == bool(codes)
