"""Sub-pixel tag corners from the four sides of the black square (full resolution).

Along each side, profiles of the image are sampled across the edge (bilinear, every 0.25 px);
each profile gives one edge point, a weighted total-least-squares line is fitted per side (one
outlier pass) and the corners are the lines' intersections.

The edge point of a profile, and why (measured on the simulator's MuJoCo frames against the exact
pinhole projection, 5 depths 0.5-2.5 m x 7 yaws 0-90 deg, bench/detector.py ``rendered_bias``):

1. Crossing of the mid level. The threshold is half-way between the side's dark and bright levels
   (the extremes of the side's mean profile: the black border and the white margin). A blurred
   edge crosses its mid level at the true edge whatever the blur's width, as long as the blur is
   symmetric. The renderer's texture filtering (trilinear mipmaps) blurs the edge by sigma ~0.75 px
   at 2.5 m but leaves it centred: the profile through the exact edge reads 128 of 0..255 there.
   The former estimator (AprilTag's: centroid of the squared gradient within +-0.6 cell) was
   pulled by that blur reaching the 1-cell white margin's outer edge (ground beyond) and the data
   bits inside: -0.13 px (inward) at 2.5 m, +0.03 px at 0.5 m, table mean -0.026 px.
2. Area correction. On a sharp edge (texture magnified, or a real camera's box-filtered pixel)
   the linear interpolation between two pixel centres does not cross the mid level at the edge:
   up to +-0.1 px, the same for every profile of an axis-aligned side (pixel locking). The edge
   is therefore moved to where the integral of the normalized profile over +-1.5 px around the
   crossing says it is: for a step blurred by any symmetric kernel (the pixel's box included) the
   integral over a window centred on the edge is exactly its half-width; around an off-centre
   crossing the error is second order in the offset.
3. One profile per pixel of side (at most 40). Each profile's edge point carries a small error
   that depends on where the edge crosses the pixel lattice; along a side of irrational slope the
   profiles see every phase and the line fit averages it out. A side of simple slope repeats its
   phases every few pixels (3:4, yaw 36.87 deg: every 5 px), and profiles 1.7 px apart (the former
   one per 2 px) met only 3 of them: the pixel-area camera's worst radial bias at yaw 36-38 deg
   swung with the depth by +-0.045 px (1.3-1.7 m), against <= 0.003 px with one profile per pixel,
   for ~0.13 ms more a frame (bench/detector.py --against).
Result: every (depth, yaw) cell within +-0.015 px, table mean -0.0003 px (was -0.026 px; max
cell 0.134 px).

What is left is the renderer's, not this fit's: GL samples the filtered texture at each pixel's
centre (a real sensor integrates over the pixel), so the profile across an edge is a point-sampled
ramp whose width (the mip level's texel) is rarely a whole number of pixels. Its samples carry
aliasing no estimator can undo: on an axis-aligned side every profile sees the same sub-pixel
phase, and the corner error swings with the tag's sub-pixel position, up to +-0.06 px at yaw 0
(+-0.017 px at yaw 1 deg, where the phase varies along the side). Blurring the samples does not
help (it keeps their sum). The sim's ``--supersample 2`` (pixel-area integration) brings yaw 0 to
<= 0.017 px and the depth sweep's flights within 0.2 % + 0.5 mm (``bench/flight.py --depth-sweep
--compare-supersample 2``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from services.common.lens import Lens

_EDGE_STEP = 0.25  # px between samples along the normal
_EDGE_T = (0.12, 0.88)  # part of each side sampled (away from the corners)
_EDGE_K = (6, 40)  # profiles per side: min, max (one per px of side: the module docstring, 3.)
_SEARCH_CELLS = 0.9  # the profile spans +-0.9 cell: never past the white margin or the border
_AREA_HALF_PX = 1.5  # half-width of the area correction's window (a sharp edge spans +-1 px)
_NEXT = np.array([1, 2, 3, 0])
# np.add.reduce & co. below, not ndarray.sum/min/max: the same ufunc reductions without the
# methods' Python wrappers (~20 a tag; with the layout of edge_offsets, the fit is ~6 % faster)
_PREV = np.array([3, 0, 1, 2])


@functools.cache
def _sample_t(k: int) -> np.ndarray:
    """Positions of the k samples along a side, as fractions of it."""
    t = np.linspace(*_EDGE_T, k)
    t.flags.writeable = False
    return t


def _weighted_lines(E: np.ndarray, W: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted total-least-squares lines through the points of each row: E (S, K, 2), W (S, K).
    Returns (centroids (S, 2), unit normals (S, 2)); closed form, no per-side loop."""
    sw = np.maximum(np.add.reduce(W, axis=1), 1e-12)
    mu = np.add.reduce(E * W[..., None], axis=1) / sw[:, None]
    q = E - mu[:, None, :]
    q0, q1 = q[..., 0], q[..., 1]
    sxx = np.add.reduce(W * q0**2, axis=1)
    syy = np.add.reduce(W * q1**2, axis=1)
    sxy = np.add.reduce(W * q0 * q1, axis=1)
    theta = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)  # direction of the line
    nrm = np.empty((len(theta), 2))
    np.negative(np.sin(theta), out=nrm[:, 0])
    np.cos(theta, out=nrm[:, 1])
    return mu, nrm


def edge_offsets(vals: np.ndarray, offs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge position along each profile (dark inside -> bright outside). ``vals``: (S, K, M)
    profiles of S sides, K samples each, at offsets ``offs`` (M, regular step). Returns
    (offset (S, K), weight (S, K)); weight 0 = no edge found in that profile."""
    S, K, M = vals.shape
    N = S * K
    h = float(offs[1] - offs[0])
    avg = np.add.reduce(vals, axis=1)  # vals.mean(axis=1), the same two ufunc calls without its wrapper
    np.true_divide(avg, np.intp(K), out=avg, casting="unsafe")
    lo, hi = np.minimum.reduce(avg, axis=1), np.maximum.reduce(avg, axis=1)
    con = np.maximum(hi - lo, 1e-6)
    # the normalized profiles, one column each: u[i, p] is sample i of profile p (0 dark, 1 bright).
    # A step along the profiles is then a whole row: numpy's cumulative sum below runs down rows
    # 1.6x faster than along 160 short ones. The arithmetic is the same, operation for operation
    # and in the same dtypes, as the row-per-profile layout before: the corners are bit for bit
    # unchanged (bench/detector.py --against)
    u = np.empty((M, S, K), dtype=vals.dtype)
    ut = u.transpose(1, 2, 0)
    np.subtract(vals, lo[:, None, None], out=ut)
    ut *= (1.0 / con)[:, None, None]
    u = u.reshape(M, N)
    a0, a1 = u[:-1], u[1:]
    up = (a0 < 0.5) & (a1 >= 0.5)  # dark -> bright crossings of the mid level
    du = a1 - a0
    s_cross = np.subtract(0.5, a0)
    s_cross *= h
    s_cross /= np.where(up, du, 1.0)
    s_cross = s_cross.astype(np.float64)
    s_cross += offs[:-1, None]
    dist = np.where(up, np.abs(s_cross), np.inf)  # the crossing nearest to the current edge
    # flat indices into the (M-1, N) arrays: plain take() is the cheapest gather for small arrays
    j = dist.argmin(axis=0)
    j *= N
    j += np.arange(N)
    found = np.isfinite(dist.take(j))
    s0 = np.where(found, s_cross.take(j), 0.0)
    w = np.where(found, du.take(j), 0.0).reshape(S, K) * (hi - lo >= 4.0)[:, None]
    # area correction over [s0 - a, s0 + a]: the integral of u there is a for an edge at s0
    C = np.empty((M, N))
    C[0] = 0.0
    step = a0 + a1
    step *= 0.5 * h
    np.add.accumulate(step.astype(np.float64), axis=0, out=C[1:])
    a = np.minimum(_AREA_HALF_PX, offs[-1] - np.abs(s0) - 1e-9)

    # the integral from the start of the profile to s0 + a and to s0 - a, both in one pass
    q = np.empty((N, 2))
    np.add(s0, a, out=q[:, 0])
    np.subtract(s0, a, out=q[:, 1])
    q -= offs[0]
    q /= h
    i0 = q.astype(np.intp)
    np.maximum(i0, 0, out=i0)  # clip to 0 .. M - 2
    np.minimum(i0, M - 2, out=i0)
    f = q - i0
    i0 *= N  # flat indices into C
    i0 += np.arange(N)[:, None]
    c0 = C.take(i0)
    cum = c0 + f * (C.take(i0 + N) - c0)
    area = cum[:, 0] - cum[:, 1]
    s = np.where(a > 0.2, s0 + a - area, s0)
    return s.reshape(S, K), w


@dataclass
class _Profiles:
    """One quad's profiles across its sides, ready for :func:`edge_offsets`."""

    c: np.ndarray  # (4, 2) the quad
    n: np.ndarray  # (4, 2) the sides' outward unit normals
    P: np.ndarray  # (4, k, 2) the sample points on the sides
    offs: np.ndarray  # (m,) the offsets along the normals
    vals: np.ndarray  # (4, k, m) the image there
    cell: float  # px

    def key(self) -> tuple[int, bytes]:
        """Quads with the same key are fitted in one pass (:func:`refine_quads_edges`)."""
        return self.vals.shape[1], self.offs.tobytes()


def _profiles(gray: np.ndarray, corners: np.ndarray, cells: int) -> _Profiles | None:
    """The image along the quad's sides (one profile per px of side), or None: too small a quad,
    or one outside the image."""
    c = np.asarray(corners, dtype=np.float64)
    nxt = c[_NEXT]
    side = nxt - c
    L = np.hypot(side[:, 0], side[:, 1])
    L_min = float(np.minimum.reduce(L))
    if L_min < 4.0:
        return None
    # shoelace sign: > 0 means clockwise on screen (y down), the black square on the right-hand
    # side of each directed edge; the outward normal is then (dy, -dx)
    area2 = float((c[:, 0] * nxt[:, 1] - nxt[:, 0] * c[:, 1]).sum())
    d = side / L[:, None]
    n = np.empty((4, 2))
    n[:, 0] = d[:, 1]
    np.negative(d[:, 0], out=n[:, 1])
    if area2 <= 0:
        np.negative(n, out=n)
    cell = L_min / cells
    r = min(max(_SEARCH_CELLS * cell, 1.0), 4.0)
    offs = np.arange(-r, r + 1e-9, _EDGE_STEP)
    k = int(min(max(L_min, _EDGE_K[0]), _EDGE_K[1]))  # one profile per px of side: module doc, 3.
    t = _sample_t(k)
    P = c[:, None, :] + t[None, :, None] * side[:, None, :]  # (4, k, 2) sample points on the sides
    X = P[..., 0, None] + offs * n[:, None, 0, None]  # (4, k, m)
    Y = P[..., 1, None] + offs * n[:, None, 1, None]
    # crop the tag's neighbourhood before the float conversion (the whole frame costs ~0.3 ms)
    h, w = gray.shape
    mn, mx = np.minimum.reduce, np.maximum.reduce
    x0, y0 = max(0, int(mn(X, axis=None)) - 1), max(0, int(mn(Y, axis=None)) - 1)
    x1, y1 = min(w, int(mx(X, axis=None)) + 3), min(h, int(mx(Y, axis=None)) + 3)
    if x1 - x0 < 2 or y1 - y0 < 2:
        return None
    roi = gray[y0:y1, x0:x1].astype(np.float32)
    vals = cv2.remap(roi, (X - x0).reshape(4 * k, -1).astype(np.float32),
                     (Y - y0).reshape(4 * k, -1).astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE).reshape(4, k, -1)
    return _Profiles(c, n, P, offs, vals, cell)


def _corners(group: list[_Profiles], max_move_cells: float, lens: Lens | None) -> list[np.ndarray | None]:
    """The corners of quads with the same profile layout (:meth:`_Profiles.key`), their 4 T sides
    as the rows of one set of arrays. Every row goes through the same operations as alone, and
    the quads' sums run along their own rows: each quad's corners are those of a fit of it alone,
    bit for bit, for a fraction of the per-call cost (tests/detector/test_detector_synthetic.py)."""
    T = len(group)
    out: list[np.ndarray | None] = [None] * T
    vals = group[0].vals if T == 1 else np.concatenate([g.vals for g in group])
    s0, W = edge_offsets(vals, group[0].offs)
    ok = (np.add.reduce(W != 0, axis=1) >= 3).reshape(T, 4).all(axis=1)  # 3 edge points a side
    live = [i for i in range(T) if ok[i]]
    if not live:
        return out
    if len(live) < T:
        rows = (4 * np.array(live)[:, None] + np.arange(4)).ravel()
        s0, W = s0[rows], W[rows]
    P = np.concatenate([group[i].P for i in live])
    n = np.concatenate([group[i].n for i in live])
    E = P + s0[..., None] * n[:, None, :]
    if lens is not None:  # fit in the undistorted image, where the sides are straight lines
        for j in range(len(live)):
            side = slice(4 * j, 4 * j + 4)
            E[side] = lens.pinhole().distort(lens.undistort(E[side].reshape(-1, 2))).reshape(E[side].shape)
    mu, nrm = _weighted_lines(E, W)
    # one outlier pass: drop edge points far from their side's line, refit the quads that had any
    res = np.abs(((E - mu[:, None, :]) * nrm[:, None, :]).sum(axis=2))
    sd = np.sqrt(np.add.reduce(W * res**2, axis=1) / np.maximum(np.add.reduce(W, axis=1), 1e-12))
    keep = res <= 2.5 * sd[:, None] + 0.05
    if not keep.all():
        W2 = np.where(keep, W, 0.0)
        refit = ((~keep).reshape(len(live), -1).any(axis=1)
                 & (np.add.reduce(W2 != 0, axis=1) >= 3).reshape(-1, 4).all(axis=1))
        if refit.any():  # the others' lines come out the same from the same weights
            mu, nrm = _weighted_lines(E, np.where(np.repeat(refit, 4)[:, None], W2, W))
    # corner i = intersection of side i-1 and side i (Cramer's rule)
    prev = (4 * np.arange(len(live))[:, None] + _PREV).ravel()
    n1, n2 = nrm[prev], nrm
    b1 = np.add.reduce(n1 * mu[prev], axis=1)
    b2 = np.add.reduce(n2 * mu, axis=1)
    det = n1[:, 0] * n2[:, 1] - n1[:, 1] * n2[:, 0]
    good = ~(np.abs(det) < 1e-6).reshape(-1, 4).any(axis=1)
    if not good.all():  # parallel sides: no corner (and no division by ~0 for the others)
        rows = np.repeat(good, 4)
        n1, n2, b1, b2, det = n1[rows], n2[rows], b1[rows], b2[rows], det[rows]
        live = [i for i, g in zip(live, good, strict=True) if g]
    xy = np.empty((len(det), 2))
    np.divide(b1 * n2[:, 1] - b2 * n1[:, 1], det, out=xy[:, 0])
    np.divide(n1[:, 0] * b2 - n2[:, 0] * b1, det, out=xy[:, 1])
    for j, i in enumerate(live):
        q = xy[4 * j:4 * j + 4]
        if lens is not None:
            q = lens.distort(lens.pinhole().undistort(q))
        g = group[i]
        if np.abs(q - g.c).max() <= max(1.5, max_move_cells * g.cell):
            out[i] = q
    return out


def refine_quads_edges(gray: np.ndarray, quads: list[np.ndarray], cells: int, *,
                       max_move_cells: float = 0.5, lens: Lens | None = None) -> list[np.ndarray | None]:
    """:func:`refine_quad_edges` of each quad of a frame, the same corners bit for bit. Quads whose
    profiles have the same layout (every quad with sides of 45 px or more: 40 profiles of 33
    samples) are fitted in one pass, which costs about as much as one quad alone."""
    profs = [_profiles(gray, q, cells) for q in quads]
    out: list[np.ndarray | None] = [None] * len(quads)
    groups: dict[tuple[int, bytes], list[int]] = {}
    for i, p in enumerate(profs):
        if p is not None:
            groups.setdefault(p.key(), []).append(i)
    for idx in groups.values():
        for i, q in zip(idx, _corners([profs[i] for i in idx], max_move_cells, lens), strict=True):
            out[i] = q
    return out


def refine_quad_edges(gray: np.ndarray, corners: np.ndarray, cells: int, *,
                      max_move_cells: float = 0.5, lens: Lens | None = None) -> np.ndarray | None:
    """Corners of the black square from its four edges (see the module docstring).

    ``corners``: (4, 2) cyclic quad, OpenCV pixel centres; ``cells``: black-square width in cells
    (the profiles stay within 0.9 cell of the side). ``lens`` (a distorted camera): the sides are
    straight only in the undistorted image, so the edge points are undistorted (to the pinhole
    pixels of the same intrinsics) before the line fit and the intersections distorted back: the
    corners stay raw pixels. Returns the refined (4, 2) corners, or None
    when the fit is unusable (the caller falls back), including a fit that moves a corner by more
    than ``max_move_cells`` cells (and 1.5 px): it latched onto something else."""
    p = _profiles(gray, corners, cells)
    return None if p is None else _corners([p], max_move_cells, lens)[0]
