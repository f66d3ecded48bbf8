"""The pure parts of the introspection commands (issue 13), without zenoh: the human rendering
(units from the schema), the wire-model JSON, the hz statistics, params' NAME=VALUE parsing and
where tags --snapshot puts an id."""

from __future__ import annotations

import json
import statistics

import jsonschema
import numpy as np
import pytest

from schemas import Header, Image, Keys, Point2, State, TagDetection, TagDetections
from services.common.cli_errors import CliError
from services.task_cli.cmd_hz import rate_report
from services.task_cli.cmd_params import parse_assignments
from services.task_cli.introspect import human, raw_stamp, resolve_key, to_json


def _state() -> State:
    return State.model_validate({
        "header": {"stamp": 1.25, "seq": 3, "frame_id": "world"},
        "body": {"position": {"x": 0.5, "y": 0, "z": 1}, "orientation": {"w": 1.0}},
        "linear_velocity": {"x": 0.1}, "angular_velocity": {}, "camera": {}})


def test_human_gives_every_number_its_unit_from_the_schema():
    text = human(_state())
    assert "stamp: 1.25  # time of the data, seconds, robot clock (RobotInfo.clock)" in text
    assert "linear_velocity: {x: 0.1, y: 0, z: 0}  # body velocity in the world frame, m/s" in text
    assert "  position: {x: 0.5, y: 0, z: 1}  # m, in the parent frame" in text


def test_image_is_one_line_and_json_is_the_wire_model():
    img = Image(header=Header(stamp=2.0, seq=7), width=4, height=2, data=bytes(range(8)))
    line = human(img)
    assert "\n" not in line and "4x2 px mono8, 8 bytes" in line and "\\x" not in line
    obj = json.loads(to_json(img))
    jsonschema.validate(obj, Image.model_json_schema())
    assert Image.model_validate({**obj, "data": bytes(range(8))}) == img
    st = _state()
    assert State.model_validate_json(to_json(st)) == st


def test_keys_resolve_relative_and_absolute():
    k = Keys("uav")
    assert resolve_key(k, "tags").key == "ibvs/uav/tags" and resolve_key(k, "tags").model is TagDetections
    assert resolve_key(k, "ibvs/uav/camera/info").rel == "camera/info"
    assert resolve_key(k, "sim/world").request is not None  # read by a query
    assert resolve_key(k, "diag/sim").request is not None
    assert resolve_key(k, "nope").model is None


def test_raw_stamp_reads_header_or_stamp_without_validation():
    from schemas import encode

    assert raw_stamp(encode(_state())) == 1.25
    assert raw_stamp(b"\xc1 not msgpack") is None


def test_rate_report_statistics():
    t = [0.0, 0.1, 0.3, 0.4]
    rep = rate_report("tags", "TagDetections", t, [0.0, 1 / 30, 2 / 30, 3 / 30], 4, 400, 1, 0.5)
    dt = [0.1, 0.2, 0.1]
    assert rep.mean_s == pytest.approx(statistics.fmean(dt)) and rep.rate_hz == pytest.approx(1 / rep.mean_s)
    assert (rep.min_s, rep.max_s) == pytest.approx((0.1, 0.2))
    assert rep.std_s == pytest.approx(statistics.pstdev(dt))
    assert rep.stamp_rate_hz == pytest.approx(30.0) and rep.bytes_per_s == pytest.approx(800.0)
    empty = rate_report("x", None, [1.0], [], 1, 10, 0, 1.0)
    assert empty.rate_hz is None and empty.std_s is None and empty.count == 1


def test_params_assignments():
    assert parse_assignments(("k/p=0.8", "use_adapt_lambda=false", "cmd_frame=body", "x=[1, 2]")) == {
        "k/p": 0.8, "use_adapt_lambda": False, "cmd_frame": "body", "x": [1, 2]}
    for bad in ("k/p", "=1", "k/p=[1,"):
        with pytest.raises(CliError) as exc:
            parse_assignments((bad,))
        assert exc.value.exit_code == 2


def _det(cx: float, cy: float, half: float, tid: int = 5) -> TagDetection:
    pts = [(cx - half, cy - half), (cx + half, cy - half), (cx + half, cy + half), (cx - half, cy + half)]
    return TagDetection(id=tid, corners=[Point2(u=u, v=v) for u, v in pts], center=Point2(u=cx, v=cy))


@pytest.mark.parametrize("cx,cy", [(320, 240), (320, 20), (10, 470), (630, 5)])
def test_snapshot_id_label_is_outside_the_tag_and_inside_the_image(cx, cy):
    from services.detector.snapshot import draw_snapshot, label_box

    half = 15
    box = label_box((cx - half, cy - half, cx + half, cy + half), (60, 25), (640, 480), 4)
    x0, y0, x1, y1 = box
    assert 0 <= x0 < x1 <= 640 and 0 <= y0 < y1 <= 480
    overlap_y = not (y1 <= cy - half or y0 >= cy + half)
    overlap_x = not (x1 <= cx - half or x0 >= cx + half)
    if cy - half > 40 or cy + half < 440:  # there is room above or below: never over the tag
        assert not (overlap_x and overlap_y), (box, cx, cy)
    img = draw_snapshot(np.full((480, 640), 128, np.uint8), [_det(cx, cy, half)])
    b, g, r = (img[..., i].astype(int) for i in range(3))
    white_label = (b > 240) & (g > 240) & (r > 240)
    assert white_label[y0:y1, x0:x1].sum() > 30  # the id's white strokes on the black box
    assert white_label.sum() == white_label[y0:y1, x0:x1].sum()  # nothing white elsewhere


def test_params_set_names_its_requester_within_the_wire_bound():
    from schemas import ParamsRequest
    from services.common.cli_options import requester_name

    who = requester_name("ibvs params" + "x" * 100)
    assert who.startswith("ibvs params") and len(who) <= 64
    assert ParamsRequest(set={"v_max": 0.2}, requester=requester_name("ibvs params")).requester.startswith(
        "ibvs params@")
