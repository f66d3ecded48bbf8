"""Crash-only and command authority (issue 27): what they cost.

    .venv/bin/python bench/trust.py              # a table
    .venv/bin/python bench/trust.py --json       # one JSON object
    .venv/bin/python bench/trust.py --mac-only   # the in-process part only (no stack)
    .venv/bin/python bench/trust.py --only auth,loop   # the closed bus's cost only

- ``mac``: the lease's per-command cost, in process: the controller's ``Commander.stamp`` (model
  copy, msgpack encoding, HMAC-SHA256) and the vehicle's check (``CommanderLock.why_not``: the same
  encoding and HMAC, constant-time compare, nonce), medians over N commands, beside a plain
  ``model_copy`` + ``encode`` of the same Twist (what stamping cost before the lease);
- ``restart``: a realtime stack under the supervisor (``--restart on-failure``, backoff 0.5 s):
  each service SIGKILLed in turn, the wall seconds from the kill to its liveliness token back
  (backoff + process start + the service's own start), one kill each per ``--repeat``;
- ``auth``: what the closed bus (usrpwd + the services' access list, evaluated by the router on
  every message) costs a message: two `ibvs router` processes, one open, one closed (``--users``),
  the same ping-pong through each, interleaved in blocks (open, closed, open, ...): a 100 B
  ``state`` answered by a ``cmd_vel`` (vehicle -> controller -> vehicle) and a 640x480 mono8
  ``camera/image`` answered by ``tags`` (camera -> detector -> camera); round-trip medians;
- ``loop``: the loop's camera-to-command latency in realtime (bench/loop.py's window at 30 Hz),
  ``--insecure`` and closed stacks alternated (open, closed, open, closed), medians and ratio.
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
sys.path.insert(0, str(REPO / "bench"))  # bench/loop.py: the loop window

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


def _router(users: Path | None) -> tuple[object, str]:
    import subprocess

    args = [sys.executable, "-m", "services.task_cli.cli", "router", "--endpoint", "tcp/127.0.0.1:0",
            "--log-level", "WARNING", *(["--users", str(users)] if users else [])]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=REPO)
    line = proc.stdout.readline()
    if not line.startswith("listening on "):
        proc.kill()
        raise RuntimeError(f"router did not start: {line!r}")
    return proc, line.split("listening on ", 1)[1].strip()


class _PingPong:
    """``pinger`` puts on ``ask``; ``echo`` answers each sample on ``answer``; wall round trip."""

    def __init__(self, endpoint: str, creds, ask: str, answer: str, pinger: str, echo: str) -> None:
        import threading

        import zenoh

        from services.common.bus import BusSettings, make_config

        def session(user: str):
            cfg_file = creds.client_file(user) if creds is not None else None
            return zenoh.open(make_config(BusSettings(endpoint=endpoint, config_file=cfg_file)))

        self.ask, self.answer = ask, answer
        self.a, self.b = session(pinger), session(echo)
        self.back = threading.Event()
        pub_answer = self.b.declare_publisher(answer, congestion_control=zenoh.CongestionControl.BLOCK,
                                              express=True)
        self._subs = [self.b.declare_subscriber(ask, lambda _s: pub_answer.put(b"x" * 64)),
                      self.a.declare_subscriber(answer, lambda _s: self.back.set())]
        self.pub = self.a.declare_publisher(ask, congestion_control=zenoh.CongestionControl.BLOCK,
                                            express=True)
        self._keep = pub_answer
        time.sleep(0.5)  # declarations routed

    def round_trips(self, payload: bytes, n: int) -> list[float]:
        out = []
        for _ in range(n):
            self.back.clear()
            t0 = time.perf_counter()
            self.pub.put(payload)
            if not self.back.wait(2.0):
                raise RuntimeError(f"no answer on {self.answer}: denied by the access list?")
            out.append(time.perf_counter() - t0)
        return out

    def close(self) -> None:
        self.a.close()
        self.b.close()


def bench_auth(n: int, blocks: int = 5) -> dict:
    from services.common.credentials import RunCredentials

    creds = RunCredentials.make()
    routers = {"open": _router(None), "closed": _router(creds.users)}
    cases = {"small_100B": ("state", "cmd_vel", "vehicle", "controller", bytes(100)),
             "image_307kB": ("camera/image", "tags", "camera", "detector", bytes(640 * 480))}
    res: dict = {}
    try:
        for case, (ask, answer, pinger, echo, payload) in cases.items():
            pp = {m: _PingPong(ep, creds if m == "closed" else None, f"ibvs/bench/{ask}",
                               f"ibvs/bench/{answer}", pinger, echo) for m, (_p, ep) in routers.items()}
            samples: dict[str, list[float]] = {"open": [], "closed": []}
            for m in pp:
                pp[m].round_trips(payload, 50)  # warm-up
            for _ in range(blocks):
                for m in pp:
                    samples[m] += pp[m].round_trips(payload, n // blocks)
            for p in pp.values():
                p.close()
            med = {m: statistics.median(v) * 1e6 for m, v in samples.items()}
            res[case] = {"round_trips": len(samples["open"]), "open_us": med["open"],
                         "closed_us": med["closed"],
                         "closed_over_open": med["closed"] / med["open"],
                         "cost_per_message_us": (med["closed"] - med["open"]) / 2}  # two messages a trip
    finally:
        for proc, _ep in routers.values():
            proc.terminate()
            proc.wait(10)
        creds.remove()
    return res


def bench_loop(seconds: float, rounds: int) -> dict:
    from loop import run_rate

    rows: dict[str, list[dict]] = {"insecure": [], "closed": []}
    for _ in range(rounds):
        for m in rows:
            rows[m].append(run_rate(30.0, seconds, lambda *_: None, insecure=(m == "insecure")))
    out: dict = {"rate_hz": 30.0, "seconds": seconds, "rounds": rounds}
    for m, rs in rows.items():
        out[m] = {"latency_ms_median": statistics.median(r["latency_ms_median"] for r in rs),
                  "latency_ms_p99": statistics.median(r["latency_ms_p99"] for r in rs),
                  "frames_answered_late": sum(r["frames_answered_late"] for r in rs),
                  "frames_published": sum(r["frames_published"] for r in rs)}
    out["closed_over_insecure_median"] = (out["closed"]["latency_ms_median"]
                                          / out["insecure"]["latency_ms_median"])
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--commands", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--mac-only", action="store_true")
    ap.add_argument("--only", default="mac,restart,auth,loop", help="comma-separated parts to run")
    ap.add_argument("--round-trips", type=int, default=2000, help="auth: round trips per bus and case")
    ap.add_argument("--seconds", type=float, default=10.0, help="loop: window per stack")
    ap.add_argument("--rounds", type=int, default=2, help="loop: stacks of each kind, alternated")
    a = ap.parse_args()
    parts = {"mac"} if a.mac_only else set(a.only.split(","))
    res: dict = {"load_before": os.getloadavg()}
    if "mac" in parts:
        res["mac"] = bench_mac(a.commands)
    if "restart" in parts:
        res["restart"] = bench_restart(a.repeat)
    if "auth" in parts:
        res["auth"] = bench_auth(a.round_trips)
    if "loop" in parts:
        res["loop"] = bench_loop(a.seconds, a.rounds)
    res["load_after"] = os.getloadavg()
    if a.json:
        print(json.dumps(res, indent=2))
        return
    print("load average before: " + " ".join(f"{x:.2f}" for x in res["load_before"]))
    if "auth" in res:
        for case, r in res["auth"].items():
            print(f"closed bus, {case}: round trip median open {r['open_us']:.0f} us, "
                  f"closed {r['closed_us']:.0f} us "
                  f"(x{r['closed_over_open']:.2f}; {r['cost_per_message_us']:+.0f} us a message; "
                  f"{r['round_trips']} trips each, interleaved)")
    if "loop" in res:
        r = res["loop"]
        for m in ("insecure", "closed"):
            print(f"loop at 30 Hz, {m:8s}: camera-to-command latency median "
                  f"{r[m]['latency_ms_median']:.2f} ms, "
                  f"p99 {r[m]['latency_ms_p99']:.2f} ms, {r[m]['frames_answered_late']} late of "
                  f"{r[m]['frames_published']} (median of {r['rounds']} x {r['seconds']:g} s, alternated)")
        print(f"loop latency closed / insecure: x{r['closed_over_insecure_median']:.3f}")
    print("load average after: " + " ".join(f"{x:.2f}" for x in res["load_after"]))
    if "mac" not in res:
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
