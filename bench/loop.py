"""The real-time loop (wall clock): camera at 30, 60 and 100 Hz while goals run.

    python bench/loop.py              # 20 s per rate, table
    python bench/loop.py --seconds 10 --rates 30,60 --json

Per rate, a fresh stack in realtime mode at 640x480: frames published by the sim, frames answered
by a command, frames dropped (the sim's loop too late to render them, plus frames the detector
skipped because it was still busy), and camera-to-command latency (wall time from the sim's
publication of frame k to the arrival of the cmd_vel for k in the sim), median and p99.
Figures are read from the services' own counters (`diag/<service>`), before and after the window.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas import (  # noqa: E402
    Diagnostics,
    DiagnosticsRequest,
    Goal,
    Pose,
    Quaternion,
    ResetRequest,
    ResetResponse,
    Vector3,
)
from services.common.cli_session import cli_node  # noqa: E402
from services.common.protocol import ActionClient  # noqa: E402
from services.task_cli.stack import Stack, StackConfig  # noqa: E402


def diag(node, service: str) -> Diagnostics:
    return node.call(node.keys.diag(service), DiagnosticsRequest(), Diagnostics, timeout=5)


def skipped(d: Diagnostics) -> int:
    return sum(c.dropped for c in d.channels if c.key.endswith("camera/image"))


def goals_forever(node, stop: threading.Event) -> list[str]:
    """Alternate goals over tag 0 so that a goal is running the whole window."""
    client = ActionClient(node.session, node.keys)
    results = []
    i = 0
    while not stop.is_set():
        z = 1.0 if i % 2 == 0 else 1.8
        yaw = 0.0 if i % 2 == 0 else math.radians(40)
        g = Goal(tag_id=0, pose=Pose(position=Vector3(z=z), orientation=Quaternion(z=math.sin(yaw / 2),
                                                                                  w=math.cos(yaw / 2))),
                 timeout_s=60.0)
        for ev in client.send(g, server_timeout=10):
            if stop.is_set():
                client.cancel()
            if ev.terminal:
                results.append(ev.result.status if ev.result else ev.kind)
        i += 1
    return results


def run_rate(rate: float, seconds: float, log, supersample: int | None = None,
             insecure: bool = False) -> dict:
    """One window; ``supersample`` None: the sim's default camera; ``insecure``: the open bus
    (bench/trust.py compares it with the closed default)."""
    ss = ("--supersample", str(supersample)) if supersample is not None else ()
    cfg = StackConfig(mode="realtime", log_level="WARNING", insecure=insecure,
                      driver_args=("--camera-rate", str(rate), *ss))
    with Stack(cfg) as stack, cli_node(stack.settings, "bench") as node:
        r = node.call(node.keys.sim_reset, ResetRequest(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18)),
                      ResetResponse, timeout=10)
        assert r.ok, r.message
        stop = threading.Event()
        results: list[str] = []
        t = threading.Thread(target=lambda: results.extend(goals_forever(node, stop)), daemon=True)
        t.start()
        time.sleep(2.0)  # warm-up: first goal accepted, pipeline busy
        s0, d0 = diag(node, "robot"), diag(node, "detector")
        t0 = time.monotonic()
        time.sleep(seconds)
        s1, d1 = diag(node, "robot"), diag(node, "detector")
        wall = time.monotonic() - t0
        stop.set()
        t.join(15)

    def dc(name: str) -> float:
        return s1.counters.get(name, 0.0) - s0.counters.get(name, 0.0)

    published = dc("frames_published")
    misses = dc("misses")  # not answered within one frame period
    row = {
        "rate_hz": rate,
        "supersample": supersample,
        "wall_s": wall,
        "frames_published": int(published),
        "frames_published_per_s": published / wall,
        "frames_answered": int(dc("answered")),
        "frames_answered_late": int(misses),  # answered after the next frame was out, or never
        "frames_dropped_sim": int(dc("frames_dropped")),
        "frames_skipped_detector": skipped(d1) - skipped(d0),
        "latency_ms_median": s1.counters.get("latency_ms_p50"),
        "latency_ms_p99": s1.counters.get("latency_ms_p99"),
        "latency_samples": int(s1.counters.get("latency_samples", 0)),
        "goal_results": results,
    }
    ss = f" (supersample {supersample})" if supersample is not None else ""
    log(f"  {rate:5.0f} Hz{ss}: published {row['frames_published']} ({row['frames_published_per_s']:.1f}/s), "
        f"answered {row['frames_answered']} ({row['frames_answered_late']} late), "
        f"dropped {row['frames_dropped_sim']} + skipped "
        f"{row['frames_skipped_detector']}, latency median {row['latency_ms_median']:.1f} ms p99 "
        f"{row['latency_ms_p99']:.1f} ms")
    return row


def target_met_60hz(rows: list[dict]) -> bool | None:
    """60 Hz sustained: every frame answered (the last may be in flight), none dropped or skipped,
    p99 latency <= 20 ms. None when 60 Hz was not run."""
    for row in rows:
        # the default camera: None, or 1 in rows measured before the default integrated pixel areas
        if row["rate_hz"] == 60 and row.get("supersample") in (None, 1):
            return (row["frames_answered"] >= row["frames_published"] - 1 and row["frames_dropped_sim"] == 0
                    and row["frames_skipped_detector"] == 0 and (row["latency_ms_p99"] or 1e9) <= 20.0)
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", default="30,60,100")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--supersample", default="default",
                    help="sim camera supersampling per rate, e.g. 1,2: each rate with each, side by side "
                         "(default: the sim's default camera, 2 around the tags)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    log(f"realtime loop, 640x480, {args.seconds:g} s per rate (wall clock):")
    rows = [run_rate(float(r), args.seconds, log, None if ss == "default" else int(ss))
            for r in args.rates.split(",") for ss in args.supersample.split(",")]
    out = {"rows": rows, "target": "60 Hz sustained, no drops, p99 <= 20 ms"}
    met = target_met_60hz(rows)
    if met is not None:
        out["target_met_60hz"] = met
    if args.json:
        print(json.dumps(out))
    elif "target_met_60hz" in out:
        print(f"60 Hz target met: {out['target_met_60hz']}")


if __name__ == "__main__":
    main()
