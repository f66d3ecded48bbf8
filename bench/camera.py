"""Benchmark of ``ibvs camera`` on a video file: the rate it delivers and the capture-to-delivery
latency, per requested rate.

    .venv/bin/python bench/camera.py                    # table
    .venv/bin/python bench/camera.py --json             # one JSON object
    .venv/bin/python bench/camera.py --rates 30,120,1000 --seconds 5 --source clip.mp4 --calibration cam.yaml

Without ``--source``, a 640x480 MJPG video of the simulator's camera over the default world is
rendered first (48 frames, looped). For each rate a router and ``ibvs camera --loop --rate R``
run as processes; a subscriber in this process takes every ``camera/image`` for ``--seconds`` and
measures ``time.monotonic()`` at receipt minus the frame's stamp (both CLOCK_MONOTONIC of this
machine: read by OpenCV -> mono8 -> published -> router -> decoded here). ``diag/camera`` gives
the driver's counters: frames read, published, dropped at the source (newest wins). A rate above
what the machine decodes shows as a received rate below the requested one, with drops.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas import Diagnostics, DiagnosticsRequest, Image  # noqa: E402
from services.common.bus import BusSettings, Node, wait_for_liveliness  # noqa: E402


def ibvs(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.task_cli.cli", *args]


def render_video(folder: Path) -> tuple[Path, Path]:
    """A looped pass over the default world, as MJPG, and its ROS calibration."""
    import math

    import cv2

    from services.camera.calibration import from_camera_info, ros_yaml
    from services.sim.simulator import Simulator

    video, cal = folder / "bench.avi", folder / "bench.yaml"
    with Simulator() as sim:
        out = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
        for i in range(48):
            a = 2 * math.pi * i / 48
            sim.reset(0.15 * math.sin(a), 0.1 * math.cos(a), 1.1, 0.3 * math.sin(a))
            img = sim.render()
            code = cv2.COLOR_RGB2BGR if img.ndim == 3 else cv2.COLOR_GRAY2BGR
            out.write(cv2.cvtColor(img, code))
        out.release()
        cal.write_text(ros_yaml(from_camera_info(sim.camera_info())))
    return video, cal


def start_router() -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen(ibvs("router", "--endpoint", "tcp/127.0.0.1:0", "--log-level", "WARNING"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.startswith("listening on "):
            return proc, line.split("listening on ", 1)[1].strip()
    raise RuntimeError("router did not start")


def percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def measure(rate: float, video: Path, cal: Path, seconds: float) -> dict:
    router, endpoint = start_router()
    settings = BusSettings(robot="bench", endpoint=endpoint)
    env = {**os.environ, "IBVS_ENDPOINT": endpoint, "IBVS_ROBOT": "bench", "IBVS_LOG_LEVEL": "WARNING"}
    cam = subprocess.Popen(ibvs("camera", "--source", str(video), "--calibration", str(cal), "--loop",
                                "--rate", f"{rate:g}"), env=env, cwd=REPO, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    try:
        with Node("bench", settings, liveliness=False, handle_signals=False, wait_s=20) as node:
            lat: list[float] = []
            sub = node.subscriber(node.keys.camera_image, Image,
                                  on_message=lambda m: lat.append(time.monotonic() - m.header.stamp))
            assert node.session is not None
            if not wait_for_liveliness(node.session, node.keys.alive("camera"), 60):
                raise RuntimeError("ibvs camera did not start")
            d0 = node.call(node.keys.diag("camera"), DiagnosticsRequest(), Diagnostics).counters
            lat.clear()
            t0 = time.monotonic()
            time.sleep(seconds)
            n, wall = len(lat), time.monotonic() - t0
            d1 = node.call(node.keys.diag("camera"), DiagnosticsRequest(), Diagnostics).counters
            xs = list(lat[:n])
            del sub
    finally:
        cam.terminate()
        cam.wait(10)
        router.terminate()
        router.wait(10)
    return {"rate_requested_hz": rate, "rate_received_hz": n / wall, "frames_received": n,
            "frames_read": d1["frames_read"] - d0["frames_read"],
            "frames_published": d1["frames_published"] - d0["frames_published"],
            "frames_dropped_at_source": d1["frames_dropped"] - d0["frames_dropped"],
            "latency_ms": {"median": statistics.median(xs) * 1e3, "p95": percentile(xs, 0.95) * 1e3,
                           "p99": percentile(xs, 0.99) * 1e3, "max": max(xs) * 1e3} if xs else None}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rates", default="30,120,1000", help="comma-separated rates to ask for, Hz")
    ap.add_argument("--seconds", type=float, default=5.0, help="measuring time per rate, wall s")
    ap.add_argument("--source", type=Path, help="a video file (default: rendered from the sim)")
    ap.add_argument("--calibration", type=Path, help="its calibration (with --source)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-camera-") as tmp:
        if a.source is None:
            video, cal = render_video(Path(tmp))
        else:
            if a.calibration is None:
                ap.error("--source needs --calibration")
            video, cal = a.source, a.calibration
        rows = [measure(float(r), video, cal, a.seconds) for r in a.rates.split(",")]
    out = {"host": platform.node(), "cpus": os.cpu_count(), "load_avg_1m": os.getloadavg()[0],
           "seconds": a.seconds, "source": str(a.source or "rendered 640x480 MJPG"), "rates": rows}
    if a.json:
        print(json.dumps(out, indent=2))
        return
    print(f"ibvs camera, {out['source']}, {a.seconds:g} s per rate, load {out['load_avg_1m']:.1f} on "
          f"{out['cpus']} cpus")
    print(f"{'asked Hz':>9} {'got Hz':>8} {'read':>6} {'pub':>6} {'dropped':>8}   "
          "latency ms median / p95 / p99 / max")
    for r in rows:
        lat = r["latency_ms"]
        lt = "n/a" if lat is None else " / ".join(f"{lat[k]:.2f}" for k in ("median", "p95", "p99", "max"))
        print(f"{r['rate_requested_hz']:9g} {r['rate_received_hz']:8.1f} {r['frames_read']:6.0f} "
              f"{r['frames_published']:6.0f} {r['frames_dropped_at_source']:8.0f}   {lt}")


if __name__ == "__main__":
    main()
