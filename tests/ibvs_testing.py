"""Helpers shared by tests (pytest puts tests/ on sys.path: ``from ibvs_testing import ...``).

The fixtures built on them are in conftest.py.
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import sys
import sysconfig
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
import zenoh

from schemas import Goal, Pose, Quaternion, ResetResponse, State, Vector3
from services.common.bus import BusSettings, Node, wait_for_liveliness
from services.common.operator import reset_request
from services.common.protocol import ActionClient, GoalEvent

if TYPE_CHECKING:
    from services.task_cli.stack import Stack

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
os.environ.setdefault("MUJOCO_GL", "egl")


def shared_path(*parts: str) -> Path:
    """A path under ../shared/; skips the test when absent (a user's clone), never in CI."""
    p = SHARED.joinpath(*parts)
    if not p.exists():
        if os.environ.get("CI"):
            pytest.fail(f"{p} is missing in CI")
        pytest.skip(f"{p} not present")
    return p


def ibvs_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.task_cli.cli", *args]


def start_router() -> tuple[subprocess.Popen, str]:
    """A plain router on a free loopback port: (process, endpoint), once a session opens on it
    (10 s; else the error carries what the router printed).

    Three clean-clone CI runs had every test of one module fail at setup this way: the port was
    open, but no session opened. The cause, reproduced (about 1 router start in 100 on a box with
    50 such links): a closed run killed earlier (the sweep test kills a worker that runs a stack)
    left its credentials link on that port, so the test's client logged in as ``tools`` on an open
    router, which zenoh refuses. services/common/credentials.py now ignores a run whose owner is
    gone."""
    proc = subprocess.Popen(ibvs_cmd("router", "--endpoint", "tcp/127.0.0.1:0", "--log-level", "WARNING"),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    deadline = time.monotonic() + 20
    assert proc.stdout is not None
    out: collections.deque[str] = collections.deque(maxlen=200)
    endpoint = None
    while endpoint is None and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        out.append(line.rstrip())
        if line.startswith("listening on "):
            endpoint = line.split("listening on ", 1)[1].strip()
    if endpoint is None:
        proc.kill()
        raise RuntimeError(f"router did not start: {list(out)[-20:]}")
    # keep reading: a pipe nobody reads fills (64 kB) and then blocks the router's next log line,
    # and with it the router (its clients' sessions time out at open)
    threading.Thread(target=_drain, args=(proc.stdout, out), daemon=True).start()
    why = _session_fails(endpoint, 10.0)
    if why is not None:
        proc.kill()
        proc.wait(5)
        raise RuntimeError(f"the router on {endpoint} opened no session in 10 s ({why}); its output: "
                           f"{list(out)[-20:]}")
    return proc, endpoint


def _drain(stream, out: collections.deque) -> None:
    for line in stream:
        out.append(line.rstrip())


def _session_fails(endpoint: str, timeout: float) -> str | None:
    """None when a client session opens on ``endpoint`` within ``timeout`` s, else why not."""
    from services.common.bus import BusError, open_session

    try:
        open_session(BusSettings(robot="health", endpoint=endpoint), wait_s=timeout).close()
    except BusError as exc:
        return str(exc)
    return None


def wait_until(cond, timeout: float, every: float = 0.05) -> bool:
    """Poll ``cond()`` until it is true (True) or ``timeout`` s passed (its last value)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(every)
    return bool(cond())


def kill_router(stack: Stack) -> None:
    """SIGKILL the stack's router (a crash: no goodbye to its clients) and forget it."""
    router = stack.child("router")
    router.proc.send_signal(signal.SIGKILL)
    router.proc.wait(5)
    stack.children.remove(router)


def start_router_again(stack: Stack, timeout: float = 20.0) -> None:
    """A new router on the killed one's endpoint (its clients reconnect by themselves); returns
    once it listens."""
    child = stack._spawn("router", stack.router_args(stack.endpoint))  # closed stacks: --users too
    deadline = time.monotonic() + timeout
    while "listening on" not in child.log_path.read_text():
        assert time.monotonic() < deadline, child.tail()
        time.sleep(0.05)


def stop_proc(proc: subprocess.Popen, timeout: float = 5.0) -> int | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode




class Spawner:

    def __init__(self, settings: BusSettings, tmp: Path) -> None:
        self.settings = settings
        self.tmp = tmp
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def __call__(self, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        """``spawn("sim", "--mode", "lockstep")``: bus options are added after the sub-command."""
        log = self.tmp / f"{args[0]}-{len(self.procs)}.log"
        full_env = {**os.environ, "IBVS_ENDPOINT": self.settings.endpoint,
                    "IBVS_ROBOT": self.settings.robot, **(env or {})}
        f = log.open("w")
        proc = subprocess.Popen(ibvs_cmd(*args), stdout=f, stderr=subprocess.STDOUT, cwd=REPO,
                                env=full_env, start_new_session=True)
        self.procs.append((proc, log))
        return proc

    def log_of(self, proc: subprocess.Popen) -> str:
        for p, log in self.procs:
            if p is proc:
                return log.read_text()
        return ""

    def wait_alive(self, node: Node, service: str, timeout: float = 30.0) -> None:
        assert node.session is not None
        if not wait_for_liveliness(node.session, node.keys.alive(service), timeout):
            logs = "\n".join(f"--- {lg.name}\n{lg.read_text()[-3000:]}" for _, lg in self.procs)
            raise AssertionError(f"service {service} not alive after {timeout}s\n{logs}")

    def stop_all(self) -> None:
        for proc, _ in reversed(self.procs):
            stop_proc(proc)


# -- goals on a running stack ---------------------------------------------------------------------

GOAL = Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0), orientation=Quaternion()), timeout_s=60.0)
"""1 m above tag 0, 60 sim s: the goal of the fault tests."""


class GoalRunner:
    """Runs one goal in a thread, keeping every event with its wall arrival time."""

    def __init__(self, client: ActionClient, goal: Goal = GOAL) -> None:
        self.events: list[tuple[float, GoalEvent]] = []
        self._t = threading.Thread(target=self._run, args=(client, goal), daemon=True)
        self._t.start()

    def _run(self, client: ActionClient, goal: Goal) -> None:
        for ev in client.send(goal, server_timeout=20):
            self.events.append((time.monotonic(), ev))

    def kinds(self) -> list[str]:
        return [e.kind for _, e in self.events]

    def wait_feedback(self, n: int, timeout: float = 60.0) -> None:
        """Until ``n`` feedbacks arrived (a deadline against a hang, not a timed assertion)."""
        deadline = time.monotonic() + timeout
        while self.kinds().count("feedback") < n:
            assert time.monotonic() < deadline, f"no feedback: {self.kinds()[-5:]}"
            time.sleep(0.02)

    def join(self, timeout: float = 90.0) -> GoalEvent:
        self._t.join(timeout)
        assert not self._t.is_alive(), f"goal did not end: {self.kinds()[-5:]}"
        return self.events[-1][1]


def reset(node: Node, x: float, y: float, z: float, yaw_deg: float) -> None:
    """``sim/reset`` to a body pose (m, yaw deg) through the operator facade's request."""
    r = node.call(node.keys.sim_reset, reset_request(x, y, z, yaw_deg), ResetResponse, timeout=20)
    assert r.ok, r.message


# -- the simulator in-process: skip only where there is no OpenGL ---------------------------------

_GL_WORDS = ("opengl", "egl", "osmesa", "mujoco_gl", "gladloadgl", "glcontext", "libgl", "display")


def gl_missing(exc: BaseException) -> bool:
    """True when ``exc`` says this machine has no usable offscreen OpenGL (no EGL/OSMesa library,
    MUJOCO_GL unset or unusable), not that the simulator itself is broken."""
    mod = type(exc).__module__ or ""
    text = f"{type(exc).__name__} {exc}".lower()
    if mod.startswith("OpenGL"):  # PyOpenGL's own errors: no such library / no context
        return True
    return isinstance(exc, ImportError | OSError | RuntimeError | AttributeError) and \
        any(w in text for w in _GL_WORDS)


def simulator_or_skip(**kwargs: object):  # noqa: ANN201 - services.sim.simulator.Simulator
    """A :class:`Simulator` that has rendered once. Skips when OpenGL is missing (fails instead
    under ``CI``, where `make sysdeps` installs it); any other error is the simulator's and fails."""
    try:
        from services.sim.simulator import Simulator

        sim = Simulator(**kwargs)  # type: ignore[arg-type]
        sim.render()
    except Exception as exc:
        if not gl_missing(exc):
            raise
        if os.environ.get("CI"):
            pytest.fail(f"no offscreen OpenGL in CI: {exc!r}")
        pytest.skip(f"no offscreen OpenGL here: {exc!r}")
    return sim


def session_config(endpoint: str, user: str | None = None, password: str | None = None,
                   ca: Path | None = None) -> zenoh.Config:
    """A plain zenoh client config with explicit credentials (none: none) and, for TLS, the CA: no
    lookup of this user's run (what an attacker, or another user, would open)."""
    cfg = zenoh.Config()
    for k, v in {"mode": "client", "connect/endpoints": [endpoint], "connect/timeout_ms": 1500,
                 "scouting/multicast/enabled": False, "scouting/gossip/enabled": False,
                 "scouting/delay": 0, "transport/shared_memory/enabled": False}.items():
        cfg.insert_json5(k, json.dumps(v))
    if user is not None:
        cfg.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    if ca is not None:
        cfg.insert_json5("transport/link/tls", json.dumps({"root_ca_certificate": str(ca)}))
    return cfg


class StateLog:
    """The sim's ground truth as it arrives (``on_state`` is a subscriber callback): did the robot move?"""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.states: list[State] = []

    def on_state(self, m: State) -> None:
        with self._lock:
            self.states.append(m)

    def position(self, timeout: float = 10.0) -> Vector3:
        """The newest body position (world, m)."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self.states:
                    return self.states[-1].body.position
            assert time.monotonic() < deadline, "no state from the sim"
            time.sleep(0.05)


def python_for_another_user(uid: int) -> list[str]:
    """An interpreter that user ``uid`` may run with this project's packages (this venv's python may
    live in root's home, which nobody else can enter): ``sys.executable``, else the system's
    python of the same version. Returns [exe, PYTHONPATH]."""
    paths = os.pathsep.join([str(REPO), sysconfig.get_paths()["purelib"]])
    for exe in (sys.executable, f"/usr/bin/python{sys.version_info.major}.{sys.version_info.minor}"):
        try:
            r = subprocess.run([exe, "-c", "import zenoh, services.task_cli.cli"], user=uid, group=uid,
                               extra_groups=[], env={"PYTHONPATH": paths, "PATH": "/usr/bin:/bin"},
                               capture_output=True, timeout=60, cwd="/")
        except OSError:
            continue
        if r.returncode == 0:
            return [exe, paths]
    pytest.skip("no Python interpreter that another user may run with this project's packages")


def ibvs_as_another_user(endpoint: str, robot: str, *args: str,
                         uid: int = 65534) -> subprocess.CompletedProcess:
    """``ibvs ARGS`` as user ``uid`` (nobody; needs root), pointed at this user's folders (same HOME
    and XDG_RUNTIME_DIR): what another user of the machine would run."""
    exe, paths = python_for_another_user(uid)
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": paths, "HOME": str(Path.home()),
           "PYTHONDONTWRITEBYTECODE": "1", "IBVS_ENDPOINT": endpoint, "IBVS_ROBOT": robot}
    if os.environ.get("XDG_RUNTIME_DIR"):
        env["XDG_RUNTIME_DIR"] = os.environ["XDG_RUNTIME_DIR"]
    return subprocess.run([exe, "-m", "services.task_cli.cli", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd="/", user=uid, group=uid, extra_groups=[])
