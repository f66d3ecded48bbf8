"""Simulator benchmark: physics steps/s, render frames/s at three sizes, lockstep frames/s.

    .venv/bin/python bench/sim.py            # a table
    .venv/bin/python bench/sim.py --json     # one JSON object
    .venv/bin/python bench/sim.py --distortion plumb_bob:-0.3,0.09,0,0,0 --distortion-only
                                             # a distorted lens: wider render + remap per frame
    .venv/bin/python bench/sim.py --messages # what one small message (an Imu) costs, CPU us

Lockstep is measured in-process (``Simulator.step_to_next_frame``, no bus) and as the real
``ibvs sim --mode lockstep`` process behind a router, answered at once by an in-process responder
(the upper bound of the full pipeline; detector and controller add their own time), over TCP
(``IBVS_SHM=0``) and through shared memory (``IBVS_SHM=1``, the stacks' default) in alternating
rounds: frames/s, the bus' cost per frame over the in-process figure, CPU ms per frame of the sim
and the router.
Targets (issue 3, 2-core machine): 640x480 render >= 150 frames/s; lockstep at a 30 Hz camera
>= 5x real time with detector and controller in the loop.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas import Header, Image, Twist, Vector3  # noqa: E402
from schemas.codec import encode  # noqa: E402
from services.common.bus import ENV_SHM, BusSettings, Node, wait_for_liveliness  # noqa: E402
from services.robot.commander import Commander  # noqa: E402
from services.sim.camera import CameraConfig  # noqa: E402
from services.sim.simulator import Simulator  # noqa: E402
from services.task_cli.sweep.cpu import cpu_s  # noqa: E402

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


def _median_ms(fn, frames: int, best: dict | None = None, key: str = "") -> float:
    """Median ms of ``fn`` over ``frames`` calls; ``best[key]`` gets the fastest (a loaded machine
    inflates the median, not the minimum)."""
    ts = []
    for _ in range(frames):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    if best is not None:
        best[key] = 1e3 * min(ts)
    return 1e3 * statistics.median(ts)


def bench_distortion(spec: str, frames: int) -> dict:
    """The distorted camera (``ibvs sim --distortion``) against the pinhole one at 640x480: median
    ms per rendered frame, the remap alone (``LensMaps.apply`` on the GL render), the maps' build."""
    from services.common.lens import parse_distortion

    model, coeffs = parse_distortion(spec)
    out: dict = {"distortion": spec, "best_ms": {}}
    best = out["best_ms"]
    with Simulator() as sim:
        sim.reset(-0.2, 0.2, 1.4, 0.17)
        for _ in range(5):
            sim.render()
        out["pinhole_render_ms"] = _median_ms(sim.render, frames, best, "pinhole_render")
    t0 = time.perf_counter()
    cfg = CameraConfig(distortion_model=model, distortion=coeffs)
    with Simulator(camera=cfg) as sim:
        out["lens_setup_s"] = time.perf_counter() - t0  # model, GL context and the maps
        out["render_size"] = list(cfg.render_size)
        sim.reset(-0.2, 0.2, 1.4, 0.17)
        for _ in range(5):
            sim.render()
        out["lens_render_ms"] = _median_ms(sim.render, frames, best, "lens_render")  # GL (wider) + remap
        r = sim._renderer
        assert r is not None and r.lens_maps is not None
        maps = r.lens_maps
        r.lens_maps = None  # the GL render alone (flipped: what the remap takes), then the remap on it
        gray = r.render()
        out["lens_gl_only_ms"] = _median_ms(r.render, frames, best, "lens_gl_only")
        r.lens_maps = maps
        out["remap_ms"] = _median_ms(lambda: maps.apply(gray), frames, best, "remap")
    out["lens_over_pinhole"] = out["lens_render_ms"] / out["pinhole_render_ms"]
    return out


def start_router(env: dict[str, str] | None = None) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "services.task_cli.cli", "router", "--endpoint",
                             "tcp/127.0.0.1:0", "--log-level", "WARNING"], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, cwd=REPO, env=env)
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


def proc_cpu_s(pid: int) -> float:
    """utime + stime of a process, s (0 once it is gone)."""
    return cpu_s(pid) or 0.0


def bench_lockstep_bus(frames: int, width: int = 640, height: int = 480, shm: bool = False) -> dict:
    """Frames/s of the lockstep sim behind a router, answered at once; ``shm``: every session
    (router, sim, this responder) with shared memory on, the frames in shared-memory buffers."""
    base = {**os.environ, ENV_SHM: "1" if shm else "0"}
    router, endpoint = start_router(base)
    settings = BusSettings(robot="benchsim", endpoint=endpoint, shm=shm)
    env = {**base, "IBVS_ENDPOINT": endpoint, "IBVS_ROBOT": settings.robot}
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
                    c0 = proc_cpu_s(sim.pid), proc_cpu_s(router.pid), time.process_time()
            dt = time.perf_counter() - t0
            c1 = proc_cpu_s(sim.pid), proc_cpu_s(router.pid), time.process_time()
            sim_dt = img.header.stamp - stamp0
            by_shm = sub.shm
    finally:
        stop(sim)
        stop(router)
    cpu = {name: 1e3 * (b - a) / frames for name, a, b in zip(("sim", "router", "responder"), c0, c1,
                                                                 strict=True)}
    return {"lockstep_bus_fps": frames / dt, "lockstep_bus_realtime_factor": sim_dt / dt,
            "frames_by_shm": by_shm, "cpu_ms_per_frame": cpu}


def bench_small_messages(n: int = 2000, rate_hz: float = 100.0) -> dict:
    """What one small message (an ``Imu``, ~200 B) costs across the bus, in CPU us: a publisher and a
    callback subscriber (two sessions of this process, as the sim and the controller have them)
    behind a router, paced at ``rate_hz`` (a sim's imu), against the same loop with no subscriber
    (zenoh then drops the message at the publisher; an ``if_matched`` publisher, as the sim's
    state, does not even encode it) and with no message at all (the pacing)."""
    from schemas import Imu, Quaternion

    router, endpoint = start_router({**os.environ, ENV_SHM: "0"})
    settings = BusSettings(robot="benchmsg", endpoint=endpoint)
    msg = Imu(header=Header(stamp=1.0, seq=1, frame_id="body"), orientation=Quaternion(w=1.0),
              angular_velocity=Vector3(x=0.1), linear_acceleration=Vector3(z=9.81))
    period = 1.0 / rate_hz
    out: dict = {"messages": n, "rate_hz": rate_hz, "payload_bytes": len(encode(msg))}
    try:
        with Node("bench-pub", settings, liveliness=False, handle_signals=False) as pub_node, \
                Node("bench-sub", settings, liveliness=False, handle_signals=False) as sub_node:
            pub = pub_node.publisher(settings.keys.imu, Imu, express=False)  # as the sim's imu
            # as the sim's state: nothing encoded nor sent while no subscriber matches
            gated = pub_node.publisher(settings.keys.state, Imu, express=False, if_matched=True)

            def run(what: str) -> tuple[float, float]:
                c0, r0 = time.process_time(), proc_cpu_s(router.pid)
                for _ in range(n):
                    if what == "put":
                        pub.put(msg)
                    elif what == "gated":
                        gated.put(msg)
                    elif what == "encode":
                        encode(msg)
                    time.sleep(period)
                time.sleep(0.3)  # the last ones through
                return time.process_time() - c0, proc_cpu_s(router.pid) - r0

            idle, _ = run("")
            enc, _ = run("encode")
            c0 = time.process_time()
            for _ in range(n):
                encode(msg)
            enc_hot = time.process_time() - c0
            lone, lone_router = run("put")
            skipped, _ = run("gated")
            got = [0]
            sub = sub_node.subscriber(settings.keys.imu, Imu,
                                      on_message=lambda _m: got.__setitem__(0, got[0] + 1))
            time.sleep(0.5)
            both, both_router = run("put")
            sub.undeclare()
    finally:
        stop(router)
    us = 1e6 / n
    # on a VM a process that sleeps between messages runs each one cold: the encoding alone, paced,
    # against back to back says how much of the figures is that (a busy sim pays less)
    out.update(received=got[0], encode_paced_us=(enc - idle) * us, encode_back_to_back_us=enc_hot * us,
               no_subscriber_us={"this_process": (lone - idle) * us, "router": lone_router * us,
                                 "this_process_if_matched": (skipped - idle) * us},
               subscribed_us={"publisher_and_subscriber": (both - idle) * us, "router": both_router * us})
    out["subscribed_us"]["total"] = out["subscribed_us"]["publisher_and_subscriber"] + both_router * us
    return out


def bench_inprocess(frames: int) -> dict:
    """The lockstep loop without a bus: frames/s and CPU ms per frame of ``step_to_next_frame``."""
    with Simulator(camera=CameraConfig(width=640, height=480)) as sim:
        sim.reset(-0.9, -0.5, 2.0, 0.31)
        for _ in range(5):
            sim.step_to_next_frame()
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(frames):
            sim.step_to_next_frame()
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {"fps": frames / dt, "cpu_ms_per_frame": 1e3 * cpu / frames}


def bench_bus_compare(frames: int, rounds: int) -> dict:
    """In-process, TCP and shared memory side by side, alternating (``rounds`` each, medians):
    frames/s and the bus' cost per frame = wall per frame over the bus - wall per frame in process
    (of the same round: the machine's load moves both)."""
    runs: dict[str, list[dict]] = {"tcp": [], "shm": []}
    inproc: list[dict] = []
    for _ in range(rounds):
        inproc.append(bench_inprocess(frames))
        for name in ("tcp", "shm"):
            r = bench_lockstep_bus(frames, shm=name == "shm")
            r["bus_ms_per_frame"] = 1e3 / r["lockstep_bus_fps"] - 1e3 / inproc[-1]["fps"]
            runs[name].append(r)
    out: dict = {"rounds": rounds, "frames": frames,
                 "inprocess": {"fps": statistics.median(r["fps"] for r in inproc),
                               "cpu_ms_per_frame": statistics.median(r["cpu_ms_per_frame"] for r in inproc)}}
    for name, rs in runs.items():
        fps = statistics.median(r["lockstep_bus_fps"] for r in rs)
        out[name] = {"fps": fps,
                     "realtime_factor": statistics.median(r["lockstep_bus_realtime_factor"] for r in rs),
                     "bus_ms_per_frame": statistics.median(r["bus_ms_per_frame"] for r in rs),
                     "frames_by_shm": min(r["frames_by_shm"] for r in rs),
                     "cpu_ms_per_frame": {k: statistics.median(r["cpu_ms_per_frame"][k] for r in rs)
                                          for k in rs[0]["cpu_ms_per_frame"]}}
    out["shm_over_tcp_fps"] = out["shm"]["fps"] / out["tcp"]["fps"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--frames", type=int, default=200, help="frames per render measurement")
    ap.add_argument("--no-bus", action="store_true", help="skip the lockstep measurement over the bus")
    ap.add_argument("--rounds", type=int, default=2,
                    help="lockstep-over-the-bus runs per transport (TCP, shared memory), alternating")
    ap.add_argument("--distortion", metavar="MODEL:K1,...", default=None,
                    help="also measure a distorted camera (ibvs sim --distortion): render + remap per frame")
    ap.add_argument("--distortion-only", action="store_true", help="only the --distortion measurement")
    ap.add_argument("--messages", action="store_true",
                    help="only: what one small message (an Imu at 100 Hz) costs across the bus, CPU us")
    args = ap.parse_args()
    logging.getLogger("ibvs.sim").setLevel(logging.ERROR)  # the watchdog of an idle sim is expected
    out: dict = {}
    if args.messages:
        m = bench_small_messages()
        if args.json:
            print(json.dumps(m))
            return
        a, b = m["no_subscriber_us"], m["subscribed_us"]
        print(f"one Imu ({m['payload_bytes']} B) at {m['rate_hz']:g} Hz, {m['messages']} messages, "
              f"CPU us each (the pacing loop's own taken out):")
        print(f"  nobody subscribed: publisher {a['this_process']:.0f}, router {a['router']:.0f}; "
              f"an if_matched publisher {a['this_process_if_matched']:.0f}")
        print(f"  one subscriber:    publisher + subscriber {b['publisher_and_subscriber']:.0f}, router "
              f"{b['router']:.0f}, total {b['total']:.0f} ({m['received']} received)")
        print(f"  the msgpack encoding alone: {m['encode_paced_us']:.0f} paced, "
              f"{m['encode_back_to_back_us']:.0f} back to back (a process woken for each message runs "
              f"it cold: these are upper bounds for a busy process)")
        return
    if args.distortion:
        out["distortion"] = bench_distortion(args.distortion, args.frames)
        if args.distortion_only:
            d = out["distortion"]
            if args.json:
                print(json.dumps(out))
                return
            b = d["best_ms"]
            print(f"distorted camera {d['distortion']} at 640x480 (GL renders {d['render_size'][0]}x"
                  f"{d['render_size'][1]}), ms per frame over {args.frames}, median (fastest):")
            print(f"  pinhole render         {d['pinhole_render_ms']:.2f} ({b['pinhole_render']:.2f}) ms")
            print(f"  lens render (GL+remap) {d['lens_render_ms']:.2f} ({b['lens_render']:.2f}) ms  "
                  f"median ratio {d['lens_over_pinhole']:.2f}x")
            print(f"    GL render alone      {d['lens_gl_only_ms']:.2f} ({b['lens_gl_only']:.2f}) ms")
            print(f"    remap alone          {d['remap_ms']:.2f} ({b['remap']:.2f}) ms")
            print(f"  setup (model, GL, maps) {d['lens_setup_s']:.2f} s")
            return
    out.update(bench_physics(2.0))
    for w, h in SIZES:
        r = bench_render(w, h, args.frames if w < 1280 else max(20, args.frames // 4))
        out[f"render_fps_{w}x{h}"] = r["render_fps"]
        out[f"lockstep_inprocess_fps_{w}x{h}"] = r["sim_frames_per_s"]
    out["lockstep_inprocess_realtime_factor_640x480"] = out["lockstep_inprocess_fps_640x480"] / 30.0
    if not args.no_bus:
        out["bus"] = bench_bus_compare(300, args.rounds)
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
    if "distortion" in out:
        d = out["distortion"]
        rows.append((f"render ms/frame 640x480, lens {d['distortion']}", f"{d['lens_render_ms']:.2f}",
                     f"pinhole {d['pinhole_render_ms']:.2f} ms, remap alone {d['remap_ms']:.2f} ms"))
    if "bus" in out:
        b = out["bus"]
        rows.append(("lockstep frames/s in process, 640x480 (same rounds as the bus)",
                     f"{b['inprocess']['fps']:.0f}",
                     f"CPU {b['inprocess']['cpu_ms_per_frame']:.2f} ms/frame"))
        for name, label in (("tcp", "TCP"), ("shm", "shared memory")):
            r, c = b[name], b[name]["cpu_ms_per_frame"]
            rows.append((f"lockstep frames/s over the bus ({label}), 640x480, instant answer",
                         f"{r['fps']:.0f}",
                         f"{r['realtime_factor']:.1f}x real time at 30 Hz; bus {r['bus_ms_per_frame']:.2f} "
                         f"ms/frame "
                         f"over in-process; CPU ms/frame sim {c['sim']:.2f} router {c['router']:.2f} "
                         f"responder {c['responder']:.2f}; {r['frames_by_shm']} frames by shm"))
        rows.append(("  shared memory / TCP frames/s (same run, medians)", f"{b['shm_over_tcp_fps']:.2f}",
                     f"{b['rounds']} alternating rounds of {b['frames']} frames each"))
    wid = max(len(r[0]) for r in rows)
    print(f"{'measure':<{wid}}  {'value':>10}  note")
    for name, val, note in rows:
        print(f"{name:<{wid}}  {val:>10}  {note}")


if __name__ == "__main__":
    main()
