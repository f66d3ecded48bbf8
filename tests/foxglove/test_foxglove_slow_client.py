"""A slow client gets the newest camera frames, not a growing backlog (``ibvs foxglove``)."""

from __future__ import annotations

import json
import os
import queue
import re
import subprocess
import threading
import time
from pathlib import Path

from foxglove_testing import NODE_DIR, node_binary

from schemas import Diagnostics, DiagnosticsRequest, Header, Image
from services.common.bus import Node

RATE_HZ = 20.0
W, H = 640, 480  # 300 kB frames: the kernel's socket buffers hold only a few


def _wait_log(spawn, proc, pattern: str, timeout: float = 30.0) -> re.Match:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(pattern, spawn.log_of(proc))
        if m:
            return m
        assert proc.poll() is None, spawn.log_of(proc)
        time.sleep(0.1)
    raise AssertionError(spawn.log_of(proc))


def test_paused_client_gets_the_newest_frame(node: Node, spawn, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    nodejs = node_binary()
    srv = spawn("foxglove", "--port", "0", "--backlog", "16")
    port = int(_wait_log(spawn, srv, r"foxglove server on ws://127\.0\.0\.1:(\d+)").group(1))
    argv = [nodejs, "slow_client.mjs", f"ws://127.0.0.1:{port}", node.keys.ns, str(RATE_HZ)]
    client = subprocess.Popen(argv, cwd=NODE_DIR, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    assert client.stdin is not None and client.stdout is not None
    pub = node.publisher(node.keys.camera_image, Image)
    seq = 0

    def frame() -> None:
        nonlocal seq
        hdr = Header(stamp=seq / RATE_HZ, seq=seq, frame_id="camera_optical")
        pub.put(Image(header=hdr, width=W, height=H, data=os.urandom(W * H)))
        seq += 1

    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(ln) for ln in client.stdout], daemon=True).start()  # type: ignore[union-attr]
    try:
        line, deadline = "", time.monotonic() + 30
        while "paused" not in line and time.monotonic() < deadline:  # frames until the client has one
            frame()
            time.sleep(0.1)
            while not lines.empty():
                line += lines.get()
        assert "paused" in line, line
        n_paused = 200
        for _ in range(n_paused):  # while the client reads nothing
            frame()
            time.sleep(0.005)
        stalled_until = seq - 1
        time.sleep(2.0)  # the server has sent what it could
        client.stdin.write("resume\n")
        client.stdin.flush()
        for _ in range(30):  # the stream goes on, as a camera's does
            frame()
            time.sleep(1 / RATE_HZ)
        newest = seq - 1
        client.wait(60)
        out = ""
        time.sleep(0.2)
        while not lines.empty():
            out += lines.get()
    finally:
        if client.poll() is None:
            client.kill()
    report = json.loads([ln for ln in (line + out).splitlines() if '"report"' in ln][-1])
    after = report["after"]
    with Node("probe", node.settings, liveliness=False, handle_signals=False) as probe:
        diag = probe.call(node.keys.diag("foxglove"), DiagnosticsRequest(), Diagnostics).counters
    stale = [s for s in after if s <= stalled_until]
    print(f"client stalled for {n_paused} frames of {W}x{H}: after resuming it got {len(stale)} of them "
          f"(seq {stale[:1]}..{stale[-1:]}), then {len(after) - len(stale)} live ones; server {diag}")
    assert after and after[-1] == newest, (after, newest)  # live again: the newest frame arrives
    # not the backlog of the stall: at most the server's queue (16) plus what the sockets buffered
    assert len(stale) <= 60 < n_paused, after
