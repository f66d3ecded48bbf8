"""Benchmark of the AprilTag detector: speed, synthetic accuracy, agreement with AprilTag on real photos.

    .venv/bin/python bench/detector.py            # table
    .venv/bin/python bench/detector.py --json     # one JSON object
    .venv/bin/python bench/detector.py --n 100 --configs opencv,pupil-d2
    .venv/bin/python bench/detector.py --configs opencv --no-rendered --no-service --against main
                                                  # speed of a change, same run, + corner identity

Every configuration runs on ONE thread (``cv2.setNumThreads(1)``, pupil ``nthreads=1``) on the same
seeded synthetic 640x480 set (1-3 tags of 20-250 px, any yaw, tilt <= 40 deg, noise, blur,
contrast; exact corners known) and tag-free frames, on dim one-tag scenes ("low c": 26-38 gray
levels from black to white, 16-100 px; services.detector.synthetic.low_contrast_scene) and the same
tags faint in frames of full contrast ("faint"), then on
the photos of ``../shared/realdata`` against AprilTag's own reference outputs (those measure
agreement with AprilTag, not truth).

Targets (issue 4): >= 200 frames/s at 640x480 on one core, median corner error <= 0.3 px on the
synthetic set, real-photo recall not below pupil-apriltags' at its default settings.
"""

from __future__ import annotations

import argparse
import importlib
import io
import json
import os
import platform
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from services.detector.detect import (  # noqa: E402
    OPENCV_THRESH_WINDOWS,
    Detector,
    corners_array,
    pupil_available,
)
from services.detector.reference import (  # noqa: E402
    apriltag_to_ours,
    match_reference,
    read_swarmathon,
    read_visp_detections,
)
from services.detector.synthetic import (  # noqa: E402
    LOW_CONTRAST_SIZES_PX,
    LOW_CONTRASTS,
    low_contrast_scene,
    match,
    radial_bias,
    random_scene,
    tag_free_scene,
)

REALDATA = REPO.parent / "shared" / "realdata"
TARGET_FPS = 200.0
TARGET_MEDIAN_ERR = 0.3
TARGET_FPS_16 = 250.0  # issue 16: with the recall and bias fixes
TARGET_FPS_24 = 300.0  # issue 24: with the same recall on the real photos and the same corners
TARGET_NOISE_MS = 5.0  # issue 16: camera noise sigma 0.1
TARGET_SWARMATHON = 44  # issue 16: AprilTag 3 (pupil-apriltags, decimate 1) finds 44 of 47


@dataclass
class Config:
    name: str
    make: Callable[[], Detector]
    note: str
    needs_pupil: bool = False


CONFIGS: list[Config] = [
    Config("opencv", lambda: Detector(),
           "the service's default: aruco quads (windows 3, 13) + our edge fit"),
    Config("opencv-subpix", lambda: Detector(refine="subpix"), "CORNER_REFINE_SUBPIX, windows 3, 13"),
    Config("opencv-subpix-w23", lambda: Detector(refine="subpix", thresh_windows=OPENCV_THRESH_WINDOWS),
           "CORNER_REFINE_SUBPIX, OpenCV's default windows 3, 13, 23"),
    Config("opencv-edges-w23", lambda: Detector(thresh_windows=OPENCV_THRESH_WINDOWS),
           "edge fit, OpenCV's default windows 3, 13, 23"),
    Config("opencv-dec2", lambda: Detector(opencv_decimate=2),
           "quads found on the 1/2 image (INTER_AREA), edge fit at full size"),
    Config("opencv-fast", lambda: Detector.fast(),
           "two-scale search: window 3 at full size, 5 on the 1/2 image, edge fit at full size"),
    Config("opencv-norefine", lambda: Detector(refine="none"), "no corner refinement"),
    Config("opencv-apriltag", lambda: Detector(refine="apriltag"), "CORNER_REFINE_APRILTAG (slow)"),
    Config("pupil-d2", lambda: Detector(backend="pupil", decimate=2.0), "pupil-apriltags defaults",
           needs_pupil=True),
    Config("pupil-d1", lambda: Detector(backend="pupil", decimate=1.0), "pupil-apriltags, decimate 1",
           needs_pupil=True),
]
DEFAULT_CONFIGS = ("opencv,opencv-fast,opencv-subpix,opencv-subpix-w23,opencv-edges-w23,opencv-dec2,"
                   "opencv-norefine,pupil-d2,pupil-d1")


def synthetic_set(n: int, seed: int) -> tuple[list, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    scenes = [random_scene(rng, size_range=(20.0, 250.0)) for _ in range(n)]
    kinds = ("texture", "noise", "checker", "flat", "aruco")
    free = [tag_free_scene(rng, kinds[i % len(kinds)]) for i in range(max(10, n // 5))]
    return scenes, free


def low_contrast_set(per_cell: int, seed: int, faint: bool = False) -> list[tuple[float, float, object]]:
    """(contrast, size px, scene): ``per_cell`` one-tag scenes per contrast and size
    (services.detector.synthetic.LOW_CONTRASTS x LOW_CONTRAST_SIZES_PX): dim frames, or with
    ``faint`` a faint tag in a frame of full contrast."""
    rng = np.random.default_rng(seed + (2 if faint else 1))
    return [(c, size, low_contrast_scene(rng, c, size, faint=faint))
            for c in LOW_CONTRASTS for size in LOW_CONTRAST_SIZES_PX for _ in range(per_cell)]


def bench_low_contrast(det: Detector, scenes: list[tuple[float, float, object]]) -> dict:
    """Tags found on the dim scenes: in all and per contrast x size (matched of the cell's)."""
    cells: dict[str, list[int]] = {}
    for c, size, sc in scenes:
        m, _errs, _false = match(sc.tags, det.detect(sc.image))
        cell = cells.setdefault(f"{c:g}@{size:g}", [0, 0])
        cell[0] += m
        cell[1] += len(sc.tags)
    matched, tags = sum(v[0] for v in cells.values()), sum(v[1] for v in cells.values())
    return {"matched": matched, "tags": tags, "recall": round(matched / max(1, tags), 4),
            "contrast_levels": [round(c * 255) for c in LOW_CONTRASTS],
            "sizes_px": list(LOW_CONTRAST_SIZES_PX),
            "cells": {k: v[0] for k, v in cells.items()}}


def time_interleaved(dets: dict[str, Detector], images: list[np.ndarray],
                     repeat: int) -> dict[str, np.ndarray]:
    """Per-frame detection time (ms) of every detector, interleaved frame by frame so that load
    from other processes hits all configurations alike; each frame's time is the best of
    ``repeat`` runs (what the code costs, not how often the core was taken away). The clock is
    the thread's CPU time (``time.thread_time``): on a box loaded 10x over, wall time measured
    the other processes (94 ms a frame for a 4 ms detector); CPU time stays within ~30 %."""
    for det in dets.values():  # warm-up
        for img in images[:5]:
            det.detect(img)
    best = {name: np.full(len(images), np.inf) for name in dets}
    for _ in range(repeat):
        for j, img in enumerate(images):
            for name, det in dets.items():
                t0 = time.thread_time()
                det.detect(img)
                best[name][j] = min(best[name][j], time.thread_time() - t0)
    return {name: t * 1e3 for name, t in best.items()}


def bench_synthetic(det: Detector, scenes: list, free: list[np.ndarray], ms: np.ndarray) -> dict:
    matched = total = false = 0
    errs: list[float] = []
    for s in scenes:
        m, e, f = match(s.tags, det.detect(s.image))
        matched += m
        total += len(s.tags)
        false += f
        errs += e
    free_false = sum(len(det.detect(img)) for img in free)
    return {
        "ms_median": round(float(np.median(ms)), 3), "ms_p95": round(float(np.percentile(ms, 95)), 3),
        "fps_median": round(1000.0 / float(np.median(ms)), 1),
        "recall": round(matched / max(1, total), 4), "tags": total,
        "corner_err_median_px": round(float(np.median(errs)), 4) if errs else None,
        "corner_err_p95_px": round(float(np.percentile(errs, 95)), 4) if errs else None,
        "false_detections": false, "tag_free_frames": len(free), "tag_free_false_detections": free_false,
    }


def _gray(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(path)
    return img


def bench_real(det: Detector) -> dict:
    out: dict = {}
    sw = REALDATA / "apriltag-swarmathon"
    if sw.is_dir():
        matched = total = extra = 0
        errs: list[float] = []
        for txt in sorted(p for p in sw.glob("*.txt") if p.name.lower() != "readme.txt"):
            ref = read_swarmathon(txt)
            found = det.detect(_gray(txt.with_suffix(".jpg")))
            m, e = match_reference(ref, found)
            matched, total, extra = matched + m, total + len(ref), extra + len(found) - m
            errs += e
        out["swarmathon"] = {"matched": matched, "reference": total, "extra": extra,
                             "recall": round(matched / max(1, total), 4),
                             "max_corner_err_median_px": round(float(np.median(errs)), 3) if errs else None}
    for name, img_path, ref_path, row_first in (
        ("visp_photo", REALDATA / "visp" / "AprilTag.png", REALDATA / "visp" / "ground_truth_detection.txt",
         True),
        ("visp_rendered", REALDATA / "visp" / "benchmark" / "640x480" / "tag36_11_640x480.png",
         REALDATA / "visp" / "benchmark" / "640x480" / "corners_tag36_11.txt", False),
    ):
        if not img_path.exists():
            continue
        ref = read_visp_detections(ref_path, row_first=row_first)
        found = det.detect(_gray(img_path))
        errs = [np.linalg.norm(corners_array(d) - apriltag_to_ours(ref[d.id]), axis=1)
                for d in found if d.id in ref]
        flat = np.concatenate(errs) if errs else np.array([])
        out[name] = {"matched": len(errs), "reference": len(ref), "extra": len(found) - len(errs),
                     "corner_err_mean_px": round(float(flat.mean()), 3) if flat.size else None,
                     "corner_err_max_px": round(float(flat.max()), 3) if flat.size else None}
    pl = REALDATA / "pupil-labs"
    if pl.is_dir():
        out["pupil_labs_tags_reported"] = sum(len(det.detect(_gray(p))) for p in sorted(pl.glob("*.png")))
    return out


# -- issue 16: rendered-frame bias, real photos through the service, noise, tracking ---------------

BIAS_DEPTHS = (0.5, 1.0, 1.5, 2.0, 2.5)  # m, camera above the tag's top face
BIAS_YAWS = (0, 15, 30, 45, 60, 75, 90)  # deg
BIAS_OFFSETS = ((0.0, 0.0), (0.013, -0.007), (-0.021, 0.017), (0.05, 0.04))  # m (x z: scaled by depth)
TARGET_BIAS_PX = 0.02


def render_frames(noise_sigma: float = 0.0, seed: int = 0) -> list[tuple[float, int, np.ndarray, np.ndarray]]:
    """(depth, yaw_deg, gray, exact corners (4, 2)) of tag 0 on the simulator's MuJoCo frames
    (default world, 640x480, 100 deg), corners from the exact pinhole projection."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.sim.camera import CameraConfig  # noqa: F401  (the sim is an optional part here)
    from services.sim.disturbances import add_noise
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z

    rng = np.random.default_rng(seed)
    out = []
    with Simulator() as sim:
        mount = -sim.camera.mount_z  # optical centre below the body centre
        corners_w = np.array(sim.world.tag(0).corners_world())
        for z in BIAS_DEPTHS:
            for yaw in BIAS_YAWS:
                for dx, dy in BIAS_OFFSETS:
                    scale = z if (dx, dy) == BIAS_OFFSETS[-1] else 1.0
                    sim.reset(dx * scale, dy * scale, TAG_TOP_Z + z + mount, np.radians(yaw))
                    img = sim.render()
                    if noise_sigma > 0:
                        img = add_noise(img, noise_sigma, rng)
                    p, R = sim.body_pose()
                    out.append((z, yaw, img, sim.cam.project(corners_w, R, p)))
    return out


# deg: axis-aligned edges (one sub-pixel phase per side), slightly turned, the sides of simple
# slope (1:2, 3:4, 1:1: their pixel phases repeat every few px along the side) and between
PHASE_YAWS = (0.0, 1.0, 15.0, 26.57, 30.0, 36.87, 45.0, 60.0, 75.0)
PHASE_STEPS = 8  # quarter-pixel steps of the tag in the picture


def bench_phase(det: Detector, supersamples: tuple[int, ...] = (1, 2)) -> dict:
    """Worst |radial corner bias| over the tag's sub-pixel position, per depth and camera model
    (``CameraConfig.supersample``: 1 = GL's point sampling, 2 = 2x2 points averaged per pixel).
    The bias table averages 4 offsets per cell; this shows the single-frame swing behind it."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from services.sim.camera import CameraConfig
    from services.sim.simulator import Simulator
    from services.sim.world import TAG_TOP_Z

    out: dict = {"depths_m": list(BIAS_DEPTHS), "yaws_deg": list(PHASE_YAWS), "steps": PHASE_STEPS,
                 "worst_px": {}}
    for ss in supersamples:
        table = []
        with Simulator(camera=CameraConfig(supersample=ss, supersample_tags=False)) as sim:
            corners_w = np.array(sim.world.tag(0).corners_world())
            for z in BIAS_DEPTHS:
                row = []
                for yaw in PHASE_YAWS:
                    worst = 0.0
                    for k in range(PHASE_STEPS):
                        dx = k * 0.25 / sim.cam.fx * z + 0.0003 * k
                        sim.reset(dx, 0.6 * dx, TAG_TOP_Z + z - sim.camera.mount_z, np.radians(yaw))
                        img = sim.render()
                        p, R = sim.body_pose()
                        d0 = [d for d in det.detect(img) if d.id == 0]
                        if d0:
                            b = radial_bias(corners_array(d0[0]), sim.cam.project(corners_w, R, p))
                            worst = max(worst, abs(b))
                    row.append(round(worst, 4))
                table.append(row)
        out["worst_px"][str(ss)] = table
    return out


def bench_rendered(dets: dict[str, Detector], frames: list) -> dict:
    """Per config: the depth x yaw table of the mean radial corner bias on rendered frames."""
    out: dict = {}
    for name, det in dets.items():
        cells: dict[tuple[float, int], list[float]] = {}
        missed = 0
        for z, yaw, img, truth in frames:
            d0 = [d for d in det.detect(img) if d.id == 0]
            if not d0:
                missed += 1
                continue
            cells.setdefault((z, yaw), []).append(radial_bias(corners_array(d0[0]), truth))
        table = [[round(float(np.mean(cells[(z, y)])), 4) if (z, y) in cells else None for y in BIAS_YAWS]
                 for z in BIAS_DEPTHS]
        flat = [v for row in table for v in row if v is not None]
        out[name] = {"table_px": table, "mean_px": round(float(np.mean(flat)), 4) if flat else None,
                     "max_abs_cell_px": round(float(np.max(np.abs(flat))), 4) if flat else None,
                     "missed": missed}
    return {"depths_m": list(BIAS_DEPTHS), "yaws_deg": list(BIAS_YAWS), "frames": len(frames),
            "target_px": TARGET_BIAS_PX, "configs": out}


def bench_noise(dets: dict[str, Detector], frames: list, repeat: int) -> dict:
    """Detection time and result on rendered frames with camera noise sigma 0.1 (the sim's)."""
    imgs = [f[2] for f in frames]
    times = time_interleaved(dets, imgs, repeat)
    out = {}
    for name, det in dets.items():
        errs, missed = [], 0
        for _z, _y, img, truth in frames:
            d0 = [d for d in det.detect(img) if d.id == 0]
            if not d0:
                missed += 1
                continue
            errs.append(float(np.linalg.norm(corners_array(d0[0]) - truth, axis=1).mean()))
        out[name] = {"ms_median": round(float(np.median(times[name])), 3), "missed": missed,
                     "frames": len(frames), "corner_err_median_px": round(float(np.median(errs)), 3)
                     if errs else None}
    return {"noise_sigma": 0.1, "configs": out}


def bench_tracking(frames: list, repeat: int) -> dict:
    """Cost of the service's window tracking: ms per frame on a stream of renders (one depth and
    yaw per 4 consecutive frames, so the tag moves a little), full-frame search vs the tracker
    with refresh 15 (the former default) and 2 (a new tag shows up within 2 frames); and the lockstep
    service's mode, the refresh deferred after the frame (its cost counted in the frame's), with the
    refresh's corners left as the search found them (Detector.locate) and, as before, refined."""
    from schemas import Header
    from services.detector.tracking import TagTracker

    imgs = [f[2] for f in frames]
    out = {}
    variants = (("full_frame", 0, False, False), ("refresh_15", 15, False, False),
                ("refresh_2", 2, False, False), ("deferred_2", 2, True, False),
                ("deferred_2_refined", 2, True, True))
    for name, refresh, defer, refined in variants:
        best = np.full(len(imgs), np.inf)
        for _ in range(repeat):
            det = Detector()
            if refined:
                det.locate = det.detect  # type: ignore[method-assign]  (the refresh before locate())
            tr = TagTracker(det, refresh=refresh, defer_refresh=defer) if refresh else None
            for j, img in enumerate(imgs):
                hdr = Header(stamp=j / 30.0, seq=j)
                t0 = time.thread_time()
                if tr is None:
                    det.detect(img)
                else:
                    tr.detect(hdr, img)
                    tr.finish_refresh()
                best[j] = min(best[j], time.thread_time() - t0)
        out[name] = {"ms_mean": round(float(best.mean() * 1e3), 3),
                     "ms_median": round(float(np.median(best) * 1e3), 3)}
    return out


def service_real_recall(timeout_s: float = 20.0) -> dict:
    """The real photos fed to the detector SERVICE over zenoh (its default config, tracking on,
    a router and the service as processes); reference tags matched as in bench_real."""
    from schemas import Header, Image, TagDetections
    from services.common.cli_session import cli_node
    from services.task_cli.stack import Stack, StackConfig

    photos: list[tuple[str, np.ndarray, list]] = []
    sw = REALDATA / "apriltag-swarmathon"
    for txt in sorted(p for p in sw.glob("*.txt") if p.name.lower() != "readme.txt"):
        photos.append(("swarmathon", _gray(txt.with_suffix(".jpg")), read_swarmathon(txt)))
    vp = REALDATA / "visp" / "AprilTag.png"
    if vp.exists():
        ref = read_visp_detections(REALDATA / "visp" / "ground_truth_detection.txt", row_first=True)
        photos.append(("visp_photo", _gray(vp), sorted(ref.items())))
    if not photos:
        return {"skipped": "no ../shared/realdata"}
    res: dict = {}
    with Stack(StackConfig(services=("detector",), log_level="WARNING")) as stack, \
            cli_node(stack.settings_for(stack.config.robot, "camera"), "bench-detector") as node:
        sub = node.subscriber(node.keys.tags, TagDetections, depth=64)
        pub = node.publisher(node.keys.camera_image, Image, reliable=True)
        for seq, (kind, img, ref) in enumerate(photos):
            h, w = img.shape
            msg = Image(header=Header(stamp=seq * 10.0, seq=seq * 10, frame_id="camera_optical"),
                        width=w, height=h, data=img.tobytes())
            got = None
            deadline = time.monotonic() + timeout_s
            while got is None and time.monotonic() < deadline:
                pub.put(msg)
                t_end = time.monotonic() + 1.0
                while time.monotonic() < t_end:
                    m = sub.recv(timeout=0.1)
                    if m is not None and m.header.seq == seq * 10:
                        got = m
                        break
            if got is None:
                raise RuntimeError(f"no tags message from the detector service for photo {seq}")
            m_, _e = match_reference(ref, got.detections)
            r = res.setdefault(kind, {"matched": 0, "reference": 0, "extra": 0})
            r["matched"] += m_
            r["reference"] += len(ref)
            r["extra"] += len(got.detections) - m_
    return res


def real_matched(r: dict) -> int:
    """Reference tags matched over all real photos (the recall figure the target compares)."""
    return sum(r[k]["matched"] for k in ("swarmathon", "visp_photo") if k in r)


def detector_at(rev: str) -> object:
    """A default ``Detector`` of git revision ``rev``: its services/ and schemas/ extracted to a
    temporary directory and imported under their own names, the detector BUILT there (the backend
    registry loads its module at creation: built after the current modules are put back, the old
    class got the current backend), then the current modules put back."""
    tmp = Path(tempfile.mkdtemp(prefix="detector-at-"))
    arch = subprocess.run(["git", "-C", str(REPO), "archive", rev, "services", "schemas"],
                          check=True, capture_output=True).stdout
    with tarfile.open(fileobj=io.BytesIO(arch)) as tf:
        tf.extractall(tmp, filter="data")
    ours = ("services", "schemas")
    saved = {k: sys.modules.pop(k) for k in list(sys.modules) if k.split(".")[0] in ours}
    sys.path.insert(0, str(tmp))
    try:
        mod = importlib.import_module("services.detector.detect")
        if not str(mod.__file__).startswith(str(tmp)):
            raise RuntimeError(f"--against {rev}: imported {mod.__file__}, not the extracted copy")
        det = mod.Detector()
        backend_file = sys.modules[type(det._backend).__module__].__file__
        if not str(backend_file).startswith(str(tmp)):
            raise RuntimeError(f"--against {rev}: its backend came from {backend_file}")
        return det
    finally:
        sys.path.remove(str(tmp))
        for k in [k for k in sys.modules if k.split(".")[0] in ours]:
            del sys.modules[k]
        sys.modules.update(saved)


def bench_against(rev: str, old: object, scenes: list, free: list[np.ndarray], repeat: int) -> dict:
    """The default config of revision ``rev`` (``old``: :func:`detector_at`) against the working
    tree's, interleaved frame by frame on the synthetic set (thread CPU time, medians), their corner
    errors there, and whether every corner is bit-identical."""
    new = Detector()
    times = time_interleaved({"before": old, "after": new}, [sc.image for sc in scenes], repeat)
    acc = {k: bench_synthetic(d, scenes, free, times[k]) for k, d in (("before", old), ("after", new))}
    differ = 0
    for img in [sc.image for sc in scenes] + free:
        a, b = old.detect(img), new.detect(img)
        if [(d.id, corners_array(d).tobytes()) for d in a] != [(d.id, corners_array(d).tobytes()) for d in b]:
            differ += 1
    ms = {k: float(np.median(v)) for k, v in times.items()}
    return {"rev": rev, "ms_median_before": round(ms["before"], 3), "ms_median_after": round(ms["after"], 3),
            "fps_before": round(1000.0 / ms["before"], 1), "fps_after": round(1000.0 / ms["after"], 1),
            "speedup": round(ms["before"] / ms["after"], 3), "frames_with_different_corners": differ,
            "frames_compared": len(scenes) + len(free),
            **{f"corner_err_{q}_px_{k}": acc[k][f"corner_err_{q}_px"]
               for k in acc for q in ("median", "p95")}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--n", type=int, default=300, help="synthetic frames (default 300)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3, help="timing runs per frame, best kept (default 3)")
    ap.add_argument("--configs", default=DEFAULT_CONFIGS,
                    help=f"comma list of {', '.join(c.name for c in CONFIGS)} or 'all' "
                         f"(default: {DEFAULT_CONFIGS})")
    ap.add_argument("--low-n", type=int, default=20,
                    help="dim one-tag scenes per contrast and size (default 20; 0: none)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--no-rendered", action="store_true",
                    help="skip the simulator's frames (bias table, noise, tracking cost)")
    ap.add_argument("--no-service", action="store_true",
                    help="skip the real photos through the detector service (router + process)")
    ap.add_argument("--against", metavar="REV",
                    help="also time the default config of git revision REV side by side with the "
                         "working tree's (and count frames whose corners differ)")
    args = ap.parse_args(argv)

    cv2.setNumThreads(1)
    wanted = [c.name for c in CONFIGS] if args.configs == "all" else args.configs.split(",")
    unknown = set(wanted) - {c.name for c in CONFIGS}
    if unknown:
        ap.error(f"unknown configs: {', '.join(sorted(unknown))}")
    have_pupil = pupil_available()
    scenes, free = synthetic_set(args.n, args.seed)
    results: dict[str, dict] = {}
    skipped: list[str] = []
    dets: dict[str, Detector] = {}
    for cfg in CONFIGS:
        if cfg.name not in wanted:
            continue
        if cfg.needs_pupil and not have_pupil:
            skipped.append(cfg.name)
            continue
        dets[cfg.name] = cfg.make()
    times = time_interleaved(dets, [sc.image for sc in scenes], args.repeat)
    dim = low_contrast_set(args.low_n, args.seed) if args.low_n > 0 else []
    faint = low_contrast_set(args.low_n, args.seed, faint=True) if args.low_n > 0 else []
    for cfg in CONFIGS:
        if cfg.name in dets:
            det = dets[cfg.name]
            syn = bench_synthetic(det, scenes, free, times[cfg.name])
            results[cfg.name] = {"note": cfg.note, "synthetic": syn, "real": bench_real(det),
                                 "low_contrast": bench_low_contrast(det, dim) if dim else None,
                                 "faint": bench_low_contrast(det, faint) if faint else None}

    report: dict = {
        "machine": {"python": platform.python_version(), "opencv": cv2.__version__,
                    "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "threads": 1},
        "synthetic_frames": args.n, "seed": args.seed, "image": "640x480", "timing_repeat": args.repeat,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "pupil_apriltags": have_pupil, "skipped_configs": skipped, "configs": results,
    }
    if "opencv" in results:
        o = results["opencv"]
        t: dict = {"fps_median": o["synthetic"]["fps_median"], "fps_target": TARGET_FPS,
                   "fps_ok": o["synthetic"]["fps_median"] >= TARGET_FPS,
                   "corner_err_median_px": o["synthetic"]["corner_err_median_px"],
                   "corner_err_target_px": TARGET_MEDIAN_ERR,
                   "corner_err_ok": (o["synthetic"]["corner_err_median_px"] or 1e9) <= TARGET_MEDIAN_ERR}
        if o["low_contrast"]:
            t["low_contrast_recall"] = o["low_contrast"]["recall"]
            t["faint_recall"] = o["faint"]["recall"]
        if "pupil-d2" in results:
            t["real_matched"] = real_matched(o["real"])
            t["real_matched_pupil_default"] = real_matched(results["pupil-d2"]["real"])
            t["real_recall_ok"] = t["real_matched"] >= t["real_matched_pupil_default"]
        report["targets"] = t

    old_det = detector_at(args.against) if args.against else None
    if args.against:
        report["against"] = bench_against(args.against, old_det, scenes, free, args.repeat)
    side = {n: d for n, d in dets.items() if n in ("opencv", "pupil-d1")}  # ours vs AprilTag 3
    if not args.no_rendered:
        try:
            frames = render_frames()
            noisy = render_frames(noise_sigma=0.1, seed=args.seed)
        except Exception as exc:  # no EGL/OSMesa here
            report["rendered_skipped"] = repr(exc)
        else:
            report["rendered_bias"] = bench_rendered(side, frames)
            report["noise"] = bench_noise(side, noisy[::4], args.repeat)
            report["tracking"] = bench_tracking(frames, args.repeat)
            report["phase"] = bench_phase(dets["opencv"]) if "opencv" in dets else None
            if old_det is not None:
                report["phase_against"] = bench_phase(old_det)
    if not args.no_service and "opencv" in results:
        report["service_real"] = service_real_recall()
    if "targets" in report:
        t = report["targets"]
        t["fps_target_issue16"] = TARGET_FPS_16
        t["fps_ok_issue16"] = t["fps_median"] >= TARGET_FPS_16
        t["fps_target_issue24"] = TARGET_FPS_24
        t["fps_ok_issue24"] = t["fps_median"] >= TARGET_FPS_24
        if "pupil-d2" in results:  # AprilTag 3 at its default decimation, the same run
            t["fps_pupil_d2"] = results["pupil-d2"]["synthetic"]["fps_median"]
        rb = report.get("rendered_bias", {}).get("configs", {}).get("opencv")
        if rb:
            t["rendered_bias_mean_px"] = rb["mean_px"]
            t["rendered_bias_max_abs_cell_px"] = rb["max_abs_cell_px"]
            t["rendered_bias_ok"] = abs(rb["mean_px"]) <= TARGET_BIAS_PX
        nz = report.get("noise", {}).get("configs", {}).get("opencv")
        if nz:
            t["noise_ms_median"] = nz["ms_median"]
            t["noise_ms_ok"] = nz["ms_median"] < TARGET_NOISE_MS
        sr = report.get("service_real", {})
        if "swarmathon" in sr:
            t["service_swarmathon_matched"] = sr["swarmathon"]["matched"]
            t["service_swarmathon_ok"] = sr["swarmathon"]["matched"] >= TARGET_SWARMATHON
        if "visp_photo" in sr:
            t["service_visp_ok"] = sr["visp_photo"]["matched"] == sr["visp_photo"]["reference"]

    if args.json:
        print(json.dumps(report))
    else:
        print_table(report)
    return 0


def _frac(r: dict | None, extra: bool = False) -> str:
    if not r:
        return "-"
    return f"{r['matched']}/{r['reference']}" + (f"+{r['extra']}" if extra else "")


def _ok(flag: bool) -> str:
    return "ok" if flag else "MISSED"


def print_table(rep: dict) -> None:
    m = rep["machine"]
    print(f"AprilTag detector benchmark: {rep['synthetic_frames']} synthetic {rep['image']} frames "
          f"(seed {rep['seed']}), 1 thread, OpenCV {m['opencv']}, {m['cores']} cores, "
          f"load {rep['load_average_1min']}; time = thread CPU time, best of {rep['timing_repeat']} "
          f"per frame, interleaved")
    hdr = (f"{'config':<18} {'ms med':>7} {'ms p95':>7} {'fps':>6} {'recall':>7} {'err med':>8} "
           f"{'err p95':>8} {'false':>6} {'low c':>7} {'faint':>7} | {'swarm':>9} {'visp':>6} {'visp px':>8} "
           f"{'rendered':>8} {'pl tags':>7}")
    print(hdr)
    print("-" * len(hdr))
    for name, r in rep["configs"].items():
        s, real = r["synthetic"], r["real"]
        vp = real.get("visp_photo")
        vp_err = vp["corner_err_mean_px"] if vp and vp["corner_err_mean_px"] is not None else float("nan")
        false = s["false_detections"] + s["tag_free_false_detections"]
        lc, fa = r.get("low_contrast"), r.get("faint")
        low = f"{lc['recall']:.1%}" if lc else "-"
        fnt = f"{fa['recall']:.1%}" if fa else "-"
        print(f"{name:<18} {s['ms_median']:>7.2f} {s['ms_p95']:>7.2f} {s['fps_median']:>6.0f} "
              f"{s['recall']:>7.1%} {s['corner_err_median_px']:>8.3f} {s['corner_err_p95_px']:>8.3f} "
              f"{false:>6} {low:>7} {fnt:>7} | {_frac(real.get('swarmathon'), True):>9} {_frac(vp):>6} "
              f"{vp_err:>8.3f} {_frac(real.get('visp_rendered')):>8} "
              f"{real.get('pupil_labs_tags_reported', '-'):>7}")
    if rep["skipped_configs"]:
        print(f"skipped (pupil-apriltags not installed): {', '.join(rep['skipped_configs'])}")
    print("err = corner distance to the exact synthetic corners (px); false = false detections incl. "
          "tag-free frames;\nlow c = tags found on dim one-tag scenes (black to white 26, 31, 38 gray "
          "levels; 16-100 px); faint = the same tags in frames of full contrast;\nswarm = Swarmathon tags "
          "matched/reference+extra; visp px = mean corner distance to ViSP's reference;\n"
          "pl tags = tags reported on the pupil-labs photos (no truth)")
    t = rep.get("targets")
    if t:
        line = (f"targets: {t['fps_median']:.0f} fps (>= {t['fps_target']:.0f}: {_ok(t['fps_ok'])}), "
                f"median corner error {t['corner_err_median_px']:.3f} px "
                f"(<= {t['corner_err_target_px']}: {_ok(t['corner_err_ok'])})")
        if "real_recall_ok" in t:
            line += (f", real tags matched {t['real_matched']} vs pupil default "
                     f"{t['real_matched_pupil_default']} ({_ok(t['real_recall_ok'])})")
        if "low_contrast_recall" in t:
            line += f", dim tags found {t['low_contrast_recall']:.1%}, faint ones {t['faint_recall']:.1%}"
        print(line)
    rb = rep.get("rendered_bias")
    if rb:
        print(f"\nmean radial corner bias on the simulator's frames (px, > 0 = outward), "
              f"{rb['frames']} frames, depth (m) x yaw (deg):")
        for name, r in rb["configs"].items():
            print(f"  {name}: mean {r['mean_px']:+.4f}, max |cell| {r['max_abs_cell_px']:.4f}, "
                  f"missed {r['missed']}")
            print("    depth " + " ".join(f"{y:>7}" for y in rb["yaws_deg"]))
            for z, row in zip(rb["depths_m"], r["table_px"], strict=True):
                print(f"    {z:5.1f} " + " ".join("      -" if v is None else f"{v:+7.3f}" for v in row))
    against = f"--against {rep.get('against', {}).get('rev')}"
    for key, who in (("phase_against", against), ("phase", "opencv")):
        ph = rep.get(key)
        if not ph:
            continue
        print(f"\nworst |radial corner bias| over {ph['steps']} sub-pixel positions (px), {who}, "
              f"depth (m) x yaw (deg), by sim camera:")
        for ss, table in ph["worst_px"].items():
            worst = max(max(row) for row in table)
            print(f"  supersample {ss} ({'point-sampled' if ss == '1' else 'pixel area'}): worst {worst:.3f}")
            print("    depth " + " ".join(f"{y:>6g}" for y in ph["yaws_deg"]))
            for z, row in zip(ph["depths_m"], table, strict=True):
                print(f"    {z:5.1f} " + " ".join(f"{v:>6.3f}" for v in row))
    nz = rep.get("noise")
    if nz:
        print("noise sigma 0.1 renders: " + ", ".join(
            f"{n} {r['ms_median']:.2f} ms, missed {r['missed']}/{r['frames']}, "
            f"err med {r['corner_err_median_px']}" for n, r in nz["configs"].items()))
    tr = rep.get("tracking")
    if tr:
        print("tracking cost (ms per frame, mean/median): " + ", ".join(
            f"{n} {r['ms_mean']:.2f}/{r['ms_median']:.2f}" for n, r in tr.items()))
    sr = rep.get("service_real")
    if sr:
        print("real photos through the detector service: " + ", ".join(
            f"{k} {v['matched']}/{v['reference']}+{v['extra']}"
            for k, v in sr.items() if isinstance(v, dict)))
    t = rep.get("targets", {})
    if "fps_ok_issue16" in t:
        print(f"issue 16 targets: fps {t['fps_median']:.0f} (>= {t['fps_target_issue16']:.0f}: "
              f"{_ok(t['fps_ok_issue16'])})"
              + (f", bias mean {t['rendered_bias_mean_px']:+.4f} px ({_ok(t['rendered_bias_ok'])})"
                 if "rendered_bias_ok" in t else "")
              + (f", noise {t['noise_ms_median']:.2f} ms ({_ok(t['noise_ms_ok'])})"
                 if "noise_ms_ok" in t else "")
              + (f", service Swarmathon {t['service_swarmathon_matched']}/47 "
                 f"({_ok(t['service_swarmathon_ok'])})" if "service_swarmathon_ok" in t else "")
              + (f", ViSP {_ok(t['service_visp_ok'])}" if "service_visp_ok" in t else ""))
    if "fps_ok_issue24" in t:
        print(f"issue 24 target: fps {t['fps_median']:.0f} (>= {t['fps_target_issue24']:.0f}: "
              f"{_ok(t['fps_ok_issue24'])})"
              + (f"; pupil-d2 {t['fps_pupil_d2']:.0f} in the same run "
                 f"(x{t['fps_median'] / t['fps_pupil_d2']:.2f})" if t.get("fps_pupil_d2") else ""))
    if "against" in rep:
        g = rep["against"]
        print(f"\nagainst {g['rev']} (default config, interleaved): {g['ms_median_before']} -> "
              f"{g['ms_median_after']} ms a frame ({g['fps_before']} -> {g['fps_after']} frames/s, "
              f"x{g['speedup']}); frames with different corners: {g['frames_with_different_corners']} "
              f"of {g['frames_compared']}; synthetic corner error median {g['corner_err_median_px_before']} "
              f"-> {g['corner_err_median_px_after']} px, p95 {g['corner_err_p95_px_before']} -> "
              f"{g['corner_err_p95_px_after']} px")


if __name__ == "__main__":
    raise SystemExit(main())
