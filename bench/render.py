"""Cost of the simulator's camera models: ms a frame, point-sampled vs pixel-area (supersample 2)
over the whole frame vs in the tags' windows only, rendered by GL or drawn without it, side by side
at several depths; with ``--accuracy``, the detector's corners on the GL and the drawn windows.

    .venv/bin/python bench/render.py                 # table
    .venv/bin/python bench/render.py --accuracy      # and the corner table
    .venv/bin/python bench/render.py --json          # one JSON object

Each frame is timed as the calling thread's CPU time (``time.thread_time``) of ``Simulator.render``
with Mesa's llvmpipe rasterizing in that same thread (``LP_NUM_THREADS=0``, set before GL starts):
on a loaded box the wall time measures the other processes, and with llvmpipe's own worker threads
the caller's CPU time misses the rasterization. Medians over the poses of each depth (yaw and
lateral offset vary), the cameras interleaved pose by pose. ``area tags`` skips the point-sampled
pass when the view is ground and tags only (services/sim/render.py); ``tags+pass`` is the same
camera rendering that pass anyway (``Simulator(skip_ground_pass=False)``, the same pixels): the
column ``pass/skip`` is what skipping it saves. ``drawn`` is the default camera: the same windows
drawn without GL when the view is ground and tags only (services/sim/tag_drawing.py, 4 x 4 points a
pixel); ``GL tags`` is that camera with ``draw_tags=False`` (GL renders the windows at 2 x 2).

``--accuracy``: tag 0 at each depth and yaw, 6 sub-pixel positions each, detected by the default
detector on the GL windows and on the drawn ones: the worst radial corner bias (px, the mean signed
distance of the corners from the tag's centre against the true projection's) and the largest
corner error (px) per yaw, over the depths.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("LP_NUM_THREADS", "0")
os.environ.setdefault("MUJOCO_GL", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from services.sim.camera import CameraConfig  # noqa: E402
from services.sim.simulator import Simulator  # noqa: E402
from services.sim.world import TAG_TOP_Z  # noqa: E402

CAMERAS = {"point": CameraConfig(supersample=1),
           "area_frame": CameraConfig(supersample=2, supersample_tags=False),
           "area_tags": CameraConfig(draw_tags=False),  # 2x2 points a pixel around the tags, by GL
           "drawn": CameraConfig()}  # the default camera: the same windows drawn, 4x4 points
# the tags-only camera as it was before its ground-only frames (services/sim/render.py): the
# point-sampled pass rendered every frame; the same pixels
AREA_TAGS_PASS = "area_tags_pass"
DEPTHS = (0.5, 1.0, 1.5, 2.0, 2.5)  # m above the tag
YAWS = (0.0, 17.0, 45.0, 80.0)  # deg
OFFSETS = (0.0, 0.15)  # m, lateral (x = y)


def run(repeat: int) -> dict:
    sims = {k: Simulator(camera=c) for k, c in CAMERAS.items()}
    sims[AREA_TAGS_PASS] = Simulator(camera=CAMERAS["area_tags"], skip_ground_pass=False)
    try:
        rows = []
        for z in DEPTHS:
            ms: dict[str, list[float]] = {k: [] for k in sims}
            for yaw in YAWS:
                for off in OFFSETS:
                    for k, sim in sims.items():
                        sim.reset(off, off, TAG_TOP_Z + z - sim.camera.mount_z, math.radians(yaw))
                        sim.render()  # warm
                        best = math.inf
                        for _ in range(repeat):
                            t0 = time.thread_time()
                            sim.render()
                            best = min(best, time.thread_time() - t0)
                        ms[k].append(best * 1e3)
            med = {k: round(float(np.median(v)), 2) for k, v in ms.items()}
            rows.append({"depth_m": z, "ms_median": med,
                         "area_frame_over_point": round(med["area_frame"] / med["point"], 2),
                         "area_tags_over_point": round(med["area_tags"] / med["point"], 2),
                         "area_frame_over_area_tags": round(med["area_frame"] / med["area_tags"], 2),
                         "area_tags_pass_over_area_tags": round(med[AREA_TAGS_PASS] / med["area_tags"], 2),
                         "area_tags_over_drawn": round(med["area_tags"] / med["drawn"], 2)})
    finally:
        for sim in sims.values():
            sim.close()
    return {"image": "640x480", "repeat": repeat, "load_average_1min": round(os.getloadavg()[0], 2),
            "lp_num_threads": os.environ.get("LP_NUM_THREADS"), "depths": rows}


ACC_YAWS = (0.0, 1.0, 17.0, 45.0, 80.0)  # deg
ACC_STEPS = 6  # sub-pixel positions per depth and yaw


def accuracy() -> dict:
    """The detector's corners on tag 0 rendered by the GL windows and drawn (see the docstring)."""
    sys.path.insert(0, str(REPO / "bench"))
    from detector import radial_bias  # bench/detector.py's definition

    from services.detector.detect import Detector, corners_array

    det = Detector()
    cams = {"gl_tags": CAMERAS["area_tags"], "drawn": CAMERAS["drawn"]}
    out: dict = {"depths_m": list(DEPTHS), "yaws_deg": list(ACC_YAWS), "steps": ACC_STEPS, "cameras": {}}
    for name, cam in cams.items():
        bias = {y: 0.0 for y in ACC_YAWS}
        err = {y: 0.0 for y in ACC_YAWS}
        missed = 0
        with Simulator(camera=cam) as sim:
            corners_w = np.array(sim.world.tag(0).corners_world())
            for z in DEPTHS:
                for yaw in ACC_YAWS:
                    for k in range(ACC_STEPS):
                        dx = k * 0.25 / sim.cam.fx * z + 0.0003 * k  # a quarter pixel a step
                        sim.reset(dx, 0.6 * dx, TAG_TOP_Z + z - sim.camera.mount_z, math.radians(yaw))
                        img = sim.render()
                        p, r = sim.body_pose()
                        truth = sim.cam.project(corners_w, r, p)
                        d0 = [d for d in det.detect(img) if d.id == 0]
                        if not d0:
                            missed += 1
                            continue
                        c = corners_array(d0[0])
                        bias[yaw] = max(bias[yaw], abs(radial_bias(c, truth)))
                        err[yaw] = max(err[yaw], float(np.linalg.norm(c - truth, axis=1).max()))
        out["cameras"][name] = {"worst_bias_px": [round(bias[y], 4) for y in ACC_YAWS],
                                "max_corner_err_px": [round(err[y], 4) for y in ACC_YAWS], "missed": missed}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeat", type=int, default=3, help="renders per pose, best kept (default 3)")
    ap.add_argument("--accuracy", action="store_true", help="also the corner table (about 1 min)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rep = run(args.repeat)
    if args.accuracy:
        rep["accuracy"] = accuracy()
    if args.json:
        print(json.dumps(rep))
        return 0
    print(f"sim camera render cost, {rep['image']}, thread CPU ms a frame (llvmpipe in-thread), median of "
          f"{len(YAWS) * len(OFFSETS)} poses per depth, load {rep['load_average_1min']}")
    print(f"{'depth m':>7} {'point':>7} {'area frame':>10} {'GL tags':>9} {'tags+pass':>9} {'drawn':>7} "
          f"{'frame/point':>11} {'tags/point':>10} {'frame/tags':>10} {'pass/skip':>9} {'GL/drawn':>8}")
    for r in rep["depths"]:
        m = r["ms_median"]
        print(f"{r['depth_m']:>7.1f} {m['point']:>7.2f} {m['area_frame']:>10.2f} {m['area_tags']:>9.2f} "
              f"{m[AREA_TAGS_PASS]:>9.2f} {m['drawn']:>7.2f} {r['area_frame_over_point']:>11.2f} "
              f"{r['area_tags_over_point']:>10.2f} {r['area_frame_over_area_tags']:>10.2f} "
              f"{r['area_tags_pass_over_area_tags']:>9.2f} {r['area_tags_over_drawn']:>8.2f}")
    acc = rep.get("accuracy")
    if acc:
        print(f"\ntag 0 at {acc['depths_m']} m, {acc['steps']} sub-pixel positions each: worst |radial "
              "corner bias| / largest corner error, px, over the depths")
        print(f"{'yaw deg':>8} " + " ".join(f"{n:>17}" for n in acc["cameras"]))
        for i, y in enumerate(acc["yaws_deg"]):
            cells = [f"{c['worst_bias_px'][i]:.4f} / {c['max_corner_err_px'][i]:.4f}"
                     for c in acc["cameras"].values()]
            print(f"{y:>8.0f} " + " ".join(f"{c:>17}" for c in cells))
        print("missed: " + ", ".join(f"{n} {c['missed']}" for n, c in acc["cameras"].items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
