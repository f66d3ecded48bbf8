"""Benchmark of the Foxglove conversion (no bus): the cost per message, and the file it makes.

    .venv/bin/python bench/foxglove_convert.py            # table
    .venv/bin/python bench/foxglove_convert.py --json     # one JSON object
    .venv/bin/python bench/foxglove_convert.py --n 300

Per message kind, side by side in one run: ``raw`` = what ``ibvs record --raw`` does per
message (msgpack encode, the wire copy), ``foxglove`` = :meth:`Converter.convert` (every record
the message makes: RawImage; json + ImageAnnotations; json + FrameTransforms (+ SceneUpdate once
per sim second); json). Medians of ``--n`` samples, thread CPU time beside wall time (the box is
shared: CPU time measures the code). Then one synthetic 10 s flight (30 Hz camera 640x480
every-10, imu 100 Hz, state 50 Hz, tags/feedback/cmd_vel 30 Hz) written both ways to an
in-memory zstd MCAP: file sizes and their ratio.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mcap.writer import CompressionType, Writer  # noqa: E402

from schemas import (  # noqa: E402
    Features,
    Feedback,
    Header,
    Image,
    Imu,
    Point2,
    Pose,
    Quaternion,
    State,
    TagDetection,
    TagDetections,
    TagInfo,
    Twist,
    Vector3,
    WorldInfo,
    encode,
)
from services.foxglove.convert import Converter  # noqa: E402

NS = "ibvs/uav"


def _corners(cu: float, cv: float, r: float) -> list[Point2]:
    return [Point2(u=cu - r, v=cv - r), Point2(u=cu + r, v=cv - r), Point2(u=cu + r, v=cv + r),
            Point2(u=cu - r, v=cv + r)]


def samples(i: int, rng_image: bytes) -> dict[str, object]:
    t = i / 30.0
    hdr = Header(stamp=t, seq=i, frame_id="camera_optical")
    q = Quaternion(z=math.sin(0.1), w=math.cos(0.1))
    cam = Pose(position=Vector3(x=0.1, y=0.2, z=1.5),
               orientation=Quaternion(x=0.7071068, y=-0.7071068, w=0.0))
    cmd = Twist(header=hdr, linear=Vector3(x=0.1, y=-0.05, z=-0.2), angular=Vector3(z=0.05))
    return {
        "camera/image": Image(header=hdr, width=640, height=480, data=rng_image),
        "tags": TagDetections(header=hdr, image_width=640, image_height=480, detections=[
            TagDetection(id=0, corners=_corners(300, 200, 40), center=Point2(u=300, v=200),
                         decision_margin=60)]),
        "state": State(header=Header(stamp=t, seq=i, frame_id="world"), body=Pose(position=Vector3(z=1.5),
                                                                                  orientation=q),
                       linear_velocity=Vector3(x=0.1), angular_velocity=Vector3(), camera=cam),
        "imu": Imu(header=Header(stamp=t, seq=i, frame_id="body"), orientation=q, angular_velocity=Vector3()),
        "cmd_vel": cmd,
        "servo/feedback": Feedback(goal_id="g", stamp=t, seq=i, phase="SERVOING", tag_visible=True,
                                   error=Features(xn=0.1, yn=-0.1, an=0.5, theta=0.2), error_norm=0.5,
                                   s=Features(), s_star=Features(), command=cmd,
                                   s_star_corners=_corners(320, 240, 50)),
    }


def bench_convert(n: int) -> dict[str, dict[str, float]]:
    img = os.urandom(640 * 480)
    conv = Converter(NS)
    conv.convert("sim/world", WorldInfo(tags=[TagInfo(id=0, size=0.2, position=Vector3(), yaw=0.0)]))
    msgs = [samples(i, img) for i in range(n)]
    out: dict[str, dict[str, float]] = {}
    for kind in msgs[0]:
        wall = {"raw": [], "foxglove": []}
        cpu = {"raw": [], "foxglove": []}
        nbytes = {"raw": 0, "foxglove": 0}
        for m in msgs:
            msg = m[kind]
            for mode in ("raw", "foxglove"):
                w0, c0 = time.perf_counter(), time.thread_time()
                if mode == "raw":
                    b = len(encode(msg))
                else:
                    b = sum(len(o.data) for o in conv.convert(kind, msg))
                wall[mode].append(time.perf_counter() - w0)
                cpu[mode].append(time.thread_time() - c0)
                nbytes[mode] += b
        out[kind] = {f"{mode}_{what}_us": statistics.median(d[mode]) * 1e6
                     for mode in ("raw", "foxglove") for what, d in (("cpu", cpu), ("wall", wall))}
        out[kind]["ratio_cpu"] = out[kind]["foxglove_cpu_us"] / max(out[kind]["raw_cpu_us"], 1e-9)
        out[kind]["raw_bytes"] = nbytes["raw"] / n
        out[kind]["foxglove_bytes"] = nbytes["foxglove"] / n
    return out


def bench_file(seconds: float = 10.0) -> dict[str, float]:
    """Both kinds of file for one synthetic flight, in memory."""
    img = os.urandom(640 * 480)
    sizes = {}
    for mode in ("raw", "foxglove"):
        buf = io.BytesIO()
        w = Writer(buf, compression=CompressionType.ZSTD)
        w.start(profile="", library="bench")
        conv = Converter(NS)
        chans: dict[str, int] = {}

        def put(topic: str, enc: str, sname: str, senc: str, sdata: bytes, t_ns: int, data: bytes,
                w: Writer = w, chans: dict[str, int] = chans) -> None:
            if topic not in chans:
                sid = w.register_schema(name=sname, encoding=senc, data=sdata)
                chans[topic] = w.register_channel(topic=topic, message_encoding=enc, schema_id=sid)
            w.add_message(channel_id=chans[topic], log_time=t_ns, publish_time=t_ns, data=data)

        frames = int(seconds * 30)
        for i in range(frames):
            m = samples(i, img)
            kinds = ["tags", "cmd_vel", "servo/feedback"] + (["camera/image"] if i % 10 == 0 else [])
            kinds += ["imu"] * (3 if i % 3 else 4)  # ~100 Hz
            kinds += ["state"] * (2 if i % 3 == 0 else 1)  # ~50 Hz
            for k in kinds:
                t_ns = int(i / 30 * 1e9)
                if mode == "raw":
                    put(f"{NS}/{k}", "msgpack", type(m[k]).__name__, "jsonschema", b"{}", t_ns, encode(m[k]))
                else:
                    for o in conv.convert(k, m[k]):
                        c = o.channel
                        put(c.topic, c.message_encoding, c.schema_name, c.schema_encoding, c.schema_data,
                            o.log_time_ns, o.data)
        w.finish()
        sizes[f"{mode}_bytes"] = len(buf.getvalue())
    sizes["ratio"] = sizes["foxglove_bytes"] / sizes["raw_bytes"]
    sizes["seconds"] = seconds
    return sizes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200, help="samples per message kind")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    res = {"convert": bench_convert(a.n), "file": bench_file(), "loadavg": os.getloadavg()[0]}
    if a.json:
        print(json.dumps(res))
        return
    print(f"conversion per message, median of {a.n} (us; CPU time, wall in brackets), "
          f"load {res['loadavg']:.1f}")
    print(f"{'message':16} {'raw (msgpack)':>20} {'foxglove':>20} {'ratio':>6} {'bytes raw':>10} "
          f"{'foxglove':>10}")
    for k, r in res["convert"].items():
        print(f"{k:16} {r['raw_cpu_us']:9.1f} [{r['raw_wall_us']:8.1f}] {r['foxglove_cpu_us']:9.1f} "
              f"[{r['foxglove_wall_us']:8.1f}] {r['ratio_cpu']:6.1f} {r['raw_bytes']:10.0f} "
              f"{r['foxglove_bytes']:10.0f}")
    f = res["file"]
    print(f"{f['seconds']:g} s synthetic flight, zstd MCAP: raw {f['raw_bytes'] / 1e6:.2f} MB, foxglove "
          f"{f['foxglove_bytes'] / 1e6:.2f} MB (x{f['ratio']:.2f})")


if __name__ == "__main__":
    main()
