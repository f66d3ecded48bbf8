"""The same lockstep sweep flown three ways in one run: a plain loop (one stack, no Ray), Ray with
1 worker, Ray with 2 workers. Prints the speedup of 2 workers over 1 (issue 25's target: >= 1.7x
on 2 cores) and Ray's per-flight overhead against the plain loop, and, to tell the code from the
machine: the CPU seconds one flight costs per process (the same in every run when only the cores
it got changed), how many cores one flight keeps busy, Ray's own daemons' CPU, how much of the
machine the other jobs took meanwhile (``/proc/stat`` busy minus ours), and the load average.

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

from services.task_cli.sweep import cpu  # noqa: E402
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


def ray_daemons() -> list[tuple[str, int]]:
    """Ray's own processes by pid; the actors that fly are taken out afterwards (their pids are in
    the records)."""
    from services.task_cli.sweep.pool import ray_pids

    return [(str(p), p) for p in ray_pids()]


def measured(run) -> dict:  # noqa: ANN001 - a callable returning the records
    """Run ``run()`` and return its records with the wall time, the machine's busy CPU seconds and
    Ray's daemons' CPU seconds over it."""
    daemons0 = cpu.snapshot(ray_daemons())
    me0 = cpu.cpu_s(os.getpid()) or 0.0  # this process: the loop's flights, or Ray's driver
    busy0, total0 = cpu.machine_cpu_s()
    t0 = time.monotonic()
    recs = run()
    wall = time.monotonic() - t0
    busy1, total1 = cpu.machine_cpu_s()
    me = (cpu.cpu_s(os.getpid()) or 0.0) - me0
    flyers = {str(r["worker_pid"]) for r in recs}
    daemons = {k: v for k, v in cpu.delta(daemons0, cpu.snapshot(ray_daemons())).items() if k not in flyers}
    return {"wall_s": wall, "records": recs, "machine_busy_cpu_s": busy1 - busy0,
            "machine_cpu_s": total1 - total0, "ray_daemons_cpu_s": sum(daemons.values()), "driver_cpu_s": me}


def plain_loop(flights: list) -> list[dict]:
    """The flights one after another on one stack in this process: the baseline without Ray."""
    from services.task_cli.sweep.worker import FlightWorker

    w = FlightWorker()
    try:
        return [w.fly(f.model_dump(mode="json")) for f in flights]
    finally:
        w.close()


def on_ray(flights: list, workers: int) -> list[dict]:
    from services.task_cli.sweep.run import run_flights

    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as d:
        return run_flights(flights, Path(d), workers=workers, progress=False).records


def figures(m: dict, workers: int) -> dict:
    """Per-flight medians of one run, and where its machine time went."""
    recs = [r for r in m["records"] if r.get("cpu_s")]
    per_proc: dict[str, list[float]] = {}
    for r in recs:
        for k, v in r["cpu_s"].items():
            per_proc.setdefault(k, []).append(v)
    ours = sum(sum(r["cpu_s"].values()) for r in recs)
    starts = [r["stack_start_s"] for r in m["records"] if r.get("stack_start_s") is not None]
    start_cpu = sum(r.get("stack_start_cpu_s") or 0.0 for r in m["records"])
    # the driver (this process) flew the loop itself: its CPU is in the records' "worker" already
    driver = 0.0 if workers == 0 else m["driver_cpu_s"]
    med = statistics.median
    return {
        "workers": workers,
        "wall_s": m["wall_s"],
        "flights": len(m["records"]),
        "succeeded": sum(r["status"] == "SUCCEEDED" for r in m["records"]),
        "flight_wall_median_s": med(r["wall_s"] for r in recs),
        "fly_wall_median_s": med(r["fly_wall_s"] for r in recs),  # reset to the end of the hold
        "cpu_s_per_flight_median": med(sum(r["cpu_s"].values()) for r in recs),
        "cpu_s_per_flight_by_process_median": {k: med(v) for k, v in sorted(per_proc.items())},
        # CPU s over wall s of one flight: cores it kept busy (a lockstep chain: about one, when it gets one)
        "cores_per_flight_median": med(sum(r["cpu_s"].values()) / r["fly_wall_s"] for r in recs),
        "stack_starts": len(starts),
        "stack_start_median_s": med(starts) if starts else None,
        "stack_starts_cpu_s": start_cpu,
        "flights_cpu_s": ours,
        "ray_daemons_cpu_s": m["ray_daemons_cpu_s"],
        "driver_cpu_s": driver,
        "machine_busy_cpu_s": m["machine_busy_cpu_s"],
        # the machine's busy CPU s, less ours: the other jobs on the box
        "others_cpu_s": m["machine_busy_cpu_s"] - ours - start_cpu - m["ray_daemons_cpu_s"] - driver,
        "machine_cpu_s": m["machine_cpu_s"],
    }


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
    loop = measured(lambda: plain_loop(flights))
    log(f"plain loop (1 stack, no Ray): {loop['wall_s']:.1f} s")
    from services.task_cli.sweep.pool import init_ray, shutdown

    t0 = time.monotonic()
    init_ray(2)
    t_init = time.monotonic() - t0
    log(f"ray.init (local, loopback): {t_init:.1f} s")
    try:
        one = measured(lambda: on_ray(flights, 1))
        log(f"Ray, 1 worker: {one['wall_s']:.1f} s")
        two = measured(lambda: on_ray(flights, 2))
        log(f"Ray, 2 workers: {two['wall_s']:.1f} s")
    finally:
        shutdown()
    load1 = os.getloadavg()
    n = len(flights)
    by_id = {r["id"]: r for r in two["records"]}
    differ = [{"id": a["id"], **{f"{k}_{run}": (r.get(k) if k in r else (r.get("ground_truth") or {}).get(k))
                                 for run, r in (("loop", a), ("ray2", by_id[a["id"]]))
                                 for k in ("lockstep_misses", "settling_time_s", "worker_pid")}}
              for a in loop["records"] if a["id"] in by_id and not same_flight(a, by_id[a["id"]])]
    same = len(flights) - len(differ)
    runs = {"loop": figures(loop, 0), "ray_1": figures(one, 1), "ray_2": figures(two, 2)}
    t_loop, t1, t2 = loop["wall_s"], one["wall_s"], two["wall_s"]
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
        "cpu_s_per_flight_2_over_1": runs["ray_2"]["cpu_s_per_flight_median"]
        / runs["ray_1"]["cpu_s_per_flight_median"],
        "runs": runs,
        "same_flight_loop_vs_ray2": same,
        "differ_loop_vs_ray2": differ,  # with the sim's lockstep misses of each (a miss: not re-flyable)
        "lockstep_misses": {r: sum(x.get("lockstep_misses") or 0 for x in m["records"])
                            for r, m in (("loop", loop), ("ray_1", one), ("ray_2", two))},
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"\n{n} flights, wall s: loop {t_loop:.1f}, Ray 1 worker {t1:.1f}, Ray 2 workers {t2:.1f} "
          f"(ray.init {t_init:.1f} s not included)")
    print(f"speedup 2 workers / 1 worker: {out['speedup_2_over_1']:.2f}x (target >= 1.7x); "
          f"2 workers / plain loop: {out['speedup_2_over_loop']:.2f}x")
    print(f"Ray overhead per flight against the loop: {out['ray_overhead_per_flight_s']:+.2f} s")
    print("\nper flight (medians) | loop | Ray 1 | Ray 2")
    rows = [("wall s (record)", "flight_wall_median_s"), ("wall s (reset..hold)", "fly_wall_median_s"),
            ("CPU s, all processes", "cpu_s_per_flight_median"), ("cores busy", "cores_per_flight_median")]
    for label, key in rows:
        print(f"{label} | " + " | ".join(f"{runs[r][key]:.2f}" for r in runs))
    for proc in runs["loop"]["cpu_s_per_flight_by_process_median"]:
        by = [runs[r]["cpu_s_per_flight_by_process_median"].get(proc, 0.0) for r in runs]
        print(f"CPU s {proc} | " + " | ".join(f"{v:.2f}" for v in by))
    print("\nthe whole run, CPU s | loop | Ray 1 | Ray 2")
    for label, key in (("flights (ours)", "flights_cpu_s"), ("stack starts (ours)", "stack_starts_cpu_s"),
                       ("Ray's driver (ours)", "driver_cpu_s"), ("Ray's daemons", "ray_daemons_cpu_s"),
                       ("other jobs on the box", "others_cpu_s"), ("machine busy", "machine_busy_cpu_s"),
                       ("machine (cores x wall)", "machine_cpu_s")):
        print(f"{label} | " + " | ".join(f"{runs[r][key]:.0f}" for r in runs))
    starts = [f"{r} {v['stack_starts']} (median {v['stack_start_median_s'] or 0:.1f} s)"
              for r, v in runs.items()]
    print("stack starts: " + ", ".join(starts))
    print(f"the same flight (iterations, settling, errors) in the loop and on 2 workers: {same} of {n}; "
          f"sim lockstep misses: {out['lockstep_misses']}")
    for d in differ:
        print(f"  differs: {d}")
    print(f"load average before {load0[0]:.2f}, after {load1[0]:.2f} (1 min) on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
