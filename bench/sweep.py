"""The same lockstep sweep flown three ways in one run: a plain loop (one stack, no Ray), Ray with
1 worker, Ray with 2 workers. Prints the speedup of 2 workers over 1 (issue 25's target: >= 1.7x
on 2 cores) and Ray's per-flight overhead against the plain loop, and the machine's load average
before and after (other jobs on the cores change every figure).

    python bench/sweep.py               # 40 short flights
    python bench/sweep.py --flights 10 --json

Wall seconds throughout (the flights themselves are lockstep, so identical in all three runs).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.task_cli.sweep.spec import SweepSpec, expand  # noqa: E402

# Short flights: starts close above tag 0, goals 1-1.2 m above it (a few sim s each).
SPEC = {
    "name": "bench",
    "random": {"count": 40, "altitude_m": [1.0, 1.3], "radius": [0.0, 0.15], "yaw_deg": [-15, 15],
               "depth_m": [1.0, 1.2], "offset_m": [0.0, 0.05], "goal_yaw_deg": [-10, 10]},
    "timeout_s": 20.0,
    "hold_s": 1.0,
}


def same_flight(a: dict, b: dict) -> bool:
    """The same frames served and the same ground-truth figures (to 1e-9: an episode's sim clock
    starts where the last one ended, so time differences can differ in the last float digit)."""
    ga, gb = a.get("ground_truth"), b.get("ground_truth")
    if not ga or not gb or a["status"] != b["status"] or (a["result"] or {}).get("iterations") != \
            (b["result"] or {}).get("iterations"):
        return False
    keys = ("settling_time_s", "final_position_error_mm", "rest_position_error_mm")
    return all((ga[k] is None and gb[k] is None) or (ga[k] is not None and gb[k] is not None
                                                     and abs(ga[k] - gb[k]) < 1e-9) for k in keys)


def plain_loop(flights: list) -> tuple[float, list[dict]]:
    """The flights one after another on one stack in this process: the baseline without Ray."""
    from services.task_cli.sweep.worker import FlightWorker

    w = FlightWorker()
    t0 = time.monotonic()
    try:
        recs = [w.fly(f.model_dump(mode="json")) for f in flights]
    finally:
        w.close()
    return time.monotonic() - t0, recs


def on_ray(flights: list, workers: int) -> tuple[float, list[dict]]:
    from services.task_cli.sweep.run import run_flights

    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as d:
        t0 = time.monotonic()
        out = run_flights(flights, Path(d), workers=workers, progress=False)
        return time.monotonic() - t0, out.records


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flights", type=int, default=40)
    ap.add_argument("--json", action="store_true", help="print one JSON object at the end")
    args = ap.parse_args()
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    spec = SweepSpec.model_validate({**SPEC, "random": {**SPEC["random"], "count": args.flights}})
    flights = expand(spec)
    load0 = os.getloadavg()
    log(f"{len(flights)} flights; load average before: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} "
        f"on {os.cpu_count()} cores")
    t_loop, loop_recs = plain_loop(flights)
    log(f"plain loop (1 stack, no Ray): {t_loop:.1f} s")
    from services.task_cli.sweep.pool import init_ray, shutdown

    t0 = time.monotonic()
    init_ray(2)
    t_init = time.monotonic() - t0
    log(f"ray.init (local, loopback): {t_init:.1f} s")
    try:
        t1, recs1 = on_ray(flights, 1)
        log(f"Ray, 1 worker: {t1:.1f} s")
        t2, recs2 = on_ray(flights, 2)
        log(f"Ray, 2 workers: {t2:.1f} s")
    finally:
        shutdown()
    load1 = os.getloadavg()
    n = len(flights)
    same = sum(1 for a in loop_recs for b in recs2 if a["id"] == b["id"] and same_flight(a, b))
    out = {
        "flights": n,
        "cores": os.cpu_count(),
        "load_before": load0,
        "load_after": load1,
        "ray_init_s": t_init,
        "plain_loop_s": t_loop,
        "ray_1_worker_s": t1,
        "ray_2_workers_s": t2,
        "speedup_2_over_1": t1 / t2,
        "speedup_2_over_loop": t_loop / t2,
        "ray_overhead_per_flight_s": (t1 - t_loop) / n,
        "flight_wall_median_s": {"loop": statistics.median(r["wall_s"] for r in loop_recs),
                                 "ray_1": statistics.median(r["wall_s"] for r in recs1 if r["wall_s"]),
                                 "ray_2": statistics.median(r["wall_s"] for r in recs2 if r["wall_s"])},
        "succeeded": {"loop": sum(r["status"] == "SUCCEEDED" for r in loop_recs),
                      "ray_1": sum(r["status"] == "SUCCEEDED" for r in recs1),
                      "ray_2": sum(r["status"] == "SUCCEEDED" for r in recs2)},
        "same_flight_loop_vs_ray2": same,
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"\n{n} flights, wall s: loop {t_loop:.1f}, Ray 1 worker {t1:.1f}, Ray 2 workers {t2:.1f} "
          f"(ray.init {t_init:.1f} s not included)")
    print(f"speedup 2 workers / 1 worker: {out['speedup_2_over_1']:.2f}x (target >= 1.7x); "
          f"2 workers / plain loop: {out['speedup_2_over_loop']:.2f}x")
    med = out["flight_wall_median_s"]
    print(f"Ray overhead per flight against the loop: {out['ray_overhead_per_flight_s']:+.2f} s "
          f"(flight wall median: loop {med['loop']:.2f} s, Ray 1 {med['ray_1']:.2f} s, "
          f"Ray 2 {med['ray_2']:.2f} s)")
    print(f"the same flight (iterations, settling, errors) in the loop and on 2 workers: {same} of {n}")
    print(f"load average before {load0[0]:.2f}, after {load1[0]:.2f} (1 min) on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
