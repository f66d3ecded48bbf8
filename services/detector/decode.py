"""Second-chance decoding of quads that OpenCV's aruco found but could not read.

OpenCV reads a candidate's bits from corners placed by polygon approximation: on a tag of 15-25 px
(2-3 px per cell) those corners are 1-2 px off, a cell's sample lands on its neighbour and the
candidate is rejected; so is a tag whose quads were found on a pre-blurred image (noisy camera,
see :mod:`services.detector.backends.opencv`) when the blur merges its cells. Here a rejected
candidate is decoded again from the ORIGINAL image with its edge-fitted corners
(:mod:`services.detector.edges`): each cell's mean over a 3x3 grid in its central part, thresholded
half-way between the black border's and the white margin's levels, then the dictionary's own
``identify``. Checks against false detections: the border ring dark (at most
``MAX_BORDER_ERRORS`` cells wrong), the white margin ring bright, a clear contrast, and the
dictionary's Hamming correction limit.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np

MAX_BORDER_ERRORS = 2  # of the 28 border cells of 36h11 (OpenCV's own rule allows 35 %)
MAX_CORRECTION_RATE = 0.6  # OpenCV's errorCorrectionRate default: 3 of 36h11's 5 correctable bits
MIN_CONTRAST = 20.0  # gray levels between the margin and the border
_SUB = np.array([-0.25, 0.0, 0.25])  # sample offsets within a cell, cells


def _cell_points(cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample points in black-square cell units: (cells*cells*9, 2) inside, (4*cells*9, 2) in the
    one-cell margin ring outside (its corners left out)."""
    dy, dx = np.meshgrid(_SUB, _SUB, indexing="ij")
    sub = np.stack([dx.ravel(), dy.ravel()], axis=1)  # (9, 2)
    jj, ii = np.meshgrid(np.arange(cells), np.arange(cells))
    centres = np.stack([jj.ravel() + 0.5, ii.ravel() + 0.5], axis=1)  # row-major (i, j) -> (x, y)
    inside = (centres[:, None, :] + sub[None]).reshape(-1, 2)
    k = np.arange(cells) + 0.5
    lo, hi = np.full(cells, -0.5), np.full(cells, cells + 0.5)
    ring = np.concatenate([np.stack([k, lo], 1), np.stack([hi, k], 1),
                           np.stack([k, hi], 1), np.stack([lo, k], 1)])
    outside = (ring[:, None, :] + sub[None]).reshape(-1, 2)
    return inside, outside


_POINTS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


@functools.cache
def _ring(cells: int) -> np.ndarray:
    """Mask of the border ring of a cells x cells grid."""
    ring = np.ones((cells, cells), bool)
    ring[1:-1, 1:-1] = False
    ring.flags.writeable = False
    return ring


def _median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a 1-D float32 array without np.median's wrapper (~20 us): the
    same value (the middle element, or the float32 mean of the two middle ones)."""
    v = np.sort(x)
    m = v.size // 2
    return float(v[m] if v.size % 2 else (v[m - 1] + v[m]) / 2)


def looks_like_a_tag(gray: np.ndarray, quad: np.ndarray, cells: int, max_border_errors: int = 8) -> bool:
    """Cheap pre-check on unrefined corners (before the edge fit): a dark border ring inside a
    bright margin ring, loosely (corners may be 2 px off)."""
    return _bordered_cells(gray, quad, cells, max_border_errors) is not None


def _bordered_cells(gray: np.ndarray, quad: np.ndarray, cells: int, max_border_errors: int
                    ) -> tuple[np.ndarray, float] | None:
    """(cell means, black/white threshold) when ``quad`` shows a dark border ring inside a bright
    margin with at most ``max_border_errors`` bright border cells, else None."""
    got = _read_cells(gray, quad, cells)
    if got is None:
        return None
    cell, margin = got
    ring = _ring(cells)
    border = _median(cell[ring])
    if margin - border < MIN_CONTRAST:
        return None
    thr = 0.5 * (margin + border)
    if int(np.count_nonzero(cell[ring] > thr)) > max_border_errors:
        return None
    return cell, thr


def _read_cells(gray: np.ndarray, quad: np.ndarray, cells: int) -> tuple[np.ndarray, float] | None:
    """(cells x cells mean of each cell, median level of the margin ring), or None (off the image)."""
    if cells not in _POINTS:
        _POINTS[cells] = _cell_points(cells)
    inside, outside = _POINTS[cells]
    src = np.array([[0, 0], [cells, 0], [cells, cells], [0, cells]], np.float32)
    H = cv2.getPerspectiveTransform(src, np.asarray(quad, np.float32))
    pts = cv2.perspectiveTransform(np.concatenate([inside, outside])[None].astype(np.float32), H)[0]
    h, w = gray.shape
    if pts[:, 0].min() < 0 or pts[:, 1].min() < 0 or pts[:, 0].max() > w - 1 or pts[:, 1].max() > h - 1:
        return None
    vals = cv2.remap(gray, pts[:, 0].reshape(1, -1), pts[:, 1].reshape(1, -1), cv2.INTER_LINEAR)[0]
    vals = vals.astype(np.float32)
    n_in = cells * cells
    cell = vals[: n_in * 9].reshape(cells, cells, 9).mean(axis=2)
    margin = _median(vals[n_in * 9:].reshape(-1, 9).mean(axis=1))
    return cell, margin


def decode_quad(gray: np.ndarray, quad: np.ndarray, dictionary: cv2.aruco.Dictionary
                ) -> tuple[int, int] | None:
    """(id, rotation) of the tag whose black square is ``quad`` ((4, 2), cyclic, in the order of the
    candidate: corner 0 = the square's (0, 0)), or None. ``rotation`` is OpenCV's: the candidate
    corners rolled by it are the marker's corners in ``detectMarkers`` order."""
    got = _bordered_cells(gray, quad, dictionary.markerSize + 2, MAX_BORDER_ERRORS)
    if got is None:
        return None
    cell, thr = got
    bits = (cell[1:-1, 1:-1] > thr).astype(np.uint8)
    ok, idx, rot = dictionary.identify(bits, MAX_CORRECTION_RATE)
    return (int(idx), int(rot)) if ok else None
