"""World file loading and validation (no rendering, no bus)."""

from __future__ import annotations

import math

import pytest

from services.sim.world import WorldError, load_world, parse_world


def test_default_world_has_tag_0_at_origin_and_tag_18_about_1m_away():
    w = load_world()
    t0, t18 = w.tag(0), w.tag(18)
    assert (t0.x, t0.y, t0.yaw) == (0.0, 0.0, 0.0)
    assert 0.8 <= math.hypot(t18.x, t18.y) <= 1.2
    assert t0.size == pytest.approx(0.20) and t0.face_size == pytest.approx(0.25)
    info = w.info()
    assert [t.id for t in info.tags] == [0, 18]
    assert info.tags[0].family == "36h11"


def test_corners_of_a_yaw0_tag_have_the_top_toward_plus_x():
    t = parse_world({"tags": [{"id": 3, "x": 1.0, "y": 2.0}]}).tag(3)
    tl, tr, br, bl = t.corners_world()
    assert tl[0] > bl[0] and tr[0] > br[0]  # top edge toward +x
    assert tl[1] > tr[1]  # left of the print toward +y (seen from above, image-up = +x)
    assert tl[:2] == pytest.approx((1.1, 2.1))


@pytest.mark.parametrize("doc, field", [
    ({"tags": [{"id": -1, "x": 0, "y": 0}]}, "tags.0.id"),
    ({"tags": [{"id": 1, "x": "a", "y": 0}]}, "tags.0.x"),
    ({"tags": [{"id": 1, "x": 0}]}, "tags.0.y"),
    ({"tags": [{"id": 1, "x": 0, "y": 0, "size": 0}]}, "tags.0.size"),
    ({"tags": [{"id": 1, "x": 0, "y": 0, "family": "16h5"}]}, "family"),
    ({"tags": [{"id": 1, "x": 0, "y": 0, "colour": 3}]}, "tags.0.colour"),
    ({"tags": [{"id": 1, "x": 0, "y": 0}, {"id": 1, "x": 1, "y": 0}]}, "duplicate"),
    ({"light": {"ambient": 2}}, "light.ambient"),
    ({"ground": {"rgb": [0, 0, 7]}}, "rgb"),
    ({"tags": [{"id": 1, "x": float("nan"), "y": 0}]}, "tags.0.x"),
])
def test_invalid_world_names_the_field(doc, field):
    with pytest.raises(WorldError) as ei:
        parse_world(doc, "w.yaml")
    assert field in str(ei.value) and "w.yaml" in str(ei.value)


def test_world_file_errors(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("tags: [ {id: 0, x: 0, y: 0, yaw_deg: oops} ]\n")
    with pytest.raises(WorldError, match="tags.0.yaw_deg"):
        load_world(p)
    p.write_text("tags: [unclosed\n")
    with pytest.raises(WorldError, match="not YAML"):
        load_world(p)
    with pytest.raises(WorldError, match="cannot read"):
        load_world(tmp_path / "missing.yaml")
    p.write_text("- just a list\n")
    with pytest.raises(WorldError, match="mapping"):
        load_world(p)
