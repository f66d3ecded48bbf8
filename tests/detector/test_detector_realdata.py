"""Real photographs with AprilTag's own reference detections (``../shared/realdata``).

The reference files are AprilTag's (ViSP's) output: corners in AprilTag's order (bottom-left,
bottom-right, top-right, top-left of the official image: counter-clockwise on screen) and with
AprilTag's pixel convention (+0.5 px from OpenCV's). Ours = ref[[3, 2, 1, 0]] - 0.5.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from ibvs_testing import shared_path

from services.detector.detect import Detector, corners_array, pupil_available
from services.detector.reference import (
    apriltag_to_ours,
    match_reference,
    read_swarmathon,
    read_visp_detections,
)

cv2.setNumThreads(1)


def _gray(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert img is not None, path
    return img


def test_visp_photo_all_12_tags_within_1px_of_the_reference() -> None:
    img = _gray(shared_path("realdata", "visp", "AprilTag.png"))
    ref = read_visp_detections(shared_path("realdata", "visp", "ground_truth_detection.txt"))
    assert sorted(ref) == list(range(8, 20))
    found = Detector().detect(img)
    assert sorted(d.id for d in found) == list(range(8, 20))
    errs = []
    for d in found:
        err = np.linalg.norm(corners_array(d) - apriltag_to_ours(ref[d.id]), axis=1)
        assert err.max() < 1.0, (d.id, err)
        errs.append(err)
    # Agreement with AprilTag's own estimator (squared-gradient centroid), not truth: measured 0.22 px
    # (SUBPIX 0.29). Ours crosses the mid level (services/detector/edges.py), which is unbiased on
    # rendered frames where AprilTag's kind of centroid is off by up to 0.13 px; on this photo the
    # two sit 0.07 px apart radially (a camera's gamma makes a blurred edge asymmetric).
    assert float(np.mean(errs)) < 0.3


def test_swarmathon_small_tags_recall() -> None:
    """47 small (15-45 px) id-0 tags in 3 JPEG photos: at least as many as AprilTag 3 itself at
    decimate 1 (44 of 47, measured; its default decimate 2: 29) and no tag of another id (the
    photos hold more id-0 tags than the reference lists: extra ones are not counted against). The
    reference ran without edge refinement, so it is itself ~1 px off on these tags: the corner
    bound is loose (measured median 0.9 px)."""
    folder = shared_path("realdata", "apriltag-swarmathon")
    det = Detector()
    matched = total = 0
    all_errs: list[float] = []
    for txt in sorted(folder.glob("*.txt")):
        if txt.name.lower() == "readme.txt":
            continue
        ref = read_swarmathon(txt)
        found = det.detect(_gray(txt.with_suffix(".jpg")))
        assert {d.id for d in found} <= {0}
        m, errs = match_reference(ref, found)
        matched += m
        total += len(ref)
        all_errs += errs
    assert total == 47
    assert max(all_errs) < 4.0
    assert float(np.median(all_errs)) < 2.0
    assert matched >= 44  # measured 44 (38 before the second-chance decoding)


def test_visp_rendered_benchmark_36h11() -> None:
    folder = shared_path("realdata", "visp", "benchmark", "640x480")
    img = _gray(folder / "tag36_11_640x480.png")
    ref = read_visp_detections(folder / "corners_tag36_11.txt", row_first=False)
    found = Detector().detect(img)
    assert sorted(d.id for d in found) == sorted(ref)
    for d in found:
        err = np.linalg.norm(corners_array(d) - apriltag_to_ours(ref[d.id]), axis=1)
        assert err.max() < 1.0, (d.id, err)


@pytest.mark.skipif(not pupil_available(), reason="pupil-apriltags not installed")
def test_pupil_backend_agrees_with_opencv_and_the_reference() -> None:
    img = _gray(shared_path("realdata", "visp", "AprilTag.png"))
    ref = read_visp_detections(shared_path("realdata", "visp", "ground_truth_detection.txt"))
    ocv = {d.id: d for d in Detector().detect(img)}
    pup = {d.id: d for d in Detector(backend="pupil").detect(img)}
    assert sorted(pup) == sorted(ocv) == list(range(8, 20))
    for i, d in pup.items():
        assert np.abs(corners_array(d) - apriltag_to_ours(ref[i])).max() < 0.5
        assert np.abs(corners_array(d) - corners_array(ocv[i])).max() < 1.0
        assert d.decision_margin > 0


@pytest.mark.skipif(not pupil_available(), reason="pupil-apriltags not installed")
def test_pupil_reproduces_the_swarmathon_reference_exactly() -> None:
    """The reference is AprilTag at decimate 1 without edge refinement: pupil with those settings,
    through our conversion, gives it back (median 0.001 px, one tag 0.1 px), which pins the order
    and the 0.5 px shift."""
    folder = shared_path("realdata", "apriltag-swarmathon")
    det = Detector(backend="pupil", decimate=1.0, refine_edges=False)
    txt = sorted(p for p in folder.glob("*.txt") if p.name.lower() != "readme.txt")[0]
    ref = read_swarmathon(txt)
    m, errs = match_reference(ref, det.detect(_gray(txt.with_suffix(".jpg"))))
    assert m == len(ref)
    assert float(np.median(errs)) < 0.01
    assert max(errs) < 0.2
