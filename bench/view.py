"""The web console's cost: frames delivered to a page, the view server's CPU, and the control
loop's latency with and without a page open, side by side in one run.

    python bench/view.py                     # 2 x (no page, page) windows of 10 s, table
    python bench/view.py --seconds 30 --json
    python bench/view.py --screenshot docs/view.png   # also: the page mid-flight, as a PNG

One realtime stack (camera 30 Hz, 640x480) with goals running the whole time, one `ibvs view`
process, headless Chromium (Debian's, via Playwright) opening the page in alternate windows.
- frames/s delivered: frames the page decoded and drew (its own counter), per wall second.
- view CPU: the view server process's user+system CPU time over the window, % of one core.
- control loop latency: wall time from the sim's publication of frame k (its imu sample at the
  frame's stamp, sent just before the image) to the cmd_vel answering frame k, both received by
  this script; p50 and p99 per condition over all its windows. The sim's own misses (frames not
  answered within one period) are read from diag/sim for each window.
Expect noise on a loaded 2-core box: Chromium itself competes with the stack for the cores.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas import Diagnostics, DiagnosticsRequest, Imu, ResetRequest, ResetResponse, Twist  # noqa: E402
from services.common.cli_session import cli_node  # noqa: E402
from services.task_cli.stack import Stack, StackConfig, ibvs_argv  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from loop import goals_forever  # noqa: E402  (the same goal load as bench/loop.py)

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TICK = os.sysconf("SC_CLK_TCK")
# alternate windows: nobody watching; a receive-only WebSocket client (the server's image path
# alone); a real page in Chromium (decoding and drawing every frame on the same 2 cores)
CONDITIONS = ("no page", "ws client", "page")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


class LatencyProbe:
    """Frame k's imu sample (same stamp, sent just before the image) -> the cmd_vel for k."""

    def __init__(self, node) -> None:  # noqa: ANN001
        self.lock = threading.Lock()
        self.imu_wall: dict[float, float] = {}
        self.samples: list[float] | None = None
        node.subscriber(node.keys.imu, Imu, on_message=self._imu)
        node.subscriber(node.keys.cmd_vel, Twist, on_message=self._cmd)

    def _imu(self, m: Imu) -> None:
        with self.lock:
            self.imu_wall[m.header.stamp] = time.monotonic()  # the last one at a stamp: the frame's
            if len(self.imu_wall) > 2000:
                for k in sorted(self.imu_wall)[:1000]:
                    del self.imu_wall[k]

    def _cmd(self, m: Twist) -> None:
        now = time.monotonic()
        with self.lock:
            t = self.imu_wall.pop(m.header.stamp, None)  # the first answer to a frame counts
            if t is not None and self.samples is not None:
                self.samples.append(now - t)

    def start(self) -> None:
        with self.lock:
            self.samples = []

    def stop(self) -> list[float]:
        with self.lock:
            xs, self.samples = self.samples or [], None
        return xs


def tree_cpu(marker: str) -> dict[int, float]:
    """CPU seconds per process, for every process whose command line holds ``marker`` and their
    descendants (Chromium's browser, renderer, GPU and utility processes)."""
    parent: dict[int, int] = {}
    roots: set[int] = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if marker in (d / "cmdline").read_bytes().decode(errors="replace"):
                roots.add(int(d.name))
        except OSError:
            continue
    tree, grew = set(roots), True
    while grew:
        new = {p for p, pp in parent.items() if pp in tree and p not in tree}
        tree |= new
        grew = bool(new)
    out = {}
    for pid in tree:
        try:
            out[pid] = cpu_s(pid)
        except OSError:
            continue
    return out


def tree_cpu_delta(before: dict[int, float], after: dict[int, float]) -> float:
    """CPU seconds used between two :func:`tree_cpu` readings (processes started meanwhile from 0;
    those that ended meanwhile are not counted: a closed page's last moments are lost)."""
    return sum(max(0.0, c - before.get(pid, 0.0)) for pid, c in after.items())


def ws_client_main(url: str, seconds: float) -> None:
    """A page that only receives (no decoding, no drawing): the view server's own cost."""
    import asyncio

    import aiohttp

    async def run() -> None:
        async with aiohttp.ClientSession() as http, http.ws_connect(url + "ws") as ws:
            print("ready", flush=True)
            n, t0 = 0, time.monotonic()
            while (left := seconds - (time.monotonic() - t0)) > 0:
                try:
                    msg = await ws.receive(timeout=left)
                except TimeoutError:
                    break
                if msg.type == aiohttp.WSMsgType.BINARY:
                    n += 1
                    await ws.send_str('{"type": "ack"}')  # as the page does once it drew a frame
            print(json.dumps({"frames": n, "wall_s": time.monotonic() - t0}), flush=True)

    asyncio.run(run())


def pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def diag(node, service: str) -> Diagnostics:  # noqa: ANN001
    return node.call(node.keys.diag(service), DiagnosticsRequest(), Diagnostics, timeout=5)


def start_view(stack: Stack, log: Path) -> tuple[subprocess.Popen, str]:
    with log.open("w") as err:
        proc = subprocess.Popen(ibvs_argv("view", "--port", "0", "--endpoint", stack.endpoint,
                                          "--robot", stack.config.robot, "--log-level", "WARNING"),
                                stdout=subprocess.PIPE, stderr=err, text=True, start_new_session=True)
    line = proc.stdout.readline() if proc.stdout else ""
    m = re.search(r"(http://\S+/)", line)
    if m is None:
        proc.kill()
        raise SystemExit(f"ibvs view did not start: {line!r} {log.read_text()[-2000:]}")
    return proc, m.group(1)


def window(kind: str, seconds: float, ctx, url: str, node, probe: LatencyProbe, view_pid: int,  # noqa: ANN001
           marker: str) -> dict:
    page = client = None
    if kind == "page":
        page = ctx.new_page()
        page.goto(url)
        page.wait_for_function("window.ibvsView.frames >= 5", timeout=30_000)
    elif kind == "ws client":
        client = subprocess.Popen([sys.executable, __file__, "--ws-client", url, "--seconds", str(seconds)],
                                  stdout=subprocess.PIPE, text=True)
        assert client.stdout is not None and client.stdout.readline().strip() == "ready"
    s0 = diag(node, "robot")
    c0, b0, t0 = cpu_s(view_pid), tree_cpu(marker), time.monotonic()
    f0 = page.evaluate("window.ibvsView.frames") if page else 0
    probe.start()
    time.sleep(seconds)
    lat = probe.stop()
    wall = time.monotonic() - t0
    c1, b1 = cpu_s(view_pid), tree_cpu(marker)
    f1 = page.evaluate("window.ibvsView.frames") if page else 0
    s1 = diag(node, "robot")
    fps = (f1 - f0) / wall if page else None
    if page is not None:
        page.close()
    if client is not None:
        out, _ = client.communicate(timeout=30)
        got = json.loads(out.strip().splitlines()[-1])
        fps = got["frames"] / got["wall_s"]
    published = s1.counters["frames_published"] - s0.counters["frames_published"]
    return {"kind": kind, "wall_s": wall, "latency_s": lat, "page_fps": fps,
            "view_cpu_pct": 100.0 * (c1 - c0) / wall,
            "chromium_cpu_pct": 100.0 * tree_cpu_delta(b0, b1) / wall,
            "sim_fps": published / wall,
            "sim_misses": int(s1.counters["misses"] - s0.counters["misses"]),
            "sim_dropped": int(s1.counters["frames_dropped"] - s0.counters["frames_dropped"])}


def screenshot(ctx, url: str, node, path: Path) -> None:  # noqa: ANN001
    """The page flying the thesis' large case from its own click and Servo, mid-flight."""
    r = node.call(node.keys.sim_reset, ResetRequest(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18)),
                  ResetResponse, timeout=10)
    assert r.ok, r.message
    page = ctx.new_page()
    page.set_viewport_size({"width": 1280, "height": 880})
    page.goto(url)
    page.wait_for_function("(window.ibvsView.tags || {detections: []}).detections.some(d => d.id === 0)",
                           timeout=30_000)
    time.sleep(1.0)
    u, v = page.evaluate("window.ibvsView.tags.detections.find(d => d.id === 0).center")
    box = page.get_by_test_id("camera").bounding_box()
    page.mouse.click(box["x"] + (u + 0.5) * box["width"] / 640, box["y"] + (v + 0.5) * box["height"] / 480)
    page.get_by_role("button", name="Servo").click()
    page.wait_for_function("window.ibvsView.points.length > 75 && window.ibvsView.servo.state === 'running'",
                           timeout=60_000)
    path.parent.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(path))
    page.get_by_role("button", name="Cancel").click()
    page.close()


def summary(rows: list[dict], kind: str) -> dict:
    rs = [r for r in rows if r["kind"] == kind]
    lat = [x for r in rs for x in r["latency_s"]]
    p50, p99 = pct(lat, 0.5), pct(lat, 0.99)
    out = {"latency_ms_p50": p50 * 1e3 if p50 is not None else None,
           "latency_ms_p99": p99 * 1e3 if p99 is not None else None, "latency_samples": len(lat),
           "view_cpu_pct_median": statistics.median(r["view_cpu_pct"] for r in rs),
           "sim_fps_median": statistics.median(r["sim_fps"] for r in rs),
           "sim_misses": sum(r["sim_misses"] for r in rs), "sim_dropped": sum(r["sim_dropped"] for r in rs)}
    if kind != "no page":
        out["frames_per_s_median"] = statistics.median(r["page_fps"] for r in rs)
    out["chromium_cpu_pct_median"] = statistics.median(r["chromium_cpu_pct"] for r in rs)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="wall s per condition (split in 2 windows)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--screenshot", type=Path, default=None, help="also save the page mid-flight (PNG)")
    ap.add_argument("--ws-client", metavar="URL", help=argparse.SUPPRESS)  # the receive-only client
    args = ap.parse_args()
    if args.ws_client:
        ws_client_main(args.ws_client, args.seconds)
        return
    log = (lambda *a: print(*a, file=sys.stderr)) if args.json else print
    from playwright.sync_api import sync_playwright

    cfg = StackConfig(mode="realtime", log_level="WARNING")
    with Stack(cfg) as stack, cli_node(stack.settings, "bench") as node, \
            tempfile.TemporaryDirectory(prefix="ibvs-bench-view-") as tmp:
        view, url = start_view(stack, Path(tmp) / "view.log")
        try:
            probe = LatencyProbe(node)
            r = node.call(node.keys.sim_reset, ResetRequest(x=-0.9, y=-0.5, z=2.0, yaw=math.radians(18)),
                          ResetResponse, timeout=10)
            assert r.ok, r.message
            stop = threading.Event()
            results: list[str] = []
            goals = threading.Thread(target=lambda: results.extend(goals_forever(node, stop)), daemon=True)
            goals.start()
            marker = str(Path(tmp) / "chromium-profile")
            with sync_playwright() as pw:
                ctx = pw.chromium.launch_persistent_context(
                    marker, executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True,
                    viewport={"width": 1280, "height": 880})
                time.sleep(2.0)  # warm-up: first goal accepted
                rows = []
                for i in range(2 * len(CONDITIONS)):
                    kind = CONDITIONS[i % len(CONDITIONS)]
                    row = window(kind, args.seconds / 2, ctx, url, node, probe, view.pid, marker)
                    rows.append(row)
                    lat = row["latency_s"]
                    p99 = pct(lat, 0.99)
                    log(f"  {kind:>9}: {len(lat)} frames answered, latency p99 "
                        f"{p99 * 1e3 if p99 else float('nan'):.1f} ms, view CPU {row['view_cpu_pct']:.1f} %, "
                        f"chromium CPU {row['chromium_cpu_pct']:.1f} %"
                        + ("" if row["page_fps"] is None else f", {row['page_fps']:.1f} frames/s delivered"))
                stop.set()
                goals.join(20)
                if args.screenshot is not None:
                    screenshot(ctx, url, node, args.screenshot)
                    log(f"screenshot: {args.screenshot}")
                ctx.close()
        finally:
            view.terminate()
            view.wait(10)
    res = {k: summary(rows, k) for k in CONDITIONS}
    a, w, b = res["no page"], res["ws client"], res["page"]

    def ratio(x: dict) -> float | None:
        p99, base = x["latency_ms_p99"], a["latency_ms_p99"]
        return p99 / base if p99 and base else None

    out = {"camera": "640x480 at 30 Hz, realtime", "window_s": args.seconds / 2,
           "no_page": a, "ws_client": w, "page": b,
           "latency_p99_ratio_ws_client_vs_no_page": ratio(w), "latency_p99_ratio_page_vs_no_page": ratio(b),
           "windows": [{**{k: v for k, v in r.items() if k != "latency_s"},
                        "latency_ms_p99": (pct(r["latency_s"], 0.99) or 0.0) * 1e3} for r in rows],
           "goal_results": results, "target_page_fps": 15.0, "target_met": b["frames_per_s_median"] >= 15.0,
           "load_average": os.getloadavg()}
    if args.json:
        print(json.dumps(out))
        return
    print(f"frames/s delivered: page {b['frames_per_s_median']:.1f} (target >= 15), "
          f"receive-only client {w['frames_per_s_median']:.1f}")
    print(f"view server CPU (% of a core): no page {a['view_cpu_pct_median']:.1f}, "
          f"client {w['view_cpu_pct_median']:.1f}, page {b['view_cpu_pct_median']:.1f}; "
          f"chromium {b['chromium_cpu_pct_median']:.1f}")
    for name, x in (("no page", a), ("ws client", w), ("page", b)):
        r = ratio(x)
        print(f"control loop latency {name:>9}: p50 {x['latency_ms_p50']:.1f} ms, "
              f"p99 {x['latency_ms_p99']:.1f} ms (x{r:.2f}), sim misses {x['sim_misses']}, "
              f"{x['latency_samples']} frames answered")
    print(f"load average {os.getloadavg()[0]:.1f} (2 cores)")


if __name__ == "__main__":
    main()
