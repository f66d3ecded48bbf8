"""The embedded stack: router + sim + detector + controller as supervised subprocesses.

Used by ``ibvs up``, ``ibvs demo``, the flight tests and the benchmarks. Children are started
with ``subprocess`` (forking after ``zenoh.open()`` hangs), each in its own session with a
parent-death signal, their output in one log file each. Ready = every service's liveliness token
is up. :meth:`Stack.stop` SIGTERMs the services, then the router, and SIGKILLs what is left.
"""

from __future__ import annotations

import collections
import ctypes
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from services.common.bus import DEFAULT_ENDPOINT, BusSettings, Node, wait_for_liveliness

log = logging.getLogger("ibvs.stack")

SERVICES = ("sim", "detector", "controller")


class StackError(RuntimeError):
    """A child failed to start or died; the message carries its last log lines."""


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    # PR_SET_PDEATHSIG: the kernel sends SIGTERM to the child if `ibvs up` itself dies.
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except OSError:
        pass


@dataclass
class StackConfig:
    endpoint: str = "tcp/127.0.0.1:0"  # port 0: a free port, read back from the router
    robot: str = "uav"
    mode: str = "realtime"
    world: Path | None = None
    params: Path | None = None
    profile: str | None = None
    start: str | None = None  # "X,Y,Z,YAW_DEG"
    sim_args: Sequence[str] = ()
    detector_args: Sequence[str] = ()
    controller_args: Sequence[str] = ()
    services: Sequence[str] = SERVICES
    start_router: bool = True
    log_dir: Path | None = None
    log_level: str = "INFO"
    env: dict[str, str] = field(default_factory=dict)


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path

    def tail(self, n: int = 20) -> str:
        try:
            lines = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(collections.deque(lines, maxlen=n))


def ibvs_argv(*args: str) -> list[str]:
    """The command line of one ``ibvs`` child. ``-P`` (Python >= 3.11): the current folder is not
    put first on ``sys.path``, so a user's own ``schemas/`` or ``services/`` package (or the
    output of ``ibvs schemas --out schemas``) cannot shadow ours: ``ibvs up`` works from any folder."""
    return [sys.executable, "-P", "-m", "services.task_cli.cli", *args]


class Stack:
    """``with Stack(StackConfig(mode="lockstep")) as stack: ...`` (started and ready inside)."""

    def __init__(self, config: StackConfig | None = None) -> None:
        self.config = config or StackConfig()
        self.children: list[Child] = []
        self.endpoint = self.config.endpoint
        self._tmp: tempfile.TemporaryDirectory | None = None
        if self.config.log_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="ibvs-stack-")
            self.log_dir = Path(self._tmp.name)
        else:
            self.log_dir = Path(self.config.log_dir)
            self.log_dir.mkdir(parents=True, exist_ok=True)

    @property
    def settings(self) -> BusSettings:
        return BusSettings(robot=self.config.robot, endpoint=self.endpoint)

    # -- start -----------------------------------------------------------------------------------
    def _spawn(self, name: str, args: list[str]) -> Child:
        log_path = self.log_dir / f"{name}.log"
        env = {**os.environ, "IBVS_ENDPOINT": self.endpoint, "IBVS_ROBOT": self.config.robot,
               "IBVS_LOG_LEVEL": self.config.log_level, **self.config.env}
        env.setdefault("MUJOCO_GL", "egl")
        with log_path.open("w") as f:
            proc = subprocess.Popen(ibvs_argv(*args), stdout=f, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True,
                                    preexec_fn=_die_with_parent)
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def _start_router(self, timeout: float = 20.0) -> None:
        child = self._spawn("router", ["router", "--endpoint", self.config.endpoint])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in child.log_path.read_text(errors="replace").splitlines():
                if line.startswith("listening on "):
                    self.endpoint = line.split("listening on ", 1)[1].strip()
                    return
            if child.proc.poll() is not None:
                raise StackError(f"router exited with {child.proc.returncode}:\n{child.tail()}")
            time.sleep(0.05)
        raise StackError(f"router not listening after {timeout:g} s:\n{child.tail()}")

    def service_args(self, name: str) -> list[str]:
        c = self.config
        if name == "sim":
            args = ["sim", "--mode", c.mode]
            if c.world:
                args += ["--world", str(c.world)]
            if c.start:
                args += ["--start", c.start]
            return args + list(c.sim_args)
        if name == "detector":
            return ["detector", *c.detector_args]
        if name == "controller":
            args = ["controller"]
            if c.params:
                args += ["--params", str(c.params)]
            if c.profile:
                args += ["--profile", c.profile]
            return args + list(c.controller_args)
        raise ValueError(f"unknown service {name!r}")

    def start(self) -> Stack:
        if self.config.start_router:
            self._start_router()
        for name in self.config.services:
            self._spawn(name, self.service_args(name))
        return self

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Block until every service's liveliness token is up; StackError if one dies."""
        with Node("stack", self.settings, liveliness=False, handle_signals=False, wait_s=timeout) as node:
            assert node.session is not None
            deadline = time.monotonic() + timeout
            pending = list(self.config.services)
            while pending:
                dead = self.dead()
                if dead is not None:
                    raise StackError(self.death_report(dead))
                if wait_for_liveliness(node.session, node.keys.alive(pending[0]), 0.2):
                    pending.pop(0)
                elif time.monotonic() > deadline:
                    logs = "\n".join(f"--- {c.name}\n{c.tail(10)}" for c in self.children)
                    raise StackError(f"not ready after {timeout:g} s: {', '.join(pending)}\n{logs}")

    # -- supervise -------------------------------------------------------------------------------
    def dead(self) -> Child | None:
        for c in self.children:
            if c.proc.poll() is not None:
                return c
        return None

    def death_report(self, c: Child) -> str:
        return f"{c.name} exited with code {c.proc.returncode}; its last log lines:\n{c.tail()}"

    def child(self, name: str) -> Child:
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def restart(self, name: str) -> Child:
        """Start a service again (fault tests: detector killed, then back)."""
        self.children = [c for c in self.children if c.name != name or c.proc.poll() is None]
        return self._spawn(name, self.service_args(name))

    def stop(self, timeout: float = 5.0) -> dict[str, int | None]:
        """SIGTERM services (reverse start order), then the router; SIGKILL stragglers."""
        codes: dict[str, int | None] = {}
        order = [c for c in reversed(self.children) if c.name != "router"] + \
                [c for c in self.children if c.name == "router"]
        for c in order:
            if c.proc.poll() is None:
                try:
                    c.proc.send_signal(signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for c in order:
            try:
                c.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in %g s: killing it", c.name, timeout)
                c.proc.kill()
                c.proc.wait(5)
            codes[c.name] = c.proc.returncode
        return codes

    def close(self) -> None:
        self.stop()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> Stack:
        try:
            self.start()
            self.wait_ready()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["Stack", "StackConfig", "StackError", "SERVICES", "DEFAULT_ENDPOINT"]
