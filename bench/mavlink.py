"""The MAVLink hop's cost: the same flights on the direct sim and on the sim as a PX4 over MAVLink.

    python bench/mavlink.py                 # the thesis' large case, side by side
    python bench/mavlink.py --random 5      # plus the first 5 of the seeded random set
    python bench/mavlink.py --json

Both in realtime (the MAVLink path has no lockstep, as PX4 SITL would not): a fresh stack each,
`--driver sim` and `--driver sim-mavlink` (arm + offboard by the bus' vehicle/command, as
`ibvs vehicle arm|offboard`). Per flight: status, settling time (ground truth within 1 cm and
0.5 deg for good), final position error at rest (mm); per stack the camera-to-command latency,
median and p99: from a frame's publication to the command answering it reaching the vehicle (the
sim's `cmd_vel` for the direct sim; the stand-in autopilot's first SET_POSITION_TARGET_LOCAL_NED
carrying it, which adds the driver's setpoint period, 50 ms at 20 Hz, and the UDP hop).
Realtime figures depend on the machine's load: compare the two columns of one run.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from flight import random_scenarios  # noqa: E402

from schemas import (  # noqa: E402
    Diagnostics,
    DiagnosticsRequest,
    VehicleCommandReply,
    VehicleCommandRequest,
)
from services.common.cli_session import cli_node  # noqa: E402
from services.task_cli.flight import THESIS_SCENARIOS, fly  # noqa: E402
from services.task_cli.stack import Stack, StackConfig  # noqa: E402


def operator(node, action: str) -> None:
    req = VehicleCommandRequest(action=action, requester="bench/mavlink.py")
    r = node.call(node.keys.vehicle_command, req, VehicleCommandReply, timeout=10)
    if not r.ok:
        raise RuntimeError(f"{action}: {r.message}")


def wait_ready(node, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r = node.call(node.keys.vehicle_command, VehicleCommandRequest(), VehicleCommandReply, timeout=10)
        if r.status.position_ok and not r.status.not_ready.startswith(("no ", "the autopilot's limits")):
            return
        time.sleep(0.5)
    raise RuntimeError("the MAVLink vehicle did not come up")


def run(driver: str, scenarios, log_dir: Path | None) -> dict:
    cfg = StackConfig(driver=driver, mode="realtime", log_level="WARNING", log_dir=log_dir)
    with Stack(cfg) as stack, cli_node(stack.settings, "bench", wait_s=10) as node:
        if driver == "sim-mavlink":
            wait_ready(node)
            operator(node, "arm")
            operator(node, "offboard")
        flights = []
        for sc in scenarios:
            rep = fly(node, sc, hold_s=1.0, server_timeout=30, wall_timeout=300)
            flights.append({"scenario": sc.name, "status": rep.status, "settling_s": rep.settling_time_s,
                            "final_mm": rep.final_position_error_mm, "wall_s": rep.wall_s,
                            "message": rep.message})
        who, pre = ("robot", "") if driver == "sim" else ("camera", "mavlink_")
        d = node.call(node.keys.diag(who), DiagnosticsRequest(), Diagnostics, timeout=5).counters
        return {"driver": driver, "flights": flights, "latency_ms_p50": d.get(f"{pre}latency_ms_p50"),
                "latency_ms_p99": d.get(f"{pre}latency_ms_p99"),
                "latency_samples": d.get(f"{pre}latency_samples")}


def _f(v, fmt: str = ".1f") -> str:
    return "-" if v is None else format(v, fmt)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--random", type=int, default=0, help="also fly the first N of the seeded random set")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--log-dir", type=Path, default=None)
    a = ap.parse_args()
    scenarios = [THESIS_SCENARIOS["large"]]
    if a.random:
        from services.sim.world import load_world

        tags = {t.id: (t.x, t.y) for t in load_world().tags}
        scenarios += [sc for sc, _ in random_scenarios(a.random, a.seed, tags)]
    out = [run(d, scenarios, a.log_dir / d if a.log_dir else None) for d in ("sim", "sim-mavlink")]
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    direct, mav = out
    print(f"{'flight':10} {'direct: status':>15} {'settle s':>9} {'final mm':>9}   "
          f"{'mavlink: status':>15} {'settle s':>9} {'final mm':>9}")
    for f0, f1 in zip(direct["flights"], mav["flights"], strict=True):
        print(f"{f0['scenario']:10} {f0['status']:>15} {_f(f0['settling_s']):>9} {_f(f0['final_mm']):>9}   "
              f"{f1['status']:>15} {_f(f1['settling_s']):>9} {_f(f1['final_mm']):>9}")
    for r in out:
        ok = [f["final_mm"] for f in r["flights"] if f["final_mm"] is not None]
        print(f"{r['driver']:12} latency p50 {_f(r['latency_ms_p50'])} ms, p99 {_f(r['latency_ms_p99'])} ms "
              f"({_f(r['latency_samples'], '.0f')} frames); median final error "
              f"{_f(statistics.median(ok) if ok else None)} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
