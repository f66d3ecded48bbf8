"""Feedback's generic features (issue 15): named maps in the set's order, units, the old
``Features`` layout still decoding (old recordings), rows that must match."""

from __future__ import annotations

import msgpack
import pytest

from schemas import DecodeError, Features, Feedback, Header, Twist, decode, encode

H = Header(stamp=1.0, seq=3)


def test_old_layout_payload_decodes_with_the_moment_rows():
    """A recording made before the wire became generic: error/s/s_star as Features maps, no
    feature_set, feature_units, error_rotation."""
    old = {"goal_id": "g", "stamp": 1.0, "seq": 3, "phase": "SERVOING", "tag_visible": True,
           "error": {"xn": 0.1, "yn": -0.2, "an": 0.3, "theta": -0.4}, "error_norm": 0.37,
           "s": {"xn": 0.1, "yn": -0.2, "an": 1.3, "theta": -0.4},
           "s_star": {"xn": 0.0, "yn": 0.0, "an": 1.0, "theta": 0.0},
           "command": Twist(header=H).model_dump(mode="json"), "s_star_corners": []}
    fb = decode(msgpack.packb(old), Feedback)
    assert fb.feature_set == "moments" and fb.feature_names == ["xn", "yn", "an", "theta"]
    assert fb.feature_rows()[2] == ("an", "m", 1.3, 1.0, 0.3)
    assert fb.feature_rows()[3][1] == "rad" and fb.error_rotation == pytest.approx(0.4)


def test_python_callers_may_still_pass_features():
    fb = Feedback(goal_id="g", stamp=1.0, phase="SERVOING", tag_visible=True, error=Features(theta=0.2),
                  error_norm=0.0, s=Features(), s_star=Features(), command=Twist(header=H))
    assert [r[0] for r in fb.feature_rows()] == ["xn", "yn", "an", "theta"] and fb.error_rotation == 0.2


def test_points_feedback_round_trips_with_its_names_and_units():
    names = [f"{a}_{c}" for c in ("tl", "tr", "br", "bl") for a in "xy"]
    e = {n: 0.01 * i for i, n in enumerate(names)}
    fb = Feedback(goal_id="g", stamp=1.0, phase="SERVOING", tag_visible=True, feature_set="points",
                  error=e, error_norm=0.05, error_rotation=0.1, s=e, s_star={n: 0.0 for n in names},
                  feature_units={n: "1" for n in names}, command=Twist(header=H))
    back = decode(encode(fb), Feedback)
    assert back == fb and back.feature_names == names
    assert back.feature_rows()[7] == ("y_bl", "1", 0.07, 0.0, 0.07)


def test_rows_must_match():
    with pytest.raises(DecodeError, match="s_star: features"):
        bad = {"goal_id": "g", "stamp": 1.0, "phase": "SERVOING", "tag_visible": True,
               "error": {"a": 1.0}, "error_norm": 0.0, "s": {"a": 1.0}, "s_star": {"b": 0.0},
               "feature_units": {"a": "m"}, "command": Twist(header=H).model_dump(mode="json")}
        decode(msgpack.packb(bad), Feedback)
