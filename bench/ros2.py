"""The ROS 2 bridge's cost and a ROS 2 user's figures (issue 22), against real rclpy in .venv-ros2.

    python bench/ros2.py                 # table
    python bench/ros2.py --frames 300 --json

1. Servo action round trip from rclpy (lockstep stack, the thesis' large case): goal sent ->
   goal response (accepted: bridge -> zenoh -> controller -> back), -> first feedback, -> result
   (all from the send; rclpy may deliver the first feedback before the goal response).
2. The same flight recorded by `ibvs record --images all` (Foxglove MCAP, zstd) and exported by
   `ibvs export --ros2` (rosbag2, MCAP storage with zstd chunks, cdr), raw and with
   `--compressed jpeg`: sizes side by side.
3. Image path, on that flight's own 640x480 frames (the sim's camera: what JPEG sees matters):
   this script publishes them on zenoh at --rate Hz, stamped with time.time(); `ibvs ros2
   --compressed jpeg` bridges them; an rclpy subscriber (tests/ros2/ros_side.py latency) takes
   time.time() - stamp, first on sensor_msgs/Image, then on the CompressedImage topic. Side by
   side: a zenoh subscriber in this script on the same frames (the bus alone). The bridge's CPU:
   user+system CPU seconds of its process per frame while each listens, and per wall second while
   nobody listens (its zenoh subscriptions are then gone). And the encoding alone, in this
   process, on the same frames: JPEG (quality 80) and PNG (level 3), ms and bytes per frame.
Loopback only (services/ros2/fastdds_loopback.xml), a random ROS_DOMAIN_ID. Expect noise on a
loaded 2-core box.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from ros2_testing import ROS_SIDE, ros2_python, ros_env, ros_side, start_bridge  # noqa: E402

from schemas import Header, Image  # noqa: E402
from services.common.bus import Node, wait_for_liveliness  # noqa: E402
from services.ros2 import convert  # noqa: E402
from services.task_cli.record import read_recording  # noqa: E402
from services.task_cli.stack import Stack, StackConfig  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
W, H = 640, 480


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def ms(xs: list[float]) -> dict:
    if not xs:
        return {}
    return {"n": len(xs), "median_ms": 1e3 * statistics.median(xs), "p95_ms": 1e3 * pct(xs, 0.95)}


def listen(bridge_pid: int, robot: str, topic: str, frames: int, rate: float,
           sent: list[int]) -> tuple[list, float]:
    """An rclpy latency listener on ``topic`` for ``frames`` frames: its latencies (the first 5,
    discovery, left out) and the bridge's CPU s per frame sent meanwhile."""
    listener = subprocess.Popen([str(ros2_python()), str(ROS_SIDE), "--ns", robot, "latency",
                                 "--topic", topic, "--frames", str(frames),
                                 "--seconds", str(frames / rate * 3 + 20)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ros_env(), text=True)
    c1, n1 = cpu_s(bridge_pid), sent[0]
    out, _err = listener.communicate(timeout=frames / rate * 3 + 60)
    return json.loads(out)["latency_s"][5:], (cpu_s(bridge_pid) - c1) / max(1, sent[0] - n1)


def image_path(frames: int, rate: float, tmp: Path, pixels: list[bytes]) -> dict:
    with Stack(StackConfig(services=(), log_dir=tmp / "router")) as s:
        robot = s.config.robot
        bridge = start_bridge(s.endpoint, robot, tmp / "bridge.log", "--compressed", "jpeg")
        try:
            with Node("bench", s.settings_for(robot, "camera"), liveliness=False,  # it is the camera
                      handle_signals=False, wait_s=10) as node:
                assert wait_for_liveliness(node.session, node.keys.alive("ros2"), 60), "no bridge"
                pub = node.publisher(node.keys.camera_image, Image, reliable=False)
                zlat: list[float] = []
                node.subscriber(node.keys.camera_image, Image,
                                on_message=lambda m: zlat.append(time.time() - m.header.stamp))
                stop = threading.Event()
                sent = [0]

                def publish() -> None:
                    period, t_next = 1.0 / rate, time.monotonic()
                    while not stop.is_set():
                        hdr = Header(stamp=time.time(), seq=sent[0], frame_id="camera_optical")
                        pub.put(Image(header=hdr, width=W, height=H, data=pixels[sent[0] % len(pixels)]))
                        sent[0] += 1
                        t_next += period
                        stop.wait(max(0.0, t_next - time.monotonic()))

                th = threading.Thread(target=publish, daemon=True)
                th.start()
                time.sleep(2.0)  # nobody in ROS 2 listens: what does the bridge cost?
                c0, t0 = cpu_s(bridge.pid), time.monotonic()
                time.sleep(5.0)
                idle_cpu = (cpu_s(bridge.pid) - c0) / (time.monotonic() - t0)
                zlat.clear()
                rlat, raw_cpu = listen(bridge.pid, robot, "camera/image_raw", frames, rate, sent)
                zlat_raw = zlat[5:]
                jlat, jpeg_cpu = listen(bridge.pid, robot, "camera/image_raw/compressed", frames, rate, sent)
                stop.set()
                th.join()
        finally:
            bridge.terminate()
            bridge.wait(10)
    return {"frames": len(rlat), "rate_hz": rate, "ros2": ms(rlat), "ros2_jpeg": ms(jlat),
            "zenoh": ms(zlat_raw),
            "added_median_ms": (ms(rlat).get("median_ms", 0) - ms(zlat_raw).get("median_ms", 0)),
            "bridge_cpu_ms_per_frame": 1e3 * raw_cpu, "bridge_cpu_ms_per_frame_jpeg": 1e3 * jpeg_cpu,
            "bridge_cpu_pct_idle": 100 * idle_cpu}


def encode_cost(pixels: list[bytes]) -> dict:
    """JPEG (quality 80) and PNG (level 3) of the same frames in this process: ms and bytes each."""
    out: dict = {"raw_bytes": W * H}
    for fmt in convert.COMPRESSED_FORMATS:
        t, n = [], []
        for i, px in enumerate(pixels):
            img = Image(header=Header(stamp=0.0, seq=i), width=W, height=H, data=px)
            t0 = time.perf_counter()
            tree = convert.compressed_image(img, fmt)
            t.append(time.perf_counter() - t0)
            n.append(len(tree.fields["data"]))  # type: ignore[arg-type]
        out[fmt] = {"median_ms": 1e3 * statistics.median(t), "median_bytes": statistics.median(n)}
    return out


def servo_and_bag(tmp: Path) -> tuple[dict, list[bytes]]:
    with Stack(StackConfig(mode="lockstep", log_dir=tmp / "stack")) as s:
        bridge = start_bridge(s.endpoint, s.config.robot, tmp / "bridge2.log")
        env = {**os.environ, "IBVS_ENDPOINT": s.endpoint, "IBVS_ROBOT": s.config.robot}
        rec_path = tmp / "flight.mcap"
        try:
            with Node("bench", s.settings, liveliness=False, handle_signals=False, wait_s=10) as node:
                assert wait_for_liveliness(node.session, node.keys.alive("ros2"), 60), "no bridge"
            cli = [sys.executable, "-m", "services.task_cli.cli"]
            subprocess.run([*cli, "reset", "-0.9,-0.5,2.0,18"], env=env, check=True, capture_output=True)
            rec_log = tmp / "record.log"
            rec = subprocess.Popen([*cli, "record", str(rec_path), "--images", "all"], env=env,
                                   stdout=rec_log.open("w"), stderr=subprocess.STDOUT, text=True)
            deadline = time.monotonic() + 60
            while "recording " not in rec_log.read_text() and time.monotonic() < deadline:
                time.sleep(0.1)  # the recorder says when its subscriber is declared
            time.sleep(0.5)
            out = ros_side("servo", "--tag", "0", "--depth", "1.0", ns=s.config.robot)
            time.sleep(0.5)
            rec.terminate()
            rec.wait(300)  # it writes (zstd) what it still holds
        finally:
            bridge.terminate()
            bridge.wait(10)
    (g,) = out["goals"]
    sizes = {}
    for name, extra in (("rosbag2_bytes", ()), ("rosbag2_jpeg_bytes", ("--compressed", "jpeg"))):
        bag = tmp / name
        subprocess.run([sys.executable, "-m", "services.task_cli.cli", "export", str(rec_path), "--ros2",
                        str(bag), *extra], check=True, capture_output=True)
        sizes[name] = sum(p.stat().st_size for p in bag.iterdir())
    frames = [m.data for m in read_recording(rec_path).messages("camera/image")]
    fox = rec_path.stat().st_size
    return {"status": g.get("status"), "goal_response_ms": 1e3 * (g["t_response"] - g["t_send"]),
            "first_feedback_ms": 1e3 * (g["t_first_fb"] - g["t_send"]) if g.get("t_first_fb") else None,
            "goal_to_result_s": g["t_result"] - g["t_send"], "feedbacks": g["feedback"],
            "foxglove_mcap_bytes": fox, **sizes, "rosbag2_over_foxglove": sizes["rosbag2_bytes"] / fox,
            "rosbag2_jpeg_over_foxglove": sizes["rosbag2_jpeg_bytes"] / fox, "frames": len(frames)}, frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="frames the ROS 2 listener takes")
    ap.add_argument("--rate", type=float, default=30.0, help="camera rate, Hz")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-ros2-") as d:
        tmp = Path(d)
        load0 = os.getloadavg()
        servo, pixels = servo_and_bag(tmp)
        res = {"servo": servo, "image": image_path(a.frames, a.rate, tmp, pixels),
               "encode": encode_cost(pixels), "load_before": load0, "load_after": os.getloadavg()}
    if a.json:
        json.dump(res, sys.stdout, indent=1)
        print()
        return
    im, sv, enc = res["image"], res["servo"], res["encode"]
    print(f"load average before {res['load_before'][0]:.1f}, after {res['load_after'][0]:.1f}")
    print(f"640x480 mono8 (the flight's frames) at {im['rate_hz']:g} Hz, {im['frames']} frames "
          "(median / p95, wall ms):")
    print(f"  zenoh subscriber              {im['zenoh']['median_ms']:7.2f} / {im['zenoh']['p95_ms']:7.2f}")
    print(f"  rclpy Image via ibvs ros2     {im['ros2']['median_ms']:7.2f} / {im['ros2']['p95_ms']:7.2f}"
          f"   (+{im['added_median_ms']:.2f} ms median)")
    jp = im["ros2_jpeg"]
    print(f"  rclpy CompressedImage (jpeg)  {jp['median_ms']:7.2f} / {jp['p95_ms']:7.2f}")
    print(f"  bridge CPU per frame: {im['bridge_cpu_ms_per_frame']:.2f} ms (Image listened to), "
          f"{im['bridge_cpu_ms_per_frame_jpeg']:.2f} ms (CompressedImage listened to); "
          f"{im['bridge_cpu_pct_idle']:.2f} % of a core while nobody listens")
    print(f"  encoding alone: jpeg {enc['jpeg']['median_ms']:.2f} ms, "
          f"{enc['jpeg']['median_bytes'] / 1e3:.1f} kB; "
          f"png {enc['png']['median_ms']:.2f} ms, {enc['png']['median_bytes'] / 1e3:.1f} kB "
          f"(raw {enc['raw_bytes'] / 1e3:.1f} kB)")
    print(f"Servo from rclpy (large case, lockstep): {sv['status']}; "
          f"goal response {sv['goal_response_ms']:.1f} ms, "
          f"first feedback {sv['first_feedback_ms']:.1f} ms, result after {sv['goal_to_result_s']:.2f} s "
          f"({sv['feedbacks']} feedbacks)")
    print(f"same flight, every frame ({sv['frames']}): Foxglove MCAP "
          f"{sv['foxglove_mcap_bytes'] / 1e6:.2f} MB,"
          f" rosbag2 {sv['rosbag2_bytes'] / 1e6:.2f} MB ({sv['rosbag2_over_foxglove']:.2f}x), rosbag2 with "
          f"--compressed jpeg {sv['rosbag2_jpeg_bytes'] / 1e6:.2f} MB "
          f"({sv['rosbag2_jpeg_over_foxglove']:.2f}x)")


if __name__ == "__main__":
    main()
