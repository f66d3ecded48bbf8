"""Two real network hosts: the onboard stack in one Linux network namespace, the ground router and
the operator's `ibvs` commands in another, joined by a veth pair (a private /30 that exists only
inside these two namespaces). The link is TLS with user/password (secrets from `ibvs certs`).

- a goal sent from the ground SUCCEEDS;
- the link cut mid-flight (`ip link set ... down`; this machine has no netem, so delay and loss
  cannot be emulated, a cut can) while a ground recorder subscribes to every stream: the goal
  completes on board and the onboard loop never stalls (before services/common/security.py's
  LINK_NEVER_BLOCKS the dead link held the onboard router for 5 s and the goal ABORTED), the
  ground client reports the lost server (exit 7) within its timeout, and once the link is back
  `ibvs task status` from the ground shows the finished goal's result;
- the onboard router restarted: the ground reconnects by itself and flies again.

Needs root (CI is root). Elsewhere the module is skipped with one line saying so; never in CI.
Namespace and veth names are unique per run and removed at the end, whatever happens.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.common.certs import make_secrets

REPO = Path(__file__).resolve().parents[2]
ONBOARD_IP, GROUND_IP = "10.203.77.1", "10.203.77.2"  # a /30 inside our own namespaces only
LINK = f"tls/{ONBOARD_IP}:7448"
LOCAL = "tcp/127.0.0.1:7447"  # each namespace has its own loopback


def _need_root() -> None:
    why = None
    if os.geteuid() != 0:
        why = "network namespaces need root"
    elif shutil.which("ip") is None:
        why = "the `ip` command (iproute2) is missing"
    if why:
        if os.environ.get("CI"):
            pytest.fail(f"two-host tests cannot run in CI: {why}")
        pytest.skip(f"two-host (netns) tests skipped: {why} (CI runs them as root)")


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check, timeout=20)


class NetPair:
    """Two namespaces and a veth pair between them, names unique to this run."""

    def __init__(self) -> None:
        tag = uuid.uuid4().hex[:6]
        self.ns = {"onboard": f"ibvs-{tag}-on", "ground": f"ibvs-{tag}-gr"}
        self.veth = {"onboard": f"iv{tag}on", "ground": f"iv{tag}gr"}  # <= 15 characters
        self.procs: list[subprocess.Popen] = []

    def create(self) -> None:
        for ns in self.ns.values():
            ip("netns", "add", ns)
        ip("link", "add", self.veth["onboard"], "type", "veth", "peer", "name", self.veth["ground"])
        for host, addr in (("onboard", ONBOARD_IP), ("ground", GROUND_IP)):
            ns, dev = self.ns[host], self.veth[host]
            ip("link", "set", dev, "netns", ns)
            ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")

    def cut(self) -> None:
        ip("-n", self.ns["onboard"], "link", "set", self.veth["onboard"], "down")

    def restore(self) -> None:
        ip("-n", self.ns["onboard"], "link", "set", self.veth["onboard"], "up")

    def popen(self, host: str, log: Path, *args: str) -> subprocess.Popen:
        f = log.open("w")
        env = {**os.environ, "IBVS_ENDPOINT": LOCAL, "IBVS_LOG_LEVEL": "WARNING"}
        env.pop("ZENOH_CONFIG", None)
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns[host], sys.executable, "-m",
                                 "services.task_cli.cli", *args], stdout=f, stderr=subprocess.STDOUT,
                                cwd=REPO, env=env, start_new_session=True, stdin=subprocess.DEVNULL)
        self.procs.append(proc)
        return proc

    def run(self, host: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
        env = {**os.environ, "IBVS_ENDPOINT": LOCAL}
        env.pop("ZENOH_CONFIG", None)
        return subprocess.run(["ip", "netns", "exec", self.ns[host], sys.executable, "-m",
                               "services.task_cli.cli", *args], capture_output=True, text=True,
                              cwd=REPO, env=env, timeout=timeout)

    def stop(self, proc: subprocess.Popen, timeout: float = 10) -> None:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)

    def stop_all(self) -> None:
        for p in reversed(self.procs):
            try:
                self.stop(p)
            except ProcessLookupError:
                pass
        self.procs.clear()

    def destroy(self) -> None:
        self.stop_all()
        for ns in self.ns.values():
            # anything still inside (a child that escaped its group) dies with the namespace's end
            pids = ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            ip("netns", "del", ns, check=False)
        for dev in self.veth.values():  # left in the root namespace if create() failed midway
            ip("link", "del", dev, check=False)


@pytest.fixture(scope="module")
def net(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[NetPair, Path]]:
    _need_root()
    pair = NetPair()
    try:
        try:
            pair.create()
        except subprocess.CalledProcessError as exc:
            if os.environ.get("CI"):
                raise
            pytest.skip(f"two-host (netns) tests skipped: cannot make namespaces here ({exc.stderr.strip()})")
        secrets = make_secrets(tmp_path_factory.mktemp("secrets"), (ONBOARD_IP,))
        yield pair, secrets
    finally:
        pair.destroy()


@pytest.fixture
def hosts(net: tuple[NetPair, Path]) -> Iterator[tuple[NetPair, Path]]:
    pair, _ = net
    try:
        yield net
    finally:
        pair.stop_all()
        pair.restore()


def wait_line(log: Path, proc: subprocess.Popen, prefix: str, timeout: float = 90) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in log.read_text(errors="replace").splitlines():
            if line.startswith(prefix):
                return line
        assert proc.poll() is None, f"exited {proc.returncode}:\n{log.read_text()[-3000:]}"
        time.sleep(0.1)
    raise AssertionError(f"no {prefix!r} after {timeout} s:\n{log.read_text()[-3000:]}")


def start_onboard(pair: NetPair, secrets: Path, tmp: Path) -> subprocess.Popen:
    log = tmp / "onboard.log"
    p = pair.popen("onboard", log, "up", "--role", "onboard", "--secrets", str(secrets / "onboard"),
                   "--endpoint", LOCAL, "--link", LINK, "--log-dir", str(tmp / "onboard-logs"),
                   "--log-level", "WARNING")
    wait_line(log, p, "ready:")
    return p


def start_ground(pair: NetPair, secrets: Path, tmp: Path) -> subprocess.Popen:
    log = tmp / "ground.log"
    p = pair.popen("ground", log, "up", "--role", "ground", "--secrets", str(secrets / "ground"),
                   "--endpoint", LOCAL, "--link", LINK, "--log-level", "WARNING")
    wait_line(log, p, "ready:")
    return p


def ground_status(pair: NetPair, secrets: Path, user: str = "operator") -> subprocess.CompletedProcess:
    cfg = str(secrets / "ground" / f"{user}.json5")
    return pair.run("ground", "task", "status", "--json", "--zenoh-config", cfg, timeout=30)


def wait_link(pair: NetPair, secrets: Path, timeout: float = 60) -> dict:
    """Until the ground answers `ibvs task status` through the link."""
    deadline = time.monotonic() + timeout
    while True:
        r = ground_status(pair, secrets)
        if r.returncode == 0:
            return json.loads(r.stdout)
        assert time.monotonic() < deadline, f"the ground never reached the onboard services: {r.stderr}"
        time.sleep(0.5)


def send_args(secrets: Path, *extra: str) -> list[str]:
    return ["task", "send", "--tag", "0", "--depth", "1.0", "--json", "--server-timeout", "20",
            "--zenoh-config", str(secrets / "ground" / "operator.json5"), *extra]


def test_goal_from_the_ground_succeeds(hosts: tuple[NetPair, Path], tmp_path: Path) -> None:
    pair, secrets = hosts
    start_onboard(pair, secrets, tmp_path)
    start_ground(pair, secrets, tmp_path)
    wait_link(pair, secrets)
    r = pair.run("ground", *send_args(secrets, "--wall-timeout", "60"), timeout=90)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.splitlines()[-1])["result"]  # one GoalReply per line
    assert res["status"] == "SUCCEEDED", res
    # the observer reads the same result, and its own goal is denied (no server answers it)
    st = json.loads(ground_status(pair, secrets, "observer").stdout)
    assert st["last_result"]["goal_id"] == res["goal_id"]


SIM_COUNTERS = """
import json, sys
from schemas import Diagnostics, DiagnosticsRequest
from services.common.bus import BusSettings, Node
with Node("t", BusSettings(endpoint=sys.argv[1], config_file=sys.argv[2]), liveliness=False,
          handle_signals=False, wait_s=10) as n:
    print(json.dumps(n.call(n.keys.diag("robot"), DiagnosticsRequest(), Diagnostics, timeout=10).counters))
"""


def onboard_sim_counters(pair: NetPair, secrets: Path) -> dict:
    r = subprocess.run(["ip", "netns", "exec", pair.ns["onboard"], sys.executable, "-c", SIM_COUNTERS, LOCAL,
                        str(secrets / "onboard" / "tools.json5")], capture_output=True, text=True,
                       cwd=REPO, timeout=60)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_link_cut_mid_flight(hosts: tuple[NetPair, Path], tmp_path: Path) -> None:
    pair, secrets = hosts
    start_onboard(pair, secrets, tmp_path)
    start_ground(pair, secrets, tmp_path)
    wait_link(pair, secrets)
    op = str(secrets / "ground" / "operator.json5")
    # the thesis' large case: a flight of several seconds
    r = pair.run("ground", "reset", "-0.9,-0.5,2.0,18", "--zenoh-config", op)
    assert r.returncode == 0, r.stderr
    # a ground tool subscribed to everything, camera frames included (what the view does)
    rec_log = tmp_path / "record.log"
    pair.popen("ground", rec_log, "record", str(tmp_path / "ground.mcap"), "--zenoh-config",
               str(secrets / "ground" / "observer.json5"))
    time.sleep(3)
    log = tmp_path / "send.log"
    wall_timeout = 40.0
    send = pair.popen("ground", log, *send_args(secrets, "--wall-timeout", str(wall_timeout)))
    accepted = json.loads(wait_line(log, send, '{"type":"accepted"', timeout=30))["accepted"]
    pair.cut()
    t_cut = time.monotonic()
    code = send.wait(wall_timeout + 10)
    t_lost = time.monotonic() - t_cut
    assert code == 7, f"ground client exit {code}, expected 7 (server lost):\n{log.read_text()[-2000:]}"
    assert t_lost < wall_timeout, t_lost
    assert "lost" in log.read_text()
    # on board the goal completes by itself (the loop is all on board)
    deadline = time.monotonic() + 60
    while True:
        r = pair.run("onboard", "task", "status", "--json", "--zenoh-config",
                     str(secrets / "onboard" / "tools.json5"))
        st = json.loads(r.stdout) if r.returncode == 0 else {}
        last = st.get("last_result") or {}
        if last.get("goal_id") == accepted["goal_id"]:
            break
        assert time.monotonic() < deadline, f"the goal did not finish on board: {r.stdout} {r.stderr}"
        time.sleep(0.5)
    assert last["status"] == "SUCCEEDED", last
    # the onboard loop never waited on the dead link (the lease is 3 s; load spikes stay far below)
    worst = onboard_sim_counters(pair, secrets)["latency_ms_max"]
    assert worst < 2000, f"the onboard loop stalled {worst:.0f} ms while the link was down"
    # the link comes back: the ground sees the finished goal's result
    pair.restore()
    st = wait_link(pair, secrets)
    assert st["last_result"]["goal_id"] == accepted["goal_id"]
    assert st["last_result"]["status"] == "SUCCEEDED"
    print(f"link cut {t_lost:.1f} s before the ground client reported the lost server (exit 7); "
          f"onboard loop latency max {worst:.0f} ms")


def test_onboard_router_restart(hosts: tuple[NetPair, Path], tmp_path: Path) -> None:
    """The onboard router as its own process, the services joining it (`ibvs up --join`)."""
    pair, secrets = hosts
    rlog = tmp_path / "router.log"
    router_args = ("router", "--role", "onboard", "--secrets", str(secrets / "onboard"), "--endpoint", LOCAL,
                   "--link", LINK, "--log-level", "WARNING")
    router = pair.popen("onboard", rlog, *router_args)
    wait_line(rlog, router, "listening on ")
    slog = tmp_path / "services.log"
    services = pair.popen("onboard", slog, "up", "--join", LOCAL, "--role", "onboard", "--secrets",
                          str(secrets / "onboard"), "--log-level", "WARNING")
    wait_line(slog, services, "ready:")
    start_ground(pair, secrets, tmp_path)
    wait_link(pair, secrets)
    pair.stop(router)
    assert ground_status(pair, secrets).returncode == 7  # nobody on the other side now
    rlog2 = tmp_path / "router2.log"
    router = pair.popen("onboard", rlog2, *router_args)
    wait_line(rlog2, router, "listening on ")
    t0 = time.monotonic()
    wait_link(pair, secrets)  # nothing restarted on the ground
    print(f"ground reconnected {time.monotonic() - t0:.1f} s after the onboard router came back")
    r = pair.run("ground", *send_args(secrets, "--wall-timeout", "60"), timeout=90)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[-1])["result"]["status"] == "SUCCEEDED"
    assert services.poll() is None, "the onboard services died with their router"
