"""The pure detection module on synthetic frames with exactly known corners (no zenoh)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from schemas import Header, Image
from services.detector.detect import (
    OPENCV_DICTS,
    BadImage,
    Detector,
    corners_array,
    official_tag_image,
    opencv_tag_image,
    pupil_available,
    tag_yaw,
)
from services.detector.main import BadFrame, frame_to_array, process_frame
from services.detector.synthetic import (
    LOW_CONTRAST_SIZES_PX,
    low_contrast_scene,
    match,
    radial_bias,
    random_scene,
    render,
    tag_free_scene,
)

cv2.setNumThreads(1)


@pytest.fixture(scope="module")
def detector() -> Detector:
    return Detector()


@pytest.mark.parametrize(("refine", "median_px"), [("edges", 0.1), ("subpix", 0.5)])
def test_random_scenes_all_found_with_subpixel_corners(refine: str, median_px: float) -> None:
    detector = Detector(refine=refine)  # type: ignore[arg-type]
    rng = np.random.default_rng(1234)
    n_truth = n_found = n_false = 0
    errs: list[float] = []
    for _ in range(40):
        scene = random_scene(rng, size_range=(40.0, 200.0), noise_range=(1.0, 4.0))
        found = detector.detect(scene.image)
        m, e, f = match(scene.tags, found)
        n_truth += len(scene.tags)
        n_found += m
        n_false += f
        errs += e
    assert n_found == n_truth
    assert n_false == 0
    assert float(np.median(errs)) < median_px
    assert float(np.percentile(errs, 95)) < 1.5


def test_tag_at_the_image_border_is_found(detector: Detector) -> None:
    """OpenCV 4.12+/5 drop tags near the border unless minDistanceToBorder = 0."""
    rng = np.random.default_rng(2)
    scene = render(rng, [dict(id=9, center=(62.0, 240.0), size_px=100.0)], noise=1.0)
    assert scene.tags[0].corners[:, 0].min() < 15
    (d,) = detector.detect(scene.image)
    assert d.id == 9
    assert np.abs(corners_array(d) - scene.tags[0].corners).max() < 0.5


@pytest.mark.parametrize("size_px", [28.0, 32.0, 36.0])
def test_a_side_of_simple_slope_has_no_phase_bias(detector: Detector, size_px: float) -> None:
    """A tag turned 36.87 deg (sides of slope 3:4: their pixel phases repeat every 5 px along the
    side), 8 sub-pixel positions, pixel-area (supersampled) picture, no noise: the corners' radial
    bias stays within 0.01 px. With one edge profile per 2 px of side the profiles met 3 of the
    5 phases and the bias swung by 0.034-0.042 px at these sizes."""
    rng = np.random.default_rng(0)
    bg = np.full((480, 640), 110.0, np.float32)
    worst = 0.0
    for k in range(8):
        scene = render(rng, [dict(id=0, center=(320 + 0.125 * k, 240 + 0.075 * k), size_px=size_px,
                                  yaw=math.atan2(3.0, 4.0))], noise=0.0, bg=bg)
        (d,) = detector.detect(scene.image)
        worst = max(worst, abs(radial_bias(corners_array(d), scene.tags[0].corners)))
    assert worst < 0.01, worst


def test_edge_fit_refuses_what_it_cannot_fit() -> None:
    from services.detector.detect import refine_quad_edges

    flat = np.full((100, 100), 128, np.uint8)
    quad = np.array([[20.0, 20.0], [80.0, 20.0], [80.0, 80.0], [20.0, 80.0]])
    assert refine_quad_edges(flat, quad, 8) is None  # no edges at all
    assert refine_quad_edges(flat, quad / 30.0, 8) is None  # too small


def test_a_frames_quads_fitted_in_one_pass_have_each_ones_own_corners() -> None:
    """refine_quads_edges (the backend's call: a frame's quads, those of one layout in one pass)
    gives every quad the corners of refine_quad_edges on it alone, bit for bit: large and small
    tags, a quad it refuses among them, and with a distorted lens."""
    from services.common.lens import Lens
    from services.detector.detect import refine_quad_edges
    from services.detector.edges import _profiles, refine_quads_edges

    rng = np.random.default_rng(7)
    flat = np.full((480, 640), 128, np.uint8)
    lens = Lens(model="plumb_bob", fx=400.0, fy=400.0, cx=319.5, cy=239.5, coeffs=(-0.2, 0.05, 0.0, 0.0, 0.0))
    batched = 0
    for _ in range(12):
        scene = random_scene(rng, n_max=4, size_range=(20.0, 150.0))
        starts = [corners_array(d) + rng.uniform(-0.8, 0.8, (4, 2)) for d in Detector().detect(scene.image)]
        starts.insert(1, np.array([[20.0, 20.0], [80.0, 20.0], [80.0, 80.0], [20.0, 80.0]]))  # nothing there
        image = scene.image.copy()
        image[15:86, 15:86] = flat[15:86, 15:86]
        keys = [p.key() for p in (_profiles(image, q, 8) for q in starts) if p is not None]
        batched += len(keys) - len(set(keys))  # quads that shared a pass
        for distortion in (None, lens):
            together = refine_quads_edges(image, starts, 8, lens=distortion)
            assert together[1] is None
            for q, got in zip(starts, together, strict=True):
                alone = refine_quad_edges(image, q, 8, lens=distortion)
                assert (got is None) == (alone is None)
                assert got is None or np.array_equal(got, alone)
    assert batched >= 5


def test_dim_frames_are_searched_stretched_and_found() -> None:
    """A frame whose gray levels span 26-31 levels (black to white): the quads are searched on a
    stretched copy and the corners fitted on the original. The premise: without the stretch the
    absolute threshold step (7 levels) loses many of these tags."""
    rng = np.random.default_rng(7)
    scenes = [low_contrast_scene(rng, c, size) for c in (0.10, 0.12) for size in LOW_CONTRAST_SIZES_PX
              for _ in range(6)]
    found: dict[bool, int] = {}
    errs: list[float] = []
    for stretch in (True, False):
        det = Detector(stretch=stretch, faint=False)  # faint: the search after nothing was found
        found[stretch] = 0
        for sc in scenes:
            m, e, false = match(sc.tags, det.detect(sc.image))
            assert false == 0
            found[stretch] += m
            if stretch:
                errs += e
        assert det.dim_frames == (len(scenes) if stretch else 0)
    assert found[True] >= 0.95 * len(scenes), found
    assert found[False] <= 0.9 * len(scenes), found  # what the stretch is for
    assert float(np.median(errs)) < 0.1, np.median(errs)


def test_a_faint_tag_in_a_bright_frame_is_found_by_the_second_search() -> None:
    """A tag whose print spans 26 gray levels in a frame of full contrast (a shadow or glare on it):
    nothing to stretch, and the 7-level step misses it; the frame, in which nothing was found, is
    searched again with a 4-level step. Frames with a tag are searched once."""
    rng = np.random.default_rng(11)
    scenes = [low_contrast_scene(rng, 0.10, 100.0, faint=True) for _ in range(10)]
    found, second = {}, {}
    for faint in (True, False):
        det = Detector(faint=faint)
        found[faint] = sum(match(sc.tags, det.detect(sc.image))[0] for sc in scenes)
        assert det.dim_frames == 0
        second[faint] = det.faint_frames
    assert found[True] >= 9 and found[False] <= 6, found
    assert second == {True: found[True] - found[False], False: 0}  # the same first search, then more
    det = Detector()
    for _ in range(10):
        assert det.detect(random_scene(rng).image)
    assert det._backend.faint_searches == 0  # a frame with a tag is not searched again


def test_a_checkerboard_floor_is_not_searched_square_by_square() -> None:
    """Every square of a fine checkerboard is a quad aruco rejects: past SECOND_CHANCE_MAX only the
    largest get the second chance, and the faint search is skipped. A tag on that floor is found."""
    from services.detector.backends.opencv import BUSY_CANDIDATES, SECOND_CHANCE_MAX

    yy, xx = np.mgrid[0:480, 0:640]
    floor = (((yy // 9) + (xx // 9)) % 2) * 200.0 + 30.0
    det = Detector()
    rng = np.random.default_rng(12)
    plain = np.clip(floor + rng.normal(0.0, 2.0, floor.shape), 0, 255).astype(np.uint8)
    assert det.detect(plain) == []
    assert det._backend.busy_frames == 1 and det._backend.faint_searches == 0
    tagged = render(rng, [dict(id=21, center=(300.0, 250.0), size_px=90.0, yaw=0.4)], bg=floor)
    assert [d.id for d in det.detect(tagged.image)] == [21]
    _, errs, _ = match(tagged.tags, det.detect(tagged.image))
    assert max(errs) < 0.1
    assert SECOND_CHANCE_MAX >= 35 and BUSY_CANDIDATES >= 35  # the real photos' most: 35 rejected


def test_frames_with_their_contrast_are_not_stretched(detector: Detector) -> None:
    """Full-contrast scenes, tag-free frames (flat, noise, texture) and a small tag on plain ground
    keep the plain search."""
    det = Detector()
    rng = np.random.default_rng(8)
    for _ in range(20):
        det.detect(random_scene(rng).image)
    for kind in ("texture", "noise", "checker", "flat", "aruco"):
        det.detect(tag_free_scene(rng, kind))
    small = render(rng, [dict(id=3, center=(320.0, 240.0), size_px=20.0)], noise=1.0,
                   bg=np.full((480, 640), 150.0))
    assert [d.id for d in det.detect(small.image)] == [3]
    assert det.dim_frames == 0


def test_tag_free_frames_give_nothing(detector: Detector) -> None:
    rng = np.random.default_rng(7)
    for kind in ("texture", "noise", "checker", "flat", "aruco"):
        for _ in range(3):
            assert detector.detect(tag_free_scene(rng, kind)) == [], kind


@pytest.mark.parametrize("yaw_deg", [0, 30, 90, 135, 180, -150, -90, -45])
def test_corner_order_follows_the_official_image_over_the_full_circle(detector: Detector,
                                                                        yaw_deg: float) -> None:
    """Corner 0 is the top-left of the official image wherever the tag points: the direction of
    the top edge (corner 0 -> 1) gives the yaw over the full circle."""
    rng = np.random.default_rng(3)
    yaw = math.radians(yaw_deg)
    scene = render(rng, [dict(id=42, center=(320.0, 240.0), size_px=150.0, yaw=yaw)], noise=1.0)
    (d,) = detector.detect(scene.image)
    assert d.id == 42
    assert np.abs(corners_array(d) - scene.tags[0].corners).max() < 0.6
    err = (tag_yaw(d) - yaw + math.pi) % (2 * math.pi) - math.pi
    assert abs(err) < math.radians(1.0)
    # the centre is the intersection of the diagonals
    c = corners_array(d)
    assert np.linalg.norm(c.mean(axis=0) - [d.center.u, d.center.v]) < 1.0


def test_upright_official_image_corners_exactly() -> None:
    """Upright official image, 20 px cells, at (100, 100): the black square's outer corners sit at
    pixel EDGES 120 and 280, i.e. 119.5 and 279.5 in OpenCV's pixel-centre convention."""
    canvas = np.full((400, 400), 255, np.uint8)
    canvas[100:300, 100:300] = official_tag_image(0, cell_px=20)
    (d,) = Detector().detect(canvas)
    want = np.array([[119.5, 119.5], [279.5, 119.5], [279.5, 279.5], [119.5, 279.5]])
    assert np.abs(corners_array(d) - want).max() < 0.05
    assert abs(tag_yaw(d)) < 1e-3


@pytest.mark.parametrize("tag_id", [0, 1, 17, 586])
def test_opencv_generated_marker_is_the_official_image_turned_180(tag_id: int) -> None:
    """generateImageMarker draws the tag upside down w.r.t. the official image: seen upright, our
    corner 0 (official top-left) is the generated picture's bottom-right."""
    gen = opencv_tag_image(tag_id, cell_px=20)
    canvas = np.full((400, 400), 255, np.uint8)
    canvas[120:280, 120:280] = gen  # generated picture upright on screen
    (d,) = Detector().detect(canvas)
    want = np.array([[279.5, 279.5], [119.5, 279.5], [119.5, 119.5], [279.5, 119.5]])  # BR, BL, TL, TR
    assert d.id == tag_id
    assert np.abs(corners_array(d) - want).max() < 0.05
    assert abs(abs(tag_yaw(d)) - math.pi) < 1e-2


@pytest.mark.skipif(not pupil_available(), reason="pupil-apriltags not installed")
@pytest.mark.parametrize("family", ["16h5", "25h9", "36h11"])
def test_official_image_matches_the_apriltag_c_library(family: str) -> None:
    """Our official image (OpenCV's marker turned 180 deg) equals what AprilTag's own family
    tables draw (its apriltag_to_image), for every id."""
    from services.detector.detect import PUPIL_FAMILIES, _pupil_detector

    det = _pupil_detector(family, 1, 2.0, True)
    fam = det.tag_families[PUPIL_FAMILIES[family]].contents
    tw = fam.total_width
    bs = (tw - fam.width_at_border) // 2
    for idx in range(fam.ncodes):
        im = np.zeros((tw, tw), np.uint8)
        im[0, :] = im[-1, :] = im[:, 0] = im[:, -1] = 255
        for i in range(fam.nbits):
            if fam.codes[idx] & (1 << (fam.nbits - i - 1)):
                im[fam.bit_y[i] + bs, fam.bit_x[i] + bs] = 255
        assert (official_tag_image(idx, family) == im).all(), idx


@pytest.mark.parametrize("family", sorted(OPENCV_DICTS))
def test_every_family(family: str) -> None:
    rng = np.random.default_rng(11)
    scene = render(rng, [dict(id=3, center=(200.0, 200.0), size_px=120.0, yaw=0.4),
                         dict(id=5, center=(460.0, 260.0), size_px=90.0, yaw=-2.0, tilt=(0.3, 0.1))],
                   family=family, noise=1.5)
    found = Detector(family=family).detect(scene.image)
    m, errs, false = match(scene.tags, found)
    assert (m, false) == (2, 0)
    assert max(errs) < 1.0
    assert {d.family for d in found} == {family}


def test_output_is_a_pure_function_of_the_image(detector: Detector) -> None:
    rng = np.random.default_rng(5)
    scene = random_scene(rng, n_max=3)
    a = detector.detect(scene.image)
    b = Detector().detect(scene.image.copy())
    assert a == b and a == detector.detect(scene.image)


def test_empty_and_odd_images(detector: Detector) -> None:
    assert detector.detect(np.zeros((1, 1), np.uint8)) == []
    assert detector.detect(np.full((30, 40), 255, np.uint8)) == []
    with pytest.raises(BadImage):
        detector.detect(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(BadImage):
        detector.detect(np.zeros((10, 10), np.float32))
    with pytest.raises(BadImage):
        detector.detect(np.zeros((0, 10), np.uint8))


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="family"):
        Detector(family="99h9")
    with pytest.raises(ValueError, match="backend"):
        Detector(backend="magic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="36h10"):
        Detector(family="36h10", backend="pupil")


def _image(arr: np.ndarray, seq: int = 7) -> Image:
    h, w = arr.shape
    return Image(header=Header(stamp=1.5, seq=seq, frame_id="camera_optical"), width=w, height=h,
                 data=arr.tobytes())


def test_process_frame_carries_the_header(detector: Detector) -> None:
    rng = np.random.default_rng(9)
    scene = render(rng, [dict(id=8, center=(320.0, 240.0), size_px=100.0)])
    msg = _image(scene.image, seq=41)
    out = process_frame(detector, msg, skipped_frames=3)
    assert out.header == msg.header
    assert [d.id for d in out.detections] == [8]
    assert (out.image_width, out.image_height, out.skipped_frames) == (640, 480, 3)
    empty = process_frame(detector, _image(np.full((480, 640), 128, np.uint8), seq=42))
    assert empty.detections == [] and empty.header.seq == 42


def test_frame_guards() -> None:
    good = _image(np.zeros((4, 6), np.uint8))
    assert frame_to_array(good).shape == (4, 6)
    short = Image.model_construct(header=good.header, width=6, height=4, encoding="mono8", data=b"\0" * 23)
    with pytest.raises(BadFrame, match="length"):
        frame_to_array(short)
    rgb = Image.model_construct(header=good.header, width=6, height=4, encoding="rgb8", data=b"\0" * 72)
    with pytest.raises(BadFrame, match="encoding"):
        frame_to_array(rgb)


def test_decimated_quads_refined_at_full_size() -> None:
    rng = np.random.default_rng(8)
    scene = render(rng, [dict(id=21, center=(200.0, 200.0), size_px=120.0, yaw=2.0),
                         dict(id=22, center=(460.0, 260.0), size_px=90.0, yaw=-0.7, tilt=(0.2, 0.3))],
                   noise=1.5)
    for refine, tol in (("edges", 0.2), ("subpix", 0.8)):
        found = Detector(opencv_decimate=2, refine=refine).detect(scene.image)  # type: ignore[arg-type]
        m, errs, false = match(scene.tags, found)
        assert (m, false) == (2, 0)
        assert max(errs) < tol, refine


def test_two_scale_search_finds_blurred_large_tags_on_the_half_image() -> None:
    """Detector.fast(): window 3 at full size misses a large blurred tag (its edges ramp over more
    than the window); the coarse window on the 1/2 image finds it and the edge fit at full size
    places its corners as the default detector does. Small tags come from the full-size window."""
    rng = np.random.default_rng(8)
    big = render(rng, [dict(id=21, center=(250.0, 220.0), size_px=220.0, yaw=0.3)], noise=1.0, blur=2.0)
    assert Detector(thresh_windows=(3, 3, 10)).detect(big.image) == []  # the coarse part is needed
    m, errs, false = match(big.tags, Detector.fast().detect(big.image))
    assert (m, false) == (1, 0)
    assert max(errs) < 0.2
    small = render(rng, [dict(id=5, center=(120.0, 100.0), size_px=24.0, yaw=0.4),
                         dict(id=6, center=(450.0, 300.0), size_px=150.0, yaw=-1.1, tilt=(0.2, 0.1))],
                   noise=1.5)
    m, errs, false = match(small.tags, Detector.fast().detect(small.image))
    assert (m, false) == (2, 0)
    assert max(errs) < 0.2


def test_backends_are_one_module_plus_a_registration() -> None:
    from services.detector import backends

    with pytest.raises(ValueError, match="opencv"):
        Detector(backend="nope")

    class Fixed:
        supports_roi = False

        def __init__(self, family: str) -> None:
            self.family = family

        def detect(self, gray, roi=None):
            from services.detector.conventions import make_detection

            square = np.array([[1.0, 1.0], [9.0, 1.0], [9.0, 9.0], [1.0, 9.0]])
            return [make_detection(5, square, self.family)]

    backends.register("fixed-test")(lambda settings: Fixed(settings.family))
    det = Detector(backend="fixed-test")
    assert [d.id for d in det.detect(np.zeros((20, 20), np.uint8))] == [5]
    assert "fixed-test" in backends.names()


def test_second_chance_decodes_a_tag_aruco_rejects() -> None:
    """Small blurred tags (16 px, 2 px per cell, blur 1 px) that aruco's own decoding mostly
    rejects are read from their edge-fitted corners (measured 9 of 12 vs 1); no wrong id. Tag-free
    frames stay empty (test above)."""
    rng = np.random.default_rng(11)
    hits = {True: 0, False: 0}
    for k in range(12):
        spec = dict(id=int(rng.integers(0, 100)), center=(60.0 + 45 * k, 240.0), size_px=16.0,
                    yaw=float(rng.uniform(-3, 3)))
        scene = render(rng, [spec], noise=1.0, blur=1.0)
        for second in (True, False):
            found = Detector(decode_rejected=second).detect(scene.image)
            assert {d.id for d in found} <= {spec["id"]}
            hits[second] += bool(found)
    assert hits[True] >= hits[False] + 5, hits
