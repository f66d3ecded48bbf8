"""Simulator benchmark: physics steps/s, render frames/s at three sizes, lockstep frames/s.

    .venv/bin/python bench/sim.py            # a table
    .venv/bin/python bench/sim.py --json     # one JSON object

Lockstep is measured twice: in-process (``Simulator.step_to_next_frame``, no bus) and as the real
``ibvs sim --mode lockstep`` process behind a router, answered at once by an in-process responder
(the upper bound of the full pipeline; detector and controller add their own time).
Targets (issue 3, 2-core machine): 640x480 render >= 150 frames/s; lockstep at a 30 Hz camera
>= 5x real time with detector and controller in the loop.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas import Header, Image, Twist, Vector3  # noqa: E402
from services.common.bus import BusSettings, Node, wait_for_liveliness  # noqa: E402
from services.robot.commander import Commander  # noqa: E402
from services.sim.camera import CameraConfig  # noqa: E402
from services.sim.simulator import Simulator  # noqa: E402

SIZES = [(320, 240), (640, 480), (1280, 960)]


def bench_physics(seconds: float) -> dict:
    with Simulator(render=False) as sim:
        sim.reset(0.0, 0.0, 1.5, 0.0)
        sim.command(Twist(header=Header(stamp=0.0, seq=0), linear=Vector3(x=0.2), angular=Vector3(z=0.1)))
        n = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            sim.advance(sim.step_index + 2000)
            n += 2000
            sim.command(Twist(header=Header(stamp=0.0, seq=0), linear=Vector3(x=0.2)))
        dt = time.perf_counter() - t0
        steps = n / dt
        return {"physics_steps_per_s": steps, "physics_dt_s": sim.dt,
                "physics_realtime_factor": steps * sim.dt}


def bench_render(width: int, height: int, frames: int) -> dict:
    with Simulator(camera=CameraConfig(width=width, height=height)) as sim:
        sim.reset(-0.2, 0.2, 1.4, 0.17)
        for _ in range(5):
            sim.render()
        t0 = time.perf_counter()
        for _ in range(frames):
            sim.render()
        t_render = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(frames):
            sim.step_to_next_frame()
        t_frame = time.perf_counter() - t0
    return {"render_fps": frames / t_render, "sim_frames_per_s": frames / t_frame}


def start_router() -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "services.task_cli.cli", "router", "--endpoint",
                             "tcp/127.0.0.1:0", "--log-level", "WARNING"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=REPO)
    assert proc.stdout is not None
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("listening on "):
            return proc, line.split("listening on ", 1)[1].strip()
        if not line:
            break
    proc.kill()
    raise RuntimeError("router did not start")


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def bench_lockstep_bus(frames: int, width: int = 640, height: int = 480) -> dict:
    router, endpoint = start_router()
    settings = BusSettings(robot="benchsim", endpoint=endpoint)
    env = {**os.environ, "IBVS_ENDPOINT": endpoint, "IBVS_ROBOT": settings.robot}
    sim = subprocess.Popen([sys.executable, "-m", "services.task_cli.cli", "sim", "--mode", "lockstep",
                            "--width", str(width), "--height", str(height), "--log-level", "WARNING"],
                           cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with Node("bench", settings, liveliness=False, handle_signals=False, wait_s=10) as node:
            if not wait_for_liveliness(node.session, node.keys.alive("robot"), 60):
                raise RuntimeError("sim did not come up")
            sub = node.subscriber(node.keys.camera_image, Image, depth=8)
            pub = node.publisher(node.keys.cmd_vel, Twist)
            cmdr = Commander(node.session, node.keys)  # the sim obeys its commander only
            # the first frame may predate our subscription: nudge with a zero command for seq 0..2
            for s in range(3):
                pub.put(cmdr.stamp(Twist(header=Header(stamp=0.0, seq=s))))
            n, t0, stamp0, warm = 0, 0.0, 0.0, 10
            while n < frames + warm:
                img = sub.recv(timeout=10)
                if img is None:
                    raise RuntimeError("lockstep stalled")
                pub.put(cmdr.stamp(Twist(header=Header(stamp=img.header.stamp, seq=img.header.seq))))
                n += 1
                if n == warm:
                    t0, stamp0 = time.perf_counter(), img.header.stamp
            dt = time.perf_counter() - t0
            sim_dt = img.header.stamp - stamp0
    finally:
        stop(sim)
        stop(router)
    return {"lockstep_bus_fps": frames / dt, "lockstep_bus_realtime_factor": sim_dt / dt}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--frames", type=int, default=200, help="frames per render measurement")
    ap.add_argument("--no-bus", action="store_true", help="skip the lockstep measurement over the bus")
    args = ap.parse_args()
    logging.getLogger("ibvs.sim").setLevel(logging.ERROR)  # the watchdog of an idle sim is expected
    out: dict = {}
    out.update(bench_physics(2.0))
    for w, h in SIZES:
        r = bench_render(w, h, args.frames if w < 1280 else max(20, args.frames // 4))
        out[f"render_fps_{w}x{h}"] = r["render_fps"]
        out[f"lockstep_inprocess_fps_{w}x{h}"] = r["sim_frames_per_s"]
    out["lockstep_inprocess_realtime_factor_640x480"] = out["lockstep_inprocess_fps_640x480"] / 30.0
    if not args.no_bus:
        out.update(bench_lockstep_bus(300))
    out["targets"] = {"render_fps_640x480": 150.0, "lockstep_realtime_factor": 5.0}
    if args.json:
        print(json.dumps(out))
        return
    rows = [
        ("physics steps/s (controller every step)", f"{out['physics_steps_per_s']:,.0f}",
         f"dt {out['physics_dt_s'] * 1e3:.3f} ms, {out['physics_realtime_factor']:.0f}x real time"),
    ]
    for w, h in SIZES:
        rows.append((f"render fps {w}x{h}", f"{out[f'render_fps_{w}x{h}']:.0f}",
                     "target >= 150" if w == 640 else ""))
    for w, h in SIZES:
        rows.append((f"in-process frames/s {w}x{h} (physics+render+msgs)",
                     f"{out[f'lockstep_inprocess_fps_{w}x{h}']:.0f}", ""))
    if "lockstep_bus_fps" in out:
        rows.append(("lockstep frames/s over the bus, 640x480, instant answer",
                     f"{out['lockstep_bus_fps']:.0f}",
                     f"{out['lockstep_bus_realtime_factor']:.1f}x real time at 30 Hz (target >= 5x "
                     f"with detector+controller)"))
    wid = max(len(r[0]) for r in rows)
    print(f"{'measure':<{wid}}  {'value':>10}  note")
    for name, val, note in rows:
        print(f"{name:<{wid}}  {val:>10}  {note}")


if __name__ == "__main__":
    main()
