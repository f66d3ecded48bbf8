"""One camera frame's hop through the router, by TCP and through shared memory, side by side.

    python bench/shm.py                 # a table
    python bench/shm.py --json

A 640x480 mono8 frame (the msgpack Image, 307,297 B) is published by this process through the
project's publisher (``Node.publisher(..., shm=True)``, services/common/shm.py) to a subscriber in
another process (``ibvs`` is not needed: a minimal echo node), which answers each frame with a
100 B message; the next frame goes when the answer is back (a lockstep hop). Three variants,
alternating, ``--rounds`` each: TCP (shared memory off everywhere), shared memory (on everywhere),
and shared memory with a subscriber that has it off (the router reads the buffer and sends TCP).
Per variant: round-trip median and p90 (ms), CPU ms per frame of the router, the echo and this
process, and how many frames the echo got by shared memory.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas import Header, Image  # noqa: E402
from services.common.bus import ENV_SHM, BusSettings, Node  # noqa: E402

sys.path.insert(0, str(REPO / "bench"))
from sim import proc_cpu_s, start_router, stop  # noqa: E402

VARIANTS = {"tcp": (False, False), "shm": (True, True), "shm-to-tcp-subscriber": (True, False)}


def echo(endpoint: str, robot: str, shm: bool) -> None:
    """The other process: answer every frame on camera/image with its seq on tags (a Header)."""
    settings = BusSettings(robot=robot, endpoint=endpoint, shm=shm)
    with Node("echo", settings, liveliness=False, wait_s=10) as node:
        ack = node.publisher(node.keys.tags, Header)
        frames = node.subscriber(node.keys.camera_image, Image, depth=4)
        print("ready", flush=True)  # noqa: T201 - the contract with the parent
        while not node.stopped:
            img = frames.recv(timeout=0.5)
            if img is not None:  # answered from this thread: zenoh's callbacks never call zenoh
                ack.put(img.header.model_copy(update={"frame_id": f"shm={frames.shm}"}))


def run(variant: str, frames: int) -> dict:
    shm_pub, shm_sub = VARIANTS[variant]
    router, endpoint = start_router({**os.environ, ENV_SHM: "1" if shm_pub else "0"})
    robot = "benchshm"
    sub = subprocess.Popen([sys.executable, __file__, "--echo", endpoint, "--echo-shm", str(int(shm_sub))],
                           stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        assert sub.stdout is not None and sub.stdout.readline().strip() == "ready"
        with Node("bench", BusSettings(robot=robot, endpoint=endpoint, shm=shm_pub), liveliness=False,
                  handle_signals=False, wait_s=10) as node:
            pub = node.publisher(node.keys.camera_image, Image, reliable=True, shm=True)
            acks = node.subscriber(node.keys.tags, Header, depth=4)
            data = os.urandom(640 * 480)
            time.sleep(0.5)
            ts, last = [], None
            for i in range(frames + 20):
                if i == 20:  # after a warm-up
                    c0 = proc_cpu_s(router.pid), proc_cpu_s(sub.pid), time.process_time()
                t0 = time.perf_counter()
                pub.put(Image(header=Header(stamp=i / 30.0, seq=i), width=640, height=480, data=data))
                last = acks.recv(timeout=10)
                if last is None or last.seq != i:
                    raise RuntimeError(f"{variant}: no answer to frame {i}")
                if i >= 20:
                    ts.append(time.perf_counter() - t0)
            c1 = proc_cpu_s(router.pid), proc_cpu_s(sub.pid), time.process_time()
    finally:
        stop(sub)
        stop(router)
    cpu = {k: 1e3 * (b - a) / frames for k, a, b in zip(("router", "echo", "publisher"), c0, c1, strict=True)}
    ts.sort()
    return {"variant": variant, "rt_ms_median": 1e3 * statistics.median(ts),
            "rt_ms_p90": 1e3 * ts[int(0.9 * len(ts))], "cpu_ms_per_frame": cpu,
            "echo_frames_by_shm": int(last.frame_id.split("=", 1)[1]) if last else 0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--echo-shm", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        echo(args.echo, "benchshm", bool(args.echo_shm))
        return
    load0 = os.getloadavg()[0]
    runs: dict[str, list[dict]] = {v: [] for v in VARIANTS}
    for _ in range(args.rounds):
        for v in VARIANTS:
            runs[v].append(run(v, args.frames))
    out: dict = {"frames": args.frames, "rounds": args.rounds, "load_before": load0,
                 "load_after": os.getloadavg()[0], "median": {}}
    for v, rs in runs.items():
        out["median"][v] = {"rt_ms_median": statistics.median(r["rt_ms_median"] for r in rs),
                            "rt_ms_p90": statistics.median(r["rt_ms_p90"] for r in rs),
                            "cpu_ms_per_frame": {k: statistics.median(r["cpu_ms_per_frame"][k] for r in rs)
                                                 for k in rs[0]["cpu_ms_per_frame"]},
                            "echo_frames_by_shm": min(r["echo_frames_by_shm"] for r in rs)}
    m = out["median"]
    out["tcp_over_shm_rt"] = m["tcp"]["rt_ms_median"] / m["shm"]["rt_ms_median"]
    if args.json:
        print(json.dumps(out))
        return
    print(f"a 640x480 frame's round trip through the router ({args.rounds} alternating rounds of "
          f"{args.frames}; load {load0:.1f} -> {out['load_after']:.1f}):")
    print("| variant | round trip median ms | p90 ms | CPU ms/frame router | echo | publisher | by shm |")
    print("|---|---|---|---|---|---|---|")
    for v, r in m.items():
        c = r["cpu_ms_per_frame"]
        print(f"| {v} | {r['rt_ms_median']:.2f} | {r['rt_ms_p90']:.2f} | {c['router']:.2f} | "
              f"{c['echo']:.2f} | {c['publisher']:.2f} | {r['echo_frames_by_shm']} |")
    print(f"TCP / shared memory round trip: {out['tcp_over_shm_rt']:.2f}x (same run, medians)")


if __name__ == "__main__":
    main()
