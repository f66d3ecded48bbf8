"""Benchmark of the controller's per-``tags``-message processing time (no bus).

    .venv/bin/python bench/controller.py            # table
    .venv/bin/python bench/controller.py --json     # one JSON object
    .venv/bin/python bench/controller.py --n 5000 --profile thesis

Frames come from a closed-loop flight of the kinematic plant (the thesis' large case, tilting,
0.3 px corner noise, a second tag in view), so every stage sees realistic inputs. Stages:

- ``pipeline``: normalize + level (attitude compensation) + features + e + PID/adaptive gain +
  twist transform + saturation (:func:`measure`, :func:`error`, :meth:`ControlLaw.compute`);
- ``step``: :meth:`Servo.step` (the above + tag selection, state machine, the Twist model);
- ``handler``: what the service does per message minus the network: decode the ``tags`` payload,
  IMU lookup at the frame stamp, ``Servo.step``, build the Feedback, encode cmd_vel and Feedback.

Target (issue 5): median and p99 <= 0.5 ms per message. Each sample is timed twice: wall
(``perf_counter``) and this thread's CPU time (``thread_time``). On a shared 2-core machine the
wall p99 mostly measures the other processes (a descheduled thread); the CPU figures measure the
code. ``meets_target`` judges the CPU median and p99; the wall figures and the load average are
printed beside them.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas import Goal, Pose, TagDetections, Vector3, decode, encode  # noqa: E402
from services.controller.attitude import leveling_rotation  # noqa: E402
from services.controller.camera import ControllerCamera  # noqa: E402
from services.controller.features import error  # noqa: E402
from services.controller.imu_buffer import ImuBuffer  # noqa: E402
from services.controller.params import Params  # noqa: E402
from services.controller.plant import KinematicPlant, Tag  # noqa: E402
from services.controller.server import feedback_of  # noqa: E402
from services.controller.servo import Servo, measure, select_detection  # noqa: E402
from services.controller.validation import validate_goal  # noqa: E402

TARGET_MS = 0.5


def record_frames(n: int, profile: str) -> tuple[list, list, ControllerCamera, Params]:
    params = Params.load(profile=profile, environ={})
    plant = KinematicPlant(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18), tilt=True, noise_px=0.3, seed=1,
                           tags=[Tag(id=0), Tag(id=18, x=0.6, y=0.4)])
    cam = ControllerCamera.from_info(plant.info)
    servo = Servo(params, cam)
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)))
    servo.start(validate_goal(g, params, cam))
    frames, imus = [], []
    for k in range(n):
        if k % 600 == 0:  # restart the flight now and then: keep the inputs varied
            plant.x, plant.y, plant.z, plant.yaw = -0.9, -0.5, 2.0, math.radians(18)
            servo.start(validate_goal(g, params, cam))
        tags, imu = plant.detections(), plant.imu()
        frames.append(tags)
        imus.append(imu)
        out = servo.step(tags, imu)
        tw = out.twist
        plant.advance((tw.linear.x, tw.linear.y, tw.linear.z), tw.angular.z, 1 / 30)
    return frames, imus, cam, params


def _pct(ms: list[float], q: float) -> float:
    return ms[min(len(ms) - 1, int(q * len(ms)))]


def stats(samples: list[tuple[float, float]]) -> dict[str, float]:
    """(wall s, cpu s) samples -> figures in ms."""
    wall = sorted(w * 1e3 for w, _ in samples)
    cpu = sorted(c * 1e3 for _, c in samples)
    return {"median_ms": statistics.median(cpu), "p99_ms": _pct(cpu, 0.99), "max_ms": cpu[-1],
            "wall_median_ms": statistics.median(wall), "wall_p99_ms": _pct(wall, 0.99),
            "wall_max_ms": wall[-1], "n": len(cpu)}


class Timer:
    """``with timer: ...`` appends (wall, cpu) seconds to ``samples``."""

    def __init__(self) -> None:
        self.samples: list[tuple[float, float]] = []

    def __enter__(self) -> Timer:
        self._w, self._c = time.perf_counter(), time.thread_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.samples.append((time.perf_counter() - self._w, time.thread_time() - self._c))


def bench(n: int, profile: str) -> dict:
    frames, imus, cam, params = record_frames(n, profile)
    g = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)))
    task = validate_goal(g, params, cam)
    gc.disable()
    try:
        # pipeline
        from services.controller.law import ControlLaw

        law = ControlLaw(params.gains())
        pipe = Timer()
        prev_t = None
        for tags, imu in zip(frames, imus, strict=True):
            with pipe:
                det = select_detection(tags.detections, 0, "36h11")
                if det is not None:
                    q = imu.orientation
                    lev = leveling_rotation((q.x, q.y, q.z, q.w), cam.R_body_cam)
                    s, _m, _p = measure(det, cam, lev, task.desired.a_star, task.desired.z_star)
                    e = error(s, task.desired.s_star)
                    dt = 0.0 if prev_t is None else tags.header.stamp - prev_t
                    law.compute(e, dt, cam.R_body_cam, cam.t_body_cam, lev.R_tilt)
            prev_t = tags.header.stamp
        # step
        servo = Servo(params, cam)
        servo.start(task)
        step = Timer()
        for tags, imu in zip(frames, imus, strict=True):
            with step:
                out = servo.step(tags, imu)
            if out.outcome is not None:
                servo.start(task)
        # handler without the network
        payloads = [encode(f) for f in frames]
        buf = ImuBuffer()
        servo = Servo(params, cam)
        servo.start(task)
        handler = Timer()
        for raw, imu in zip(payloads, imus, strict=True):
            buf.add(imu)
            with handler:
                tags = decode(raw, TagDetections)
                im = buf.at(tags.header.stamp, params["imu_max_age"], 0.0)
                out = servo.step(tags, im)
                fb = feedback_of("bench", tags, out, [])
                encode(out.twist)
                encode(fb)
            if out.outcome is not None:
                servo.start(task)
    finally:
        gc.enable()
    res = {"pipeline": stats(pipe.samples), "step": stats(step.samples), "handler": stats(handler.samples)}
    ok = all(v["median_ms"] <= TARGET_MS and v["p99_ms"] <= TARGET_MS for v in res.values())
    return {"benchmark": "controller", "profile": profile, "frames": n, "target_ms": TARGET_MS,
            "stages": res, "meets_target": ok, "judged_on": "thread CPU time (median, p99)",
            "loadavg_1min": os.getloadavg()[0], "cpus": os.cpu_count(), "python": platform.python_version(),
            "machine": platform.machine(), "processor": platform.processor() or platform.machine()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=3000, help="frames per stage")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    r = bench(a.n, a.profile)
    if a.json:
        print(json.dumps(r))
        return 0
    print(f"controller per-message processing, profile {a.profile}, {a.n} frames "
          f"(Python {r['python']}, {r['machine']})")
    print(f"{'stage':<10} {'cpu median':>11} {'cpu p99':>9} {'cpu max':>9} {'wall median':>12} "
          f"{'wall p99':>9} {'wall max':>9}   (ms)")
    for name, v in r["stages"].items():
        print(f"{name:<10} {v['median_ms']:>11.4f} {v['p99_ms']:>9.4f} {v['max_ms']:>9.4f} "
              f"{v['wall_median_ms']:>12.4f} {v['wall_p99_ms']:>9.4f} {v['wall_max_ms']:>9.4f}")
    print(f"target <= {TARGET_MS} ms (cpu median and p99): {'met' if r['meets_target'] else 'NOT met'}; "
          f"load average {r['loadavg_1min']:.2f} on {r['cpus']} cpus")
    return 0


if __name__ == "__main__":
    sys.exit(main())
