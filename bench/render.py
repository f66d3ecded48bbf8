"""Cost of the simulator's camera models: ms a frame, point-sampled vs pixel-area (supersample 2)
over the whole frame vs in the tags' windows only, side by side at several depths.

    .venv/bin/python bench/render.py                 # table
    .venv/bin/python bench/render.py --json          # one JSON object

Each frame is timed as the calling thread's CPU time (``time.thread_time``) of ``Simulator.render``
with Mesa's llvmpipe rasterizing in that same thread (``LP_NUM_THREADS=0``, set before GL starts):
on a loaded box the wall time measures the other processes, and with llvmpipe's own worker threads
the caller's CPU time misses the rasterization. Medians over the poses of each depth (yaw and
lateral offset vary), the cameras interleaved pose by pose. ``area tags`` skips the point-sampled
pass when the view is ground and tags only (services/sim/render.py); ``tags+pass`` is the same
camera rendering that pass anyway (``Simulator(skip_ground_pass=False)``, the same pixels): the
column ``pass/skip`` is what skipping it saves.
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
           "area_tags": CameraConfig()}  # the default camera: 2x2 points a pixel, around the tags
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
                         "area_tags_pass_over_area_tags": round(med[AREA_TAGS_PASS] / med["area_tags"], 2)})
    finally:
        for sim in sims.values():
            sim.close()
    return {"image": "640x480", "repeat": repeat, "load_average_1min": round(os.getloadavg()[0], 2),
            "lp_num_threads": os.environ.get("LP_NUM_THREADS"), "depths": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    ap.add_argument("--repeat", type=int, default=3, help="renders per pose, best kept (default 3)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    rep = run(args.repeat)
    if args.json:
        print(json.dumps(rep))
        return 0
    print(f"sim camera render cost, {rep['image']}, thread CPU ms a frame (llvmpipe in-thread), median of "
          f"{len(YAWS) * len(OFFSETS)} poses per depth, load {rep['load_average_1min']}")
    print(f"{'depth m':>7} {'point':>7} {'area frame':>10} {'area tags':>9} {'tags+pass':>9} "
          f"{'frame/point':>11} {'tags/point':>10} {'frame/tags':>10} {'pass/skip':>9}")
    for r in rep["depths"]:
        m = r["ms_median"]
        print(f"{r['depth_m']:>7.1f} {m['point']:>7.2f} {m['area_frame']:>10.2f} {m['area_tags']:>9.2f} "
              f"{m[AREA_TAGS_PASS]:>9.2f} {r['area_frame_over_point']:>11.2f} "
              f"{r['area_tags_over_point']:>10.2f} {r['area_frame_over_area_tags']:>10.2f} "
              f"{r['area_tags_pass_over_area_tags']:>9.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
