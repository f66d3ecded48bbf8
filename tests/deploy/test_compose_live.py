"""The docker compose stack for real: `make compose-test` (deploy/compose_test.sh).

Build, `up -d --wait`, closed by default (a client with no credentials, another user of the host
and the detector's credential putting `cmd_vel` are refused; each container reads only its own
file), flights from the host (no flags: the run's tools credential) and from `compose run`, a
killed detector, a restarted router, `down`; on a fresh project name and a free router port. Run by
`make compose-test` (IBVS_COMPOSE_TEST=1, after it made sure an engine, the compose plugin and a
base image are there); `make test` skips it. The steps depend on each other: the class runs them
in order on one stack. Figures (times, sizes, flight results, flights flown again) are printed at
the end and written to IBVS_COMPOSE_JSON when set: measured, never asserted. The static checks of
the same files are tests/deploy/test_compose.py.
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from compose_testing import COMPOSE, STACK, defaults_env
from ibvs_testing import REPO

LARGE = "-0.9,-0.5,2.0,18"  # the thesis' large case, `ibvs reset X,Y,Z,YAW_DEG` (flight.THESIS_SCENARIOS)
GOAL_ARGS = ("task", "send", "--tag", "0", "--depth", "1", "--json")


def free_port() -> int:

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def docker(*args: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(["docker", *args], capture_output=True, text=True, timeout=timeout)
    if check:
        assert r.returncode == 0, (f"docker {' '.join(args)}: rc {r.returncode}\n"
                                  f"{r.stdout[-2000:]}\n{r.stderr[-3000:]}")
    return r


def docker_time(stamp: str) -> float:
    """Docker's RFC 3339 time (nanoseconds, Z) -> POSIX s, like time.time()."""
    import datetime

    day, _, frac = stamp.rstrip("Z").partition(".")
    t = datetime.datetime.fromisoformat(day).replace(tzinfo=datetime.UTC)
    return t.timestamp() + float(f"0.{frac or 0}")


def json_lines(text: str) -> list[Any]:
    """`docker ... --format json`: one object per line (compose v2.2x+) or one array (older)."""
    text = text.strip()
    if not text:
        return []
    if text.startswith("["):
        return json.loads(text)
    return [json.loads(line) for line in text.splitlines() if line.strip()]


class Stack:
    """One compose project of docker-compose.yml: every command with the same environment (a
    `compose run` with another one would recreate the router, as compose does for changed config)."""

    def __init__(self) -> None:

        self.project = f"ibvsct{uuid.uuid4().hex[:8]}"
        self.port = free_port()
        # lockstep (the project's rule for flight tests): a realtime sim drops every frame that is
        # late, and on a loaded 2-core machine (load average 20-40 seen here) that starved the
        # pipeline into stale-input aborts; lockstep renders every frame and waits for its answer.
        mode = os.environ.get("IBVS_COMPOSE_SIM_MODE", "lockstep")
        self.env = {**defaults_env(), "IBVS_ROUTER_PORT": str(self.port), "DOCKER_BUILDKIT": "0",
                    "IBVS_SIM_MODE": mode}
        if os.environ.get("IBVS_BASE_IMAGE"):
            self.env["IBVS_BASE_IMAGE"] = os.environ["IBVS_BASE_IMAGE"]
        self.image = "aerial-ibvs:latest"
        base = self.env.get("IBVS_BASE_IMAGE", "python:3.11-slim-bookworm")
        self.figures: dict[str, Any] = {"project": self.project, "router_port": self.port, "base_image": base,
                                        "sim_mode": mode, "flights": [], "flown_again": 0}

    def compose(self, *args: str, timeout: float = 300, check: bool = True) -> subprocess.CompletedProcess:
        cmd = ["docker", "compose", "-f", str(COMPOSE), "--project-directory", str(REPO), "-p", self.project,
               *args]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=self.env, cwd=REPO)
        if check:
            assert r.returncode == 0, (f"{' '.join(cmd[2:])}: rc {r.returncode}\n"
                                      f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
        return r

    def ps(self) -> dict[str, dict[str, Any]]:
        """service -> `docker compose ps -a` entry (the stack's long-running services)."""
        return {c["Service"]: c for c in json_lines(self.compose("ps", "-a", "--format", "json").stdout)}

    def inspect(self, service: str) -> dict[str, Any]:
        return json_lines(docker("inspect", self.ps()[service]["ID"]).stdout)[0]

    def wait_healthy(self, timeout: float = 300) -> float:
        """Wall s until every stack service is running and healthy."""

        t0 = time.monotonic()
        while True:
            ps = self.ps()
            states = {s: (c.get("State"), c.get("Health")) for s, c in ps.items()}
            if all(states.get(s) == ("running", "healthy") for s in STACK):
                return time.monotonic() - t0
            assert time.monotonic() - t0 < timeout, states
            time.sleep(0.5)

    # -- the host's `ibvs` ----------------------------------------------------------------------
    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def credentials(self) -> Path:
        """The folder the `credentials` service made for this run (this user's runtime root)."""
        from services.common.compose_credentials import folder_name
        from services.common.credentials import runtime_root

        return runtime_root() / folder_name(self.endpoint)

    def host_env(self) -> dict[str, str]:
        """The host's `ibvs`: no ZENOH_CONFIG, no flags (it finds the run's tools credential)."""
        env = {**defaults_env(), "IBVS_ENDPOINT": self.endpoint, "IBVS_ROBOT": "uav"}
        env.pop("ZENOH_CONFIG", None)
        return env

    def ibvs(self, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
        from ibvs_testing import ibvs_cmd

        return subprocess.run(ibvs_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=REPO,
                              env=self.host_env())

    def reset_large(self) -> None:
        r = self.ibvs("reset", LARGE, timeout=60)
        assert r.returncode == 0, r.stderr

    def record_flight(self, how: str, r: subprocess.CompletedProcess, wall_s: float) -> dict[str, Any]:
        lines = [json.loads(x) for x in r.stdout.splitlines() if x.startswith("{")]
        # `task send --json` prints one GoalReply per line: the result is the last one's `result`
        result = next((x.get("result") or {} for x in reversed(lines) if x.get("type") == "result"), {})
        flight = {"from": how, "rc": r.returncode, "status": result.get("status", result.get("kind")),
                  "final_error_m": result.get("final_error"), "duration_sim_s": result.get("duration_s"),
                  "iterations": result.get("iterations"), "wall_s": round(wall_s, 1),
                  "message": result.get("message")}
        self.figures["flights"].append(flight)
        return flight

    def fly(self, how: str, send: Callable[[], subprocess.CompletedProcess]) -> dict[str, Any]:
        """Reset to the large case and fly one goal; it must SUCCEED. One exception, taken once: a
        goal ABORTED for stale input while every service is running means the machine starved the
        realtime sim of CPU (it drops the frames that are late: no frames, no tags; seen here at a
        load average of 20-40 on 2 cores): that flight is recorded, said on stderr at once,
        counted in the figures (``flown_again``) and flown again."""

        for attempt in (1, 2):
            self.reset_large()
            t0 = time.monotonic()
            r = send()
            label = how if attempt == 1 else f"{how} (flown again)"
            flight = self.record_flight(label, r, time.monotonic() - t0)
            starved = (flight["status"] == "ABORTED" and "stale input" in (flight["message"] or "")
                       and all(self.ps()[s]["State"] == "running" for s in STACK))
            if not starved or attempt == 2:
                break
            self.figures["flown_again"] += 1
            sys.stderr.write(f"\ncompose-test: flight from {how}: ABORTED for stale input with every "
                             f"service running (the machine starved the pipeline): flying it again "
                             f"(#{self.figures['flown_again']} this run)\n")
        assert r.returncode == 0 and flight["status"] == "SUCCEEDED", (flight, r.stderr[-3000:])
        return flight

    def fly_from_host(self, how: str = "host `ibvs task send`") -> dict[str, Any]:
        return self.fly(how, lambda: self.ibvs(*GOAL_ARGS, timeout=240))

    def save_logs(self) -> None:
        """Every container's log, to IBVS_COMPOSE_LOGS (deploy/compose_test.sh: next to dockerd's)."""
        out = os.environ.get("IBVS_COMPOSE_LOGS")
        if out:
            r = self.compose("logs", "--timestamps", "--no-color", check=False, timeout=120)
            Path(out).write_text(r.stdout + r.stderr)

    def down(self) -> None:
        self.save_logs()
        self.compose("--profile", "tools", "down", "--remove-orphans", "--timeout", "10", timeout=180)
        self.remove_credentials()

    def remove_credentials(self) -> None:
        """What a user does to rotate them; here: a test port's folder and link are not kept."""
        import shutil

        from services.common.credentials import endpoint_slug

        folder = self.credentials()
        link = folder.parent / endpoint_slug(self.endpoint)
        if link.is_symlink() and os.readlink(link) == folder.name:
            link.unlink()
        shutil.rmtree(folder, ignore_errors=True)

    def leftovers(self) -> dict[str, list[str]]:
        label = f"label=com.docker.compose.project={self.project}"
        return {kind: docker(*cmd, "--filter", label).stdout.split()
                for kind, cmd in (("containers", ("ps", "-aq")), ("networks", ("network", "ls", "-q")),
                                  ("volumes", ("volume", "ls", "-q")))}


@pytest.fixture(scope="class")
def stack() -> Any:

    if os.environ.get("IBVS_COMPOSE_TEST") != "1":
        pytest.skip("the live compose stack is `make compose-test`'s (deploy/compose_test.sh sets it up)")
    st = Stack()
    others = set(docker("ps", "-aq", "--no-trunc").stdout.split())
    t0 = time.monotonic()
    st.compose("build", timeout=1800)
    st.figures["build_s"] = round(time.monotonic() - t0, 1)
    image = json_lines(docker("image", "inspect", st.image).stdout)[0]
    st.figures["image_size_mb"] = round(image["Size"] / 1e6)
    t0 = time.monotonic()
    try:
        st.up = st.compose("up", "-d", "--wait", "--wait-timeout", "300", timeout=400)
        st.figures["up_to_healthy_s"] = round(time.monotonic() - t0, 1)
        yield st
    finally:
        if st.leftovers()["containers"]:
            st.down()
        st.remove_credentials()
        after = set(docker("ps", "-aq", "--no-trunc").stdout.split())
        assert others <= after, f"containers of others are gone: {others - after}"
        print_figures(st.figures)


def print_figures(fig: dict[str, Any]) -> None:
    out = os.environ.get("IBVS_COMPOSE_JSON")
    if out:
        Path(out).write_text(json.dumps(fig, indent=2) + "\n")
    lines = [f"compose-test figures (project {fig['project']}, base {fig['base_image']}, "
             f"sim {fig['sim_mode']}):"]
    for k in ("build_s", "image_size_mb", "up_to_healthy_s", "closed_checks_s", "robot_stopped_after_kill_s",
              "robot_stopped_after_kill_sim_s",
              "detector_back_healthy_s", "crash_restart_healthy_s", "router_restart_healthy_s", "down_s",
              "flown_again"):
        if k in fig:
            lines.append(f"  {k}: {fig[k]}")
    def _fmt(v: object) -> str:
        return f"{v:.2f}" if isinstance(v, float) else str(v)

    for f in fig["flights"]:
        err = f"{f['final_error_m'] * 1000:.1f} mm" if isinstance(f["final_error_m"], float) else "-"
        lines.append(f"  flight from {f['from']}: {f['status']} (rc {f['rc']}), final error {err}, "
                     f"{_fmt(f['duration_sim_s'])} s sim, {_fmt(f['wall_s'])} s wall")
    sys.stderr.write("\n" + "\n".join(lines) + "\n")


@pytest.mark.usefixtures("stack")
class TestLiveStack:
    def test_config_and_up_print_no_warnings(self, stack: Stack) -> None:
        r = stack.compose("config", "-q")
        assert r.stderr.strip() == "", r.stderr
        warn = [ln for ln in (stack.up.stdout + stack.up.stderr).splitlines() if re.search(r"warn", ln, re.I)]
        assert not warn, warn

    def test_every_service_healthy_by_its_own_check(self, stack: Stack) -> None:
        ps = stack.ps()
        for s in STACK:
            assert ps[s]["State"] == "running" and ps[s]["Health"] == "healthy", ps[s]
            health = stack.inspect(s)["State"]["Health"]
            assert health["Log"] and health["Log"][-1]["ExitCode"] == 0, health
            token = {"sim": "robot"}.get(s, s)  # the sim's token names its role (docs/robot.md)
            assert health["Log"][-1]["Output"].startswith(f"healthy: {token}: "), health["Log"][-1]

    def test_runs_as_non_root(self, stack: Stack) -> None:
        user = json_lines(docker("image", "inspect", stack.image).stdout)[0]["Config"]["User"]
        assert user not in ("", "root", "0"), f"image USER {user!r}"
        # every process of every service container (tini, ibvs, health checks): (name, real uid) of
        # /proc/N/status; not the runtime's own `runc:[..:INIT]`, a root process for an instant
        # while it sets up a `docker exec` (a health check) before dropping to the image's user
        script = ("import json, pathlib; st = [dict(l.split(':', 1) for l in (p / 'status').read_text()"
                  ".splitlines() if ':' in l) for p in pathlib.Path('/proc').glob('[0-9]*')]; "
                  "print(json.dumps([(d['Name'].strip(), int(d['Uid'].split()[0])) for d in st]))")
        from services.common.compose_credentials import COMPOSE_UIDS

        for s in STACK:
            procs = json.loads(stack.compose("exec", "-T", s, "python", "-c", script).stdout)
            procs = [(name, uid) for name, uid in procs if not name.startswith("runc:")]
            assert procs and all(uid != 0 for _, uid in procs), f"{s}: processes {procs}"
            assert any(name in ("ibvs", "python", "python3") for name, _ in procs), procs
            # each under its own uid, the owner of its own credential (least privilege)
            own = COMPOSE_UIDS[{"sim": "robot"}.get(s, s)]
            assert {uid for _, uid in procs} == {own}, f"{s}: processes {procs}, expected uid {own}"

    def test_closed_by_default(self, stack: Stack) -> None:
        """A default `docker compose up`: no credentials, another user of the host: refused; each
        container reads only its own file; the detector's credential may put `tags` (seen by a
        witness) but not `cmd_vel` (reaches nobody; the sim's ground truth does not move)."""
        import zenoh
        from ibvs_testing import StateLog, ibvs_as_another_user, session_config

        from schemas import Header, State, TagDetections, Twist, Vector3, encode
        from services.common.bus import BusSettings, make_config
        from services.common.cli_session import cli_node

        t0 = time.monotonic()
        with pytest.raises(zenoh.ZError):
            zenoh.open(session_config(stack.endpoint))  # no credentials
        # the detector's container: its own file, not the controller's nor the router's, no listing
        # of the folder (one `exec`: each costs a compose CLI start)
        script = ("for f in detector.json5 controller.json5 users.txt; do "
                  "if cat /secrets/$f >/dev/null 2>/tmp/err; then echo \"$f: read\"; "
                  "else echo \"$f: $(cat /tmp/err)\"; fi; done; "
                  "ls /secrets >/dev/null 2>/tmp/err || echo \"list: $(cat /tmp/err)\"")
        r = stack.compose("exec", "-T", "detector", "sh", "-c", script)
        got = dict(line.split(": ", 1) for line in r.stdout.splitlines())
        assert got["detector.json5"] == "read", got
        for what in ("controller.json5", "users.txt", "list"):
            assert "Permission denied" in got.get(what, ""), got

        mark = 0.777
        seen = {"cmd_vel": 0, "tags": 0}  # the marked samples a witness (the host's tools) received

        def on_cmd_vel(m: Twist) -> None:
            seen["cmd_vel"] += abs(m.linear.x - mark) < 1e-9

        def on_tags(m: TagDetections) -> None:
            seen["tags"] += m.header.frame_id == "attacker"

        log = StateLog()
        witness = BusSettings(robot="uav", endpoint=stack.endpoint)  # no file: the run's tools credential
        with cli_node(witness, "compose-witness", wait_s=10) as node:
            k = node.keys
            node.subscriber(k.cmd_vel, Twist, on_message=on_cmd_vel)
            node.subscriber(k.tags, TagDetections, on_message=on_tags)
            node.subscriber(k.state, State, on_message=log.on_state)
            time.sleep(0.5)
            p0 = log.position()
            h = Header(stamp=0.0, seq=0, frame_id="attacker")
            detector = BusSettings(robot="uav", endpoint=stack.endpoint,
                                   config_file=stack.credentials() / "detector.json5")
            with zenoh.open(make_config(detector)) as sess:
                for _ in range(30):
                    sess.put(k.cmd_vel, encode(Twist(header=h, linear=Vector3(x=mark, z=mark))))
                    sess.put(k.tags, encode(TagDetections(header=h)))
                    time.sleep(1 / 30)
            time.sleep(1.0)
            p1 = log.position()
        assert seen["tags"] > 0, "the witness missed the detector's allowed tags: it could not see a breach"
        assert seen["cmd_vel"] == 0, f"the detector's cmd_vel reached the bus {seen['cmd_vel']} times"
        moved = math.dist((p0.x, p0.y, p0.z), (p1.x, p1.y, p1.z))
        assert moved < 0.01, f"the robot moved {moved:.3f} m"
        if os.geteuid() == 0:  # another user of the host (nobody): cannot read the folder, refused
            r = ibvs_as_another_user(stack.endpoint, "uav", "health", "router", "--timeout", "2")
            assert r.returncode == 1 and "refused this session" in r.stderr, (r.returncode, r.stderr[-2000:])
        stack.figures["closed_checks_s"] = round(time.monotonic() - t0, 1)

    def test_goal_from_the_host(self, stack: Stack) -> None:
        """The host's `ibvs task send` with no flags: the run's tools credential, found by itself."""
        assert "ZENOH_CONFIG" not in stack.host_env()
        stack.fly_from_host()

    def test_goal_from_a_task_container(self, stack: Stack) -> None:

        router_id = stack.ps()["router"]["ID"]
        stack.fly("`docker compose run --rm task ibvs task send`", lambda: stack.compose(
            "run", "--rm", "-T", "task", "ibvs", *GOAL_ARGS, check=False, timeout=300))
        assert stack.ps()["router"]["ID"] == router_id, "`compose run` recreated the router"
        task = docker("ps", "-aq", "--filter", f"label=com.docker.compose.project={stack.project}",
                      "--filter", "label=com.docker.compose.service=task").stdout.split()
        assert not task, "`run --rm` left its container"

    def test_detector_killed_mid_flight(self, stack: Stack) -> None:
        """The robot stops; the goal in flight ends ABORTED (the detector's token gone, or stale
        input after stale_timeout, 5 s wall); `docker kill` is a stop by hand, so the engine leaves
        the detector down and compose brings it back (docs/docker.md); the next goal succeeds."""
        from ibvs_testing import ibvs_cmd

        from schemas import State
        from services.common.bus import BusSettings
        from services.common.cli_session import cli_node

        speeds: list[tuple[float, float, float]] = []  # (wall clock s as docker's, sim s, horizontal m/s)
        settings = BusSettings(robot="uav", endpoint=f"tcp/127.0.0.1:{stack.port}")
        with cli_node(settings, "compose-test", wait_s=10) as node:
            node.subscriber(node.keys.state, State, on_message=lambda m: speeds.append(
                (time.time(), m.header.stamp, math.hypot(m.linear_velocity.x, m.linear_velocity.y))))
            stack.reset_large()
            goal = subprocess.Popen(ibvs_cmd(*GOAL_ARGS), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, cwd=REPO, env=stack.host_env())
            deadline = time.monotonic() + 60
            while not (speeds and speeds[-1][2] > 0.08):  # servoing: moving at ~0.2 m/s
                assert time.monotonic() < deadline and goal.poll() is None, "the robot never got going"
                time.sleep(0.05)
            stack.compose("kill", "detector")
            died = docker_time(stack.inspect("detector")["State"]["FinishedAt"])
            try:
                stdout, stderr = goal.communicate(timeout=120)
            finally:
                goal.kill()
            # lockstep: without answers the sim steps one frame per lockstep timeout (2 s wall),
            # applying the controller's zero commands: the robot slows in sim time, slowly in wall
            deadline = time.monotonic() + 90
            while not any(t > died and v < 0.05 for t, _, v in speeds):
                assert time.monotonic() < deadline, f"moving 90 s after the detector died: {speeds[-3:]}"
                time.sleep(0.1)
            stopped, stopped_sim = next((t, st) for t, st, v in speeds if t > died and v < 0.05)
            died_sim = max(st for t, st, _ in speeds if t <= died)
            stack.figures["robot_stopped_after_kill_s"] = round(stopped - died, 2)
            stack.figures["robot_stopped_after_kill_sim_s"] = round(stopped_sim - died_sim, 2)
            time.sleep(1.0)
            assert all(v < 0.05 for t, _, v in speeds if t > stopped + 0.5), "moved without a detector"
        flight = stack.record_flight("host, detector killed mid-flight", subprocess.CompletedProcess(
            goal.args, goal.returncode, stdout, stderr), time.time() - died)
        # the controller ends the goal at once when the detector's token goes (abort_on_loss, the
        # default), or for stale input (stale_timeout) where the token outlives the process
        assert flight["status"] == "ABORTED", flight
        assert "detector went away" in flight["message"] or "stale input" in flight["message"], flight
        assert stack.ps()["detector"]["State"] == "exited", "a killed container stays down"
        t0 = time.monotonic()
        stack.compose("up", "-d", "--wait", "--wait-timeout", "300", "detector", timeout=400)
        stack.figures["detector_back_healthy_s"] = round(time.monotonic() - t0, 1)
        stack.fly_from_host("host, after the detector came back")

    def test_detector_crash_restarts_by_itself(self, stack: Stack) -> None:
        """A process that dies by itself (not `docker kill`): restart policy unless-stopped."""

        before = stack.inspect("detector")["RestartCount"]
        t0 = time.monotonic()
        # SIGKILL to every process of the container but its init (tini), which then exits too
        stack.compose("exec", "-T", "detector", "sh", "-c", "kill -KILL -1", check=False)
        deadline = t0 + 60
        while stack.inspect("detector")["RestartCount"] == before:
            assert time.monotonic() < deadline, "the engine did not restart the crashed detector"
            time.sleep(0.2)
        stack.wait_healthy()
        stack.figures["crash_restart_healthy_s"] = round(time.monotonic() - t0, 1)

    def test_router_restart_services_reconnect(self, stack: Stack) -> None:

        started = {s: stack.inspect(s)["State"]["StartedAt"] for s in STACK if s != "router"}
        t0 = time.monotonic()
        stack.compose("restart", "router", timeout=120)
        stack.wait_healthy()
        stack.figures["router_restart_healthy_s"] = round(time.monotonic() - t0, 1)
        # they reconnected by themselves: not one of them was restarted
        assert {s: stack.inspect(s)["State"]["StartedAt"] for s in started} == started
        stack.fly_from_host("host, after `docker compose restart router`")

    def test_down_leaves_nothing(self, stack: Stack) -> None:

        t0 = time.monotonic()
        stack.down()
        stack.figures["down_s"] = round(time.monotonic() - t0, 1)
        assert stack.leftovers() == {"containers": [], "networks": [], "volumes": []}
        with socket.socket() as s:  # nobody listens on the router's host port any more
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # closed connections may linger
            s.bind(("127.0.0.1", stack.port))
            s.listen()
