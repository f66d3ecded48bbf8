"""The detector's hand-inlined numpy paths give exactly what the library calls they replace give
(speed-ups of the edge fit and second-chance decoding must not change a single output bit)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.detector.backends.opencv import noise_sigma
from services.detector.conventions import make_detection
from services.detector.decode import _median
from services.detector.edges import edge_offsets


@pytest.mark.parametrize("n", [1, 2, 3, 28, 32, 33])
def test_median_is_numpys_median_exactly(n: int) -> None:
    rng = np.random.default_rng(n)
    for _ in range(200):
        x = (rng.random(n) * 255).astype(np.float32)
        if rng.random() < 0.5:
            x = np.round(x)  # ties
        assert _median(x) == float(np.median(x))


def test_edge_offsets_find_a_blurred_step_where_it_is() -> None:
    """A step blurred by a symmetric kernel, sampled off-centre: the half-level crossing plus the
    area correction puts it at its true offset (to 1e-3 px), and flat profiles get weight 0."""
    offs = np.arange(-3.0, 3.0 + 1e-9, 0.25)
    edges = np.array([[-0.4, -0.13, 0.0, 0.21, 0.37], [0.05, 0.11, -0.2, 0.3, -0.31]])
    ramp = np.clip((offs[None, None, :] - edges[..., None]) / 1.0 + 0.5, 0.0, 1.0)  # box-blurred step
    vals = np.concatenate([20.0 + 200.0 * ramp, np.full((1, 5, offs.size), 90.0)]).astype(np.float32)
    s, w = edge_offsets(vals, offs)
    np.testing.assert_allclose(s[:2], edges, atol=1e-3)
    assert (w[:2] > 0).all() and (w[2] == 0).all()


def test_detection_centre_is_the_diagonals_intersection() -> None:
    c = np.array([[10.0, 20.0], [50.5, 18.25], [60.0, 70.0], [5.0, 66.0]])
    d = make_detection(3, c, "36h11")
    # the point on both diagonals: p0 + t (p2 - p0) = p1 + s (p3 - p1)
    A = np.stack([c[2] - c[0], c[1] - c[3]], axis=1)
    t, _s = np.linalg.solve(A, c[1] - c[0])
    np.testing.assert_allclose([d.center.u, d.center.v], c[0] + t * (c[2] - c[0]), rtol=0, atol=1e-9)
    assert [(p.u, p.v) for p in d.corners] == [tuple(p) for p in c.tolist()]


def test_noise_sigma_is_the_scaled_lower_median_of_second_differences() -> None:
    rng = np.random.default_rng(7)
    for h, w in ((1, 3), (5, 7), (33, 40), (480, 640)):
        img = np.clip(128 + rng.normal(0, 12, (h, w)), 0, 255).astype(np.uint8)
        rows = img[::16].astype(np.int64)
        d2 = np.sort(np.abs(rows[:, :-2] - 2 * rows[:, 1:-1] + rows[:, 2:]).ravel())
        assert noise_sigma(img) == float(d2[(d2.size + 1) // 2 - 1]) * 1.4826 / math.sqrt(6.0)
    img = np.clip(128 + rng.normal(0, 12, (480, 640)), 0, 255).astype(np.uint8)
    assert 10.0 < noise_sigma(img) < 14.0
    assert noise_sigma(np.zeros((2, 2), np.uint8)) == 0.0
