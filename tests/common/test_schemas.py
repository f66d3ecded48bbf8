"""Schema round trips and every class of malformed input."""

from __future__ import annotations

import json
import math

import msgpack
import pytest

import schemas
from schemas import (
    ALL_MESSAGES,
    CameraInfo,
    DecodeError,
    Features,
    Feedback,
    Goal,
    GoalAccepted,
    GoalReply,
    Header,
    Image,
    Imu,
    Point2,
    Pose,
    Quaternion,
    Result,
    State,
    TagDetection,
    TagDetections,
    Twist,
    Vector3,
    decode,
    encode,
)

H = Header(stamp=1.5, seq=7, frame_id="camera_optical")


def tag(i: int = 0) -> TagDetection:
    c = [Point2(u=10.0 * k, v=5.0 * k) for k in range(4)]
    return TagDetection(id=i, corners=c, center=Point2(u=1.0, v=2.0), decision_margin=50.0)


SAMPLES = [
    H,
    Image(header=H, width=4, height=3, data=bytes(range(12))),
    CameraInfo(header=H, width=640, height=480, fx=268.5, fy=268.5, cx=319.5, cy=239.5,
               mount=Pose(position=Vector3(z=-0.035), orientation=Quaternion(x=1.0, w=0.0))),
    Imu(header=H, orientation=Quaternion(), angular_velocity=Vector3(x=0.1)),
    State(header=H, body=Pose(), linear_velocity=Vector3(), angular_velocity=Vector3(), camera=Pose()),
    TagDetections(header=H, detections=[tag(0), tag(18)], processing_time_ms=3.2),
    Twist(header=H, linear=Vector3(x=0.1), angular=Vector3(z=-0.2)),
    Goal(tag_id=18, pose=Pose(position=Vector3(z=1.0))),
    Result(goal_id="abc", status="SUCCEEDED", final_error=1e-3, duration_s=9.0, iterations=270),
    GoalReply(type="accepted", accepted=GoalAccepted(goal_id="abc")),
    Feedback(goal_id="abc", stamp=1.0, phase="SERVOING", tag_visible=True, error=Features(an=0.1),
             error_norm=0.1, s=Features(), s_star=Features(), command=Twist(header=H)),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip(msg):
    assert decode(encode(msg), type(msg)) == msg


def test_every_model_round_trips_its_defaults_where_possible():
    for model in ALL_MESSAGES:
        try:
            m = model()
        except Exception:
            continue  # has required fields: covered by SAMPLES
        assert decode(encode(m), model) == m


def bad(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def good_twist() -> dict:
    return Twist(header=H).model_dump()


def expect(data: bytes, model, field: str) -> DecodeError:
    with pytest.raises(DecodeError) as ei:
        decode(data, model)
    assert field in str(ei.value), str(ei.value)
    assert model.__name__ in str(ei.value)
    return ei.value


def test_not_msgpack():
    expect(b"\xc1\xc1garbage", Twist, "not msgpack")
    expect(b"", Twist, "not msgpack")


def test_not_a_map():
    expect(bad([1, 2, 3]), Twist, "expected a map")


def test_wrong_type_names_field():
    d = good_twist()
    d["header"]["seq"] = "7"
    e = expect(bad(d), Twist, "header.seq")
    assert e.fields == ("header.seq",)


def test_missing_field_names_field():
    d = good_twist()
    del d["header"]
    expect(bad(d), Twist, "header")


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_rejected(value):
    d = good_twist()
    d["linear"]["x"] = value
    expect(bad(d), Twist, "linear.x")


def test_image_length_mismatch():
    d = Image(header=H, width=4, height=3, data=bytes(12)).model_dump()
    d["data"] = bytes(11)
    expect(bad(d), Image, "does not match width*height")


def test_image_wrong_encoding():
    d = Image(header=H, width=4, height=3, data=bytes(12)).model_dump()
    d["encoding"] = "rgb8"
    expect(bad(d), Image, "encoding")


def test_three_corners_rejected():
    d = tag().model_dump()
    d["corners"] = d["corners"][:3]
    expect(bad(d), TagDetection, "corners")


def test_unknown_field_rejected():
    d = good_twist()
    d["extra"] = 1
    expect(bad(d), Twist, "extra")


def test_negative_seq_rejected():
    d = good_twist()
    d["header"]["seq"] = -1
    expect(bad(d), Twist, "header.seq")


def test_goal_reply_needs_its_body():
    with pytest.raises(DecodeError, match="accepted"):
        decode(bad({"type": "accepted"}), GoalReply)


def test_bool_is_not_a_number():
    d = good_twist()
    d["linear"]["x"] = True
    expect(bad(d), Twist, "linear.x")


def test_every_field_has_units_or_frames_documented():
    # the top-level sensor and command messages document each field
    for model in (CameraInfo, Imu, State, Twist, TagDetections, Goal, Feedback, Result):
        for name, f in model.model_fields.items():
            if name == "header":
                continue
            assert f.description, f"{model.__name__}.{name} has no description"


def test_schemas_command_writes_json_schema(tmp_path):
    from click.testing import CliRunner

    from services.task_cli.cli import main

    r = CliRunner().invoke(main, ["schemas", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    files = sorted(p.name for p in tmp_path.glob("*.schema.json"))
    from schemas.tools import TOOL_REPORTS

    assert "Twist.schema.json" in files and len(files) == len(ALL_MESSAGES) + len(TOOL_REPORTS)
    import jsonschema

    schema = json.loads((tmp_path / "Goal.schema.json").read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    jsonschema.validate(json.loads(Goal(tag_id=1, pose=Pose()).model_dump_json()), schema)


def test_public_names():
    for m in ALL_MESSAGES:
        assert getattr(schemas, m.__name__) is m
