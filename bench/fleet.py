"""A fleet flying at once, in realtime, on one router: what N robots cost this machine.

    python bench/fleet.py --robots 1,2,4          # one fresh fleet per N, table
    python bench/fleet.py --robots 2 --json
    python bench/fleet.py --robots 2,4,8 --shm-compare   # each N by TCP, then by shared memory
    python bench/fleet.py --robots 4,8 --imu-compare     # each N, then with the imu at frames only
    python bench/fleet.py --robots 2,4 --camera-compare  # each N with GL's tag windows, then drawn

Per N: `ibvs up --robots N` (robots fleet0..fleetN-1, each its own sim, detector, controller and
tag, camera at --rate Hz, 640x480), every robot reset to the thesis' large case (-0.9, -0.5, 2.0 m,
yaw 18 deg) over its own tag, then one goal each (1 m above the tag), all sent at once. Per robot:
status, settling (goal acceptance to SUCCEEDED, the controller's duration_s: sim s, = wall s in
realtime), camera frames missed (not answered within one frame period) and dropped by the sim's
loop over the flight window, and the camera-to-command loop latency p99 (the sim's own counter).
Host: CPU busy % of the whole machine (/proc/stat) and the fleet's own processes' CPU (cores) over
the window, and the CPU ms per camera frame of each kind of process (sims, detectors, controllers,
router). A fleet "holds" when every goal SUCCEEDED with no miss, no drop and p99 <= 20 ms.
The machine is shared: other load shows in the host CPU figure; rerun before concluding.

`--secure` also runs each N as `ibvs up --role onboard` (router with the TLS link, user/password
on every session, the access-control list on every message; docs/deploy.md), side by side with
the plain stack, so that the cost of the security layer shows as a ratio in one run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas import (  # noqa: E402
    Diagnostics,
    DiagnosticsRequest,
    Goal,
    Keys,
    Pose,
    ResetRequest,
    ResetResponse,
    Vector3,
)
from services.common.cli_session import cli_node  # noqa: E402
from services.common.protocol import ActionClient  # noqa: E402
from services.task_cli.stack import Stack, StackConfig  # noqa: E402

P99_LIMIT_MS = 20.0
START = ResetRequest(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18))  # the thesis' large case
TICK = os.sysconf("SC_CLK_TCK")


def host_cpu() -> tuple[float, float]:
    """(busy, total) jiffies of the whole machine."""
    f = [float(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = f[3] + (f[4] if len(f) > 4 else 0.0)
    return sum(f) - idle, sum(f)


def proc_cpu_s(pids: list[int]) -> float:
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (float(fields[11]) + float(fields[12])) / TICK  # utime + stime
        except (OSError, IndexError):
            pass
    return total


def fly_one(node, robot: str, tag: int, timeout_s: float, out: dict) -> None:
    client = ActionClient(node.session, Keys(robot))
    goal = Goal(tag_id=tag, pose=Pose(position=Vector3(z=1.0)), timeout_s=timeout_s)
    last = None
    for ev in client.send(goal, server_timeout=20):
        last = ev
    out["status"] = last.result.status if last and last.result else (last.kind if last else "none")
    out["settling_s"] = last.result.duration_s if last and last.result else None


def secure_settings(tmp: Path) -> dict:
    from services.common.certs import make_secrets

    root = make_secrets(tmp / "secrets", ("127.0.0.1",))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return {"role": "onboard", "secrets": root / "onboard", "link": f"tls/127.0.0.1:{port}"}


def run_fleet(n: int, rate: float, timeout_s: float, log, secure: bool = False, shm: bool = True,
              imu_rate: float | None = None, gl_tags: bool = False) -> dict:
    with tempfile.TemporaryDirectory(prefix="ibvs-fleet-") as tmp:
        extra = secure_settings(Path(tmp)) if secure else {}
        return _run_fleet(n, rate, timeout_s, log, extra, shm, imu_rate, gl_tags)


def _run_fleet(n: int, rate: float, timeout_s: float, log, extra: dict, shm: bool = True,
               imu_rate: float | None = None, gl_tags: bool = False) -> dict:
    imu = () if imu_rate is None else ("--imu-rate", f"{imu_rate:g}")  # None: the sim's default
    camera = ("--gl-tags",) if gl_tags else ()  # GL's tag windows instead of the drawn ones
    cfg = StackConfig(robots=n, robot="fleet", mode="realtime",
                      driver_args=("--camera-rate", str(rate), *imu, *camera), log_level="WARNING",
                      env={"IBVS_SHM": "1" if shm else "0"}, **extra)
    with Stack(cfg) as stack, cli_node(stack.settings, "bench", wait_s=10) as node:
        robots = stack.robot_names
        for robot in robots:
            r = node.call(Keys(robot).sim_reset, START, ResetResponse, timeout=10)
            assert r.ok, r.message
        time.sleep(1.0)  # settle after the resets

        def diag(robot: str) -> Diagnostics:
            return node.call(Keys(robot).diag("robot"), DiagnosticsRequest(), Diagnostics, timeout=10)

        d0 = {r: diag(r) for r in robots}
        pids = [c.proc.pid for c in stack.children]
        kinds = {c.proc.pid: c.name.split(".", 1)[0] for c in stack.children}  # sim, detector, ...
        k0 = {pid: proc_cpu_s([pid]) for pid in pids}
        c0, (b0, t0), w0 = proc_cpu_s(pids), host_cpu(), time.monotonic()
        results = {r: {} for r in robots}
        threads = [threading.Thread(target=fly_one, args=(node, r, i, timeout_s, results[r]), daemon=True)
                   for i, r in enumerate(robots)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout_s * 4 + 60)
        wall = time.monotonic() - w0
        c1, (b1, t1) = proc_cpu_s(pids), host_cpu()
        by_kind: dict[str, float] = {}
        for pid in pids:
            by_kind[kinds[pid]] = by_kind.get(kinds[pid], 0.0) + proc_cpu_s([pid]) - k0[pid]
        d1 = {r: diag(r) for r in robots}

    per_robot = []
    for r in robots:
        def dc(name: str, r: str = r) -> float:
            return d1[r].counters.get(name, 0.0) - d0[r].counters.get(name, 0.0)

        per_robot.append({"robot": r, **results[r], "frames": int(dc("frames_published")),
                          "misses": int(dc("misses")), "dropped": int(dc("frames_dropped")),
                          "loop_p99_ms": d1[r].counters.get("latency_ms_p99"),
                          "loop_p50_ms": d1[r].counters.get("latency_ms_p50")})
    p99s = [x["loop_p99_ms"] for x in per_robot if x["loop_p99_ms"] is not None]
    row = {
        "robots": n, "secure": bool(extra), "shm": shm, "imu_rate_hz": imu_rate, "gl_tags": gl_tags,
        "rate_hz": rate,
        "wall_s": wall,
        "succeeded": sum(x["status"] == "SUCCEEDED" for x in per_robot),
        "misses": sum(x["misses"] for x in per_robot), "dropped": sum(x["dropped"] for x in per_robot),
        "loop_p99_ms_max": max(p99s) if p99s else None,
        "settling_s_median": _median([x["settling_s"] for x in per_robot if x["settling_s"] is not None]),
        "host_cpu_busy_pct": 100.0 * (b1 - b0) / max(1.0, t1 - t0),
        "fleet_cpu_cores": (c1 - c0) / wall,
        "cpus": os.cpu_count(),
        "per_robot": per_robot,
    }
    row["fleet_cpu_cores_per_robot"] = row["fleet_cpu_cores"] / n
    # CPU per camera frame of one robot (its sim + detector + controller, plus its share of the
    # router): holds under contention, where the cores/robot figure only shows the share it got.
    frames = sum(x["frames"] for x in per_robot)
    row["cpu_ms_per_frame"] = 1e3 * (c1 - c0) / frames if frames else None
    # where it goes: each kind of process (all robots' sims, detectors, controllers; the router)
    row["cpu_ms_per_frame_by_process"] = {k: 1e3 * v / frames for k, v in by_kind.items()} if frames else {}
    # the N whose frames at `rate` would fill every core of an otherwise idle machine (an estimate)
    row["robots_filling_the_cpus_est"] = (os.cpu_count() or 1) / (row["cpu_ms_per_frame"] / 1e3 * rate) \
        if row["cpu_ms_per_frame"] else None
    row["holds"] = (row["succeeded"] == n and row["misses"] == 0 and row["dropped"] == 0
                    and row["loop_p99_ms_max"] is not None and row["loop_p99_ms_max"] <= P99_LIMIT_MS)
    log(f"  {_row_label(row)}: "
        f"{row['succeeded']}/{n} SUCCEEDED, "
        f"settling median {row['settling_s_median'] or 0:.2f} s, "
        f"misses {row['misses']}, dropped {row['dropped']}, "
        f"loop p99 max {row['loop_p99_ms_max'] or 0:.1f} ms, "
        f"fleet CPU {row['fleet_cpu_cores']:.2f} cores ({row['fleet_cpu_cores_per_robot']:.2f}/robot), "
        f"{row['cpu_ms_per_frame'] or 0:.1f} ms CPU per frame ("
        + ", ".join(f"{k} {v:.2f}" for k, v in row["cpu_ms_per_frame_by_process"].items()) + "), "
        f"host busy {row['host_cpu_busy_pct']:.0f}% of {row['cpus']} cores: "
        f"{'holds' if row['holds'] else 'does not hold'}")
    return row


def _row_label(row: dict) -> str:
    """``N=4 secure tcp imu at frames GL tags``: the fleet's size and what differs from the default
    stack (the log lines and the per-process summary)."""
    imu = "" if row["imu_rate_hz"] is None else f" {_imu_label(row['imu_rate_hz'])}"
    return (f"N={row['robots']}{' secure' if row['secure'] else ''}{'' if row['shm'] else ' tcp'}{imu}"
            f"{' GL tags' if row['gl_tags'] else ''}")


def _imu_label(imu_rate: float | None) -> str:
    """The sims' imu: None is their default, 0 only the samples at the frames."""
    return "imu 100 Hz" if imu_rate is None else f"imu {imu_rate:g} Hz" if imu_rate else "imu at frames"


def _median(xs: list[float]) -> float | None:
    xs = sorted(xs)
    if not xs:
        return None
    m = len(xs) // 2
    return xs[m] if len(xs) % 2 else (xs[m - 1] + xs[m]) / 2


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", default="1,2,4", help="fleet sizes, comma-separated")
    ap.add_argument("--rate", type=float, default=30.0, help="camera rate, Hz")
    ap.add_argument("--timeout", type=float, default=30.0, help="goal timeout, sim s")
    ap.add_argument("--secure", action="store_true", help="also each N as a secured onboard stack")
    ap.add_argument("--shm-compare", action="store_true",
                    help="also each N with frames by TCP (IBVS_SHM=0) before the default shared memory")
    ap.add_argument("--imu-compare", action="store_true",
                    help="also each N with the sims' imu at the frames only (ibvs sim --imu-rate 0: the "
                         "samples the controllers use), after the default 100 Hz")
    ap.add_argument("--camera-compare", action="store_true",
                    help="also each N with GL rendering the sims' tag windows (ibvs sim --gl-tags), before "
                         "the default camera, which draws them without GL")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    sizes = [int(x) for x in args.robots.split(",")]
    log(f"fleet in realtime, camera {args.rate:g} Hz 640x480, all goals at once (large case):")
    rows = []
    for n in sizes:
        if args.shm_compare:
            rows.append(run_fleet(n, args.rate, args.timeout, log, shm=False))
        if args.camera_compare:
            rows.append(run_fleet(n, args.rate, args.timeout, log, gl_tags=True))
        rows.append(run_fleet(n, args.rate, args.timeout, log))
        if args.imu_compare:
            rows.append(run_fleet(n, args.rate, args.timeout, log, imu_rate=0.0))
        if args.secure:
            rows.append(run_fleet(n, args.rate, args.timeout, log, secure=True))
    held = [r["robots"] for r in rows  # the default stack's
            if r["holds"] and not r["secure"] and r["shm"] and r["imu_rate_hz"] is None and not r["gl_tags"]]
    out = {"rows": rows, "largest_n_holding": max(held) if held else None,
           "target": f"{args.rate:g} Hz, every goal SUCCEEDED, no misses or drops, "
                     f"loop p99 <= {P99_LIMIT_MS:g} ms"}
    if args.json:
        print(json.dumps(out))
    else:
        print("\n| N | secure | frames by | imu | tags | succeeded | settling median s | misses | dropped "
              "| loop p99 max ms | fleet CPU cores | per robot | CPU ms/frame | host busy % | holds |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['robots']} | {'yes' if r['secure'] else 'no'} | {'shm' if r['shm'] else 'tcp'} | "
                  f"{_imu_label(r['imu_rate_hz'])} | {'GL' if r['gl_tags'] else 'drawn'} | "
                  f"{r['succeeded']}/{r['robots']} | "
                  f"{r['settling_s_median'] or 0:.2f} | "
                  f"{r['misses']} | {r['dropped']} | {r['loop_p99_ms_max'] or 0:.1f} | "
                  f"{r['fleet_cpu_cores']:.2f} | "
                  f"{r['fleet_cpu_cores_per_robot']:.2f} | {r['cpu_ms_per_frame'] or 0:.1f} | "
                  f"{r['host_cpu_busy_pct']:.0f} | {r['holds']} |")
        print(f"largest N holding the target: {out['largest_n_holding']}")
        for r in rows:
            parts = ", ".join(f"{k} {v:.2f}" for k, v in r["cpu_ms_per_frame_by_process"].items())
            print(f"{_row_label(r)}: CPU ms "
                  f"per frame {r['cpu_ms_per_frame'] or 0:.2f} = {parts}")
        est = [r["robots_filling_the_cpus_est"] for r in rows if r["robots_filling_the_cpus_est"]]
        if est:
            print(f"CPU per frame says {min(est):.1f}..{max(est):.1f} robots at {args.rate:g} Hz would fill "
                  f"{os.cpu_count()} idle cores (an estimate: latency limits come first)")


if __name__ == "__main__":
    main()
