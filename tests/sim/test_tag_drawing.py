"""services.sim.tag_drawing without GL or zenoh: a print drawn where its cells fall on whole pixels
is the print, cell for cell; a face half a pixel off integrates the area it covers."""

from __future__ import annotations

import numpy as np

from services.common.tag_images import official_tag_image
from services.sim.tag_drawing import TagDrawer, TagFace, lit_level

WHITE, BLACK, GROUND = 230, 10, 115


def _draw(uv: np.ndarray, size: tuple[int, int] = (140, 140)) -> np.ndarray:
    drawer = TagDrawer({0: official_tag_image(0)}, white=WHITE, black=BLACK, ground=GROUND)
    out = np.full(size[::-1], GROUND, np.uint8)
    x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 4
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 5
    drawer.draw(out, [TagFace(0, uv, (int(x0), int(y0), int(x1), int(y1)))])
    return out


def _square(left: float, top: float, side: float) -> np.ndarray:
    """TL, TR, BR, BL corners of a face whose pixel edges are at left .. left + side (pixel-centre
    convention: the edge of pixel i is at i - 0.5)."""
    a, b = left - 0.5, left + side - 0.5
    c, d = top - 0.5, top + side - 0.5
    return np.array([[a, c], [b, c], [b, d], [a, d]])


def test_cells_on_whole_pixels_are_the_print() -> None:
    out = _draw(_square(20, 20, 100))  # 10 cells of 10 px each
    want = np.where(np.kron(official_tag_image(0), np.ones((10, 10), np.uint8)) > 0, WHITE, BLACK)
    face = out[20:120, 20:120].astype(int)
    # every pixel at least 2 px inside its cell is the cell's level exactly; the edges are blurred
    # by at most half a pixel (the prefilter), so the cell's outer pixel ring may differ
    inner = np.zeros((10, 10), bool)
    inner[2:8, 2:8] = True
    inner = np.tile(inner, (10, 10))
    assert np.array_equal(face[inner], want[inner])
    assert (out[:16] == GROUND).all() and (out[124:] == GROUND).all()  # around the face: ground
    assert abs(face.mean() - want.mean()) < 0.5  # the light is where the print puts it


def test_a_face_off_the_grid_integrates_the_area() -> None:
    """Shifted by a quarter pixel, the light a column of pixels gets moves by a quarter pixel's
    worth, as a sensor's pixels integrate it (the area-integrating camera's point)."""
    base = _draw(_square(20, 20, 100)).astype(float)
    moved = _draw(_square(20.25, 20, 100)).astype(float)
    # the face's left edge, white margin against ground: a quarter of pixel 20 is now ground
    rows = slice(30, 110)
    assert np.allclose(moved[rows, 20], 0.75 * WHITE + 0.25 * GROUND, atol=2.0)
    assert np.allclose(moved[rows, 19], GROUND, atol=1.0)
    # on the grid the edge's prefilter (at most half a pixel wide) spreads it over pixels 19 and
    # 20, and the two hold one pixel of each
    assert np.allclose(base[rows, 19] + base[rows, 20], GROUND + WHITE, atol=2.0)
    assert (base[rows, 19] < GROUND + 0.1 * (WHITE - GROUND)).all()
    # the total light over the window is the same (the face moved, not grew)
    assert abs(moved.sum() - base.sum()) < 0.002 * base.sum()


def test_lit_level_is_gls_fixed_lighting() -> None:
    assert lit_level(1.0, 0.4, 0.6) == 255 and lit_level(0.45, 0.4, 0.6) == 115
    assert lit_level(1.0, 0.3, 0.5) == 204 and lit_level(1.0, 0.7, 0.6) == 255  # clamped
