"""Readers for AprilTag reference outputs (``../shared/realdata``) and the mapping to our corners.

AprilTag (the C library, pupil-apriltags, ViSP) lists corners bottom-left, bottom-right, top-right,
top-left of the official tag image (counter-clockwise on screen) and puts pixel centres at +0.5:
``ours = ref[[3, 2, 1, 0]] - 0.5``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from schemas import TagDetection
from services.detector.detect import APRILTAG_PIXEL_OFFSET, APRILTAG_TO_OURS, corners_array

_VISP_ID = re.compile(r"^(?:\d+h\d+_id:_)?(\d+)$")
_PAIR = re.compile(r"\(\s*([-\d.eE+]+)\s+([-\d.eE+]+)\s*\)")


def apriltag_to_ours(corners: np.ndarray) -> np.ndarray:
    """(4, 2) AprilTag-convention corners (u, v) -> ours (TL, TR, BR, BL; OpenCV pixel centres)."""
    return np.asarray(corners, dtype=np.float64)[APRILTAG_TO_OURS] - APRILTAG_PIXEL_OFFSET


def read_visp_detections(path: Path, *, row_first: bool = True) -> dict[int, np.ndarray]:
    """ViSP's reference corners: an id line (``36h11_id:_8`` or ``8``), then 4 corner lines.
    ``ground_truth_detection.txt`` writes them ``v u`` (row FIRST, ``row_first=True``); the
    rendered benchmark's ``corners_tag*.txt`` writes ``u v`` (``row_first=False``). Returns
    id -> (4, 2) (u, v), AprilTag order."""
    lines = [ln.strip() for ln in Path(path).read_text().splitlines() if ln.strip()]
    out: dict[int, np.ndarray] = {}
    i = 0
    while i < len(lines):
        m = _VISP_ID.match(lines[i])
        if m is None:
            raise ValueError(f"{path}: expected a tag id line, got {lines[i]!r}")
        rows = [[float(x) for x in lines[i + k].split()] for k in range(1, 5)]
        out[int(m.group(1))] = np.array([r[::-1] for r in rows] if row_first else rows)
        i += 5
    return out


def read_swarmathon(path: Path) -> list[tuple[int, np.ndarray]]:
    """AprilRobotics test data: ``id, (u v), (u v), (u v), (u v)`` per line, AprilTag order."""
    out = []
    for ln in Path(path).read_text().splitlines():
        if not ln.strip():
            continue
        tag_id = int(ln.split(",", 1)[0])
        pts = [(float(a), float(b)) for a, b in _PAIR.findall(ln)]
        if len(pts) != 4:
            raise ValueError(f"{path}: bad line {ln!r}")
        out.append((tag_id, np.array(pts)))
    return out


def match_reference(ref: Sequence[tuple[int, np.ndarray]], found: Sequence[TagDetection],
                    max_center_px: float = 5.0) -> tuple[int, list[float]]:
    """(matched reference tags, max corner error of each match in px): same id, centres within
    ``max_center_px``; each detection used once."""
    used: set[int] = set()
    errs: list[float] = []
    for tag_id, c in ref:
        ours = apriltag_to_ours(c)
        best, best_d = -1, max_center_px
        for j, d in enumerate(found):
            if j in used or d.id != tag_id:
                continue
            dist = float(np.linalg.norm(corners_array(d).mean(axis=0) - ours.mean(axis=0)))
            if dist <= best_d:
                best, best_d = j, dist
        if best >= 0:
            used.add(best)
            errs.append(float(np.linalg.norm(corners_array(found[best]) - ours, axis=1).max()))
    return len(errs), errs
