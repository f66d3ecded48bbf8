"""Crash-only and command authority (issue 27): what they cost.

    .venv/bin/python bench/trust.py              # a table
    .venv/bin/python bench/trust.py --json       # one JSON object
    .venv/bin/python bench/trust.py --mac-only   # the in-process part only (no stack)

- ``mac``: the lease's per-command cost, in process: the controller's ``Commander.stamp`` (model
  copy, msgpack encoding, HMAC-SHA256) and the vehicle's check (``CommanderLock.why_not``: the same
  encoding and HMAC, constant-time compare, nonce), medians over N commands, beside a plain
  ``model_copy`` + ``encode`` of the same Twist (what stamping cost before the lease);
- ``restart``: a realtime stack under the supervisor (``--restart on-failure``, backoff 0.5 s):
  each service SIGKILLed in turn, the wall seconds from the kill to its liveliness token back
  (backoff + process start + the service's own start), one kill each per ``--repeat``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from schemas import Header, LeaseRequest, Twist, Vector3, encode  # noqa: E402
from services.robot.commander import CommanderLock, twist_mac  # noqa: E402


def bench_mac(n: int) -> dict:
    lock = CommanderLock()
    grant = lock.on_lease(LeaseRequest(commander="bench"))
    base = Twist(header=Header(stamp=1.0, seq=1, frame_id="heading"), linear=Vector3(x=0.1, y=-0.05, z=0.02),
                 angular=Vector3(z=0.01))
    plain, stamp, check = [], [], []
    for i in range(1, n + 1):
        t0 = time.perf_counter()
        encode(base.model_copy(update={"commander": "bench", "nonce": i}))
        t1 = time.perf_counter()
        t = base.model_copy(update={"commander": "bench", "nonce": i, "mac": ""})
        t = t.model_copy(update={"mac": twist_mac(grant.secret, t)})
        t2 = time.perf_counter()
        ok = lock.why_not(t) is None
        t3 = time.perf_counter()
        assert ok
        plain.append(t1 - t0)
        stamp.append(t2 - t1)
        check.append(t3 - t2)
    us = 1e6
    return {"commands": n, "plain_copy_encode_us": statistics.median(plain) * us,
            "stamp_us": statistics.median(stamp) * us, "check_us": statistics.median(check) * us,
            "per_command_us": (statistics.median(stamp) + statistics.median(check)) * us,
            "loop_period_ms": 1000 / 30}


def bench_restart(repeat: int) -> dict:
    from services.common.bus import wait_for_liveliness
    from services.common.cli_session import cli_node
    from services.task_cli.stack import Stack, StackConfig
    from services.task_cli.supervisor import RestartPolicy

    out: dict[str, list[float]] = {"detector": [], "controller": [], "sim": []}
    cfg = StackConfig(mode="realtime", restart=RestartPolicy("on-failure", backoff_s=0.5))
    with Stack(cfg) as stack, cli_node(stack.settings, "bench-trust") as node:
        router = stack.child("router").proc.pid
        for _ in range(repeat):
            for name in out:
                token = "robot" if name == "sim" else name
                old = stack.child(name).proc
                old.send_signal(signal.SIGKILL)
                t0 = time.monotonic()
                old.wait(10)
                while not (wait_for_liveliness(node.session, node.keys.alive(token), 0.05)
                           and stack.child(name).proc.pid != old.pid):
                    if time.monotonic() - t0 > 60:
                        raise RuntimeError(f"{name} not back after 60 s")
                out[name].append(time.monotonic() - t0)
                time.sleep(2.0)  # settle (a restart is not a load test)
        assert stack.child("router").proc.pid == router
    return {"backoff_s": 0.5, "repeat": repeat,
            **{f"{k}_back_s": statistics.median(v) for k, v in out.items()},
            "samples_s": out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--commands", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--mac-only", action="store_true")
    a = ap.parse_args()
    res = {"mac": bench_mac(a.commands)}
    if not a.mac_only:
        res["restart"] = bench_restart(a.repeat)
    if a.json:
        print(json.dumps(res, indent=2))
        return
    m = res["mac"]
    print(f"lease MAC, median of {m['commands']} commands: stamp {m['stamp_us']:.1f} us + vehicle check "
          f"{m['check_us']:.1f} us = {m['per_command_us']:.1f} us a command "
          f"(plain copy+encode {m['plain_copy_encode_us']:.1f} us; loop period {m['loop_period_ms']:.1f} ms)")
    if "restart" in res:
        r = res["restart"]
        for k in ("detector", "controller", "sim"):
            print(f"restart {k:10s}: back {r[f'{k}_back_s']:.2f} s after SIGKILL "
                  f"(median of {r['repeat']}; backoff {r['backoff_s']} s included)")


if __name__ == "__main__":
    main()
