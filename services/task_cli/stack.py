"""The embedded stack: router + robot + detector + controller as supervised subprocesses.

The robot is whatever driver :mod:`services.robot.drivers` names (``StackConfig.driver``; the
sim by default): one or more processes, each ready when its role's token is up.

Used by ``ibvs up``, ``ibvs demo``, the flight tests and the benchmarks. Children are started
with ``subprocess`` (forking after ``zenoh.open()`` hangs), each in its own session with a
parent-death signal, their output in one log file each. Ready = every service's liveliness token
is up. :meth:`Stack.stop` SIGTERMs the services, then the router, and SIGKILLs what is left.

Closed by default (issue 27): the stack makes credentials for the run
(:class:`services.common.credentials.RunCredentials`, one user per service), starts the router with
them and the services' access list, and gives each child its own file (``ZENOH_CONFIG``); its own
sessions, and every tool of the same user on that endpoint, log in as ``tools``.
``StackConfig.insecure``: the old open bus.

``StackConfig.restart``: ``never`` (the default: the first exit is the stack's failure, what the
tests want) or ``on-failure`` (``ibvs up``'s default: :mod:`services.task_cli.supervisor` starts a
service that exited again, gives a crash loop up, and never takes the router down for it).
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from schemas import PIPELINE, ROBOT, Keys
from services.common.bus import DEFAULT_ENDPOINT, ENV_SHM, BusSettings, Node, wait_for_liveliness
from services.common.credentials import RunCredentials, find_run
from services.robot import drivers
from services.task_cli.supervisor import RestartPolicy, Supervisor

log = logging.getLogger("ibvs.stack")

# What a stack starts: the robot (its driver's processes), then the pipeline's services.
SERVICES = (ROBOT, *PIPELINE)


class StackError(RuntimeError):
    """A child failed to start or died; the message carries its last log lines."""


def _die_with(parent: int) -> Callable[[], None]:
    """The child's pre-exec hook: PR_SET_PDEATHSIG, so that the kernel sends it SIGTERM if `ibvs up`
    (``parent``) dies. The signal is armed only from the prctl on: a parent killed between the
    fork and the prctl leaves a child that would outlive it, so the hook checks that its parent
    is still ``parent`` once armed, and ends the child at once if not."""
    def arm() -> None:  # pragma: no cover - runs in the child before exec
        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
        except OSError:
            return
        if os.getppid() != parent:
            os._exit(1)
    return arm


@dataclass
class StackConfig:
    endpoint: str = "tcp/127.0.0.1:0"  # port 0: a free port, read back from the router
    robot: str = "uav"
    mode: str = "realtime"
    world: Path | None = None
    params: Path | None = None
    profile: str | None = None
    start: str | None = None  # "X,Y,Z,YAW_DEG"
    driver: str = "sim"  # the robot (services/robot/drivers.py): sim, camera, ...
    driver_args: Sequence[str] = ()  # extra arguments of the robot's driver
    detector_args: Sequence[str] = ()
    controller_args: Sequence[str] = ()
    services: Sequence[str] = SERVICES  # a subset: e.g. ("detector", "controller") for a robot run elsewhere
    start_router: bool = True
    log_dir: Path | None = None
    log_level: str = "INFO"
    env: dict[str, str] = field(default_factory=dict)
    # -- split deployment and fleets (docs/deploy.md) --
    role: str | None = None  # "onboard" | "ground": the router also carries the TLS link
    secrets: Path | None = None  # this host's folder made by `ibvs certs` (DIR/onboard, DIR/ground)
    link: str | None = None  # onboard: TLS endpoint to listen on; ground: the onboard one to dial
    robots: int = 1  # N > 1: robots <robot>0..<robot>N-1, each its own services, tag and namespace
    zenoh_config: Path | None = None  # client config (credentials) of the services and the stack
    restart: RestartPolicy = field(default_factory=RestartPolicy)  # mode never: fail-fast
    insecure: bool = False  # the old open bus: no credentials, no access list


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


def service_user(argv: Sequence[str], token: str) -> str:
    """The user a child logs in as: its role's token (``camera``, ``vehicle``, ``detector``,
    ``controller``), except the sim, which is the whole robot (``robot``: it also publishes the
    ground truth ``state``) even when an autopilot driver beside it is the vehicle."""
    return "robot" if argv and argv[0] == "sim" else token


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
        self.supervisor: Supervisor | None = None  # restart mode on-failure only
        self.credentials: RunCredentials | None = None  # this run's, when it starts a closed router
        if self.config.log_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="ibvs-stack-")
            self.log_dir = Path(self._tmp.name)
        else:
            self.log_dir = Path(self.config.log_dir)
            self.log_dir.mkdir(parents=True, exist_ok=True)

    @property
    def settings(self) -> BusSettings:
        """The first robot's, as ``tools`` (the stack's own sessions and the tests' clients)."""
        return self.settings_for(self.robot_names[0])

    def settings_for(self, robot: str, user: str = "tools") -> BusSettings:
        """Connect to this stack as ``user`` (a service user of :mod:`services.common.security`:
        a test that stands in for the camera logs in as ``camera``)."""
        return BusSettings(robot=robot, endpoint=self.endpoint, config_file=self.credential(user))

    @property
    def closed(self) -> bool:
        """True when this stack makes its run's credentials (plain `ibvs up`): not insecure, no
        deployment role, no given client config, and it starts its router."""
        c = self.config
        return not c.insecure and c.role is None and c.zenoh_config is None and c.start_router

    def credential(self, user: str) -> Path | None:
        """``user``'s client file: the given ``--zenoh-config`` (every user), the deployment's
        (``--role onboard``), this run's, or the run of the router it joins; None on an open bus."""
        c = self.config
        if c.zenoh_config is not None:
            return Path(c.zenoh_config)
        if c.role == "onboard" and c.secrets is not None:
            from services.common.security import HostSecrets

            return HostSecrets(c.role, Path(c.secrets).resolve()).client_file(user)
        run = self.credentials
        if run is None and not c.start_router and not c.insecure:
            run = find_run(self.endpoint)
        return run.client_file(user) if run is not None else None

    @property
    def robot_names(self) -> list[str]:
        """``[robot]``, or ``robot0 .. robotN-1`` for a fleet."""
        n, r = self.config.robots, self.config.robot
        if n < 1:
            raise StackError(f"robots: expected at least 1, got {n}")
        return [r] if n == 1 else [f"{r}{i}" for i in range(n)]

    @property
    def service_names(self) -> list[str]:
        """Services to run (none on the ground: its tools attach to the router)."""
        return [] if self.config.role == "ground" else list(self.config.services)

    def child_name(self, service: str, robot: str) -> str:
        return service if self.config.robots == 1 else f"{service}.{robot}"

    # -- start -----------------------------------------------------------------------------------
    def _spawn(self, name: str, args: list[str], robot: str | None = None, append: bool = False,
               user: str | None = None) -> Child:
        """Start one child; ``user``: the service user whose credential it gets (None: the router)."""
        log_path = self.log_dir / f"{name}.log"
        env = {**os.environ, "IBVS_ENDPOINT": self.endpoint, "IBVS_ROBOT": robot or self.robot_names[0],
               "IBVS_LOG_LEVEL": self.config.log_level, **self.config.env}
        cred = self.credential(user) if user is not None else None
        if cred is not None:
            env["ZENOH_CONFIG"] = str(cred)
        env.setdefault("MUJOCO_GL", "egl")
        # Camera frames by shared memory (services/common/shm.py) only when asked: IBVS_SHM=1. Off by
        # default: no gain on a loaded box, and not run through the router-restart tests since a
        # CI run's ROS 2 bridge lost its frames there (docs/speed.md)
        env.setdefault(ENV_SHM, "0")
        with log_path.open("a" if append else "w") as f:  # a restart keeps the crash's lines
            proc = subprocess.Popen(ibvs_argv(*args), stdout=f, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True,
                                    preexec_fn=_die_with(os.getpid()))
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def router_args(self, endpoint: str | None = None) -> list[str]:
        """The router's ``ibvs`` command line (``endpoint``: another than the configured one, e.g.
        the resolved port for a router started again by a test)."""
        args = ["router", "--endpoint", endpoint or self.config.endpoint]
        if self.config.role is not None:
            args += ["--role", self.config.role]
            if self.config.secrets is not None:
                args += ["--secrets", str(Path(self.config.secrets).resolve())]
            if self.config.link is not None:
                args += ["--link", self.config.link]
        elif self.credentials is not None:
            args += ["--users", str(self.credentials.users)]
        return args

    def _start_router(self, timeout: float = 20.0) -> None:
        if self.closed and self.credentials is None:
            self.credentials = RunCredentials.make()
        child = self._spawn("router", self.router_args())
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in child.log_path.read_text(errors="replace").splitlines():
                if line.startswith("listening on "):
                    self.endpoint = line.split("listening on ", 1)[1].strip()
                    if self.credentials is not None:  # now this user's tools find it
                        self.credentials.publish(self.endpoint, owner_pid=os.getpid())
                    return
            if child.proc.poll() is not None:
                raise StackError(f"router exited with {child.proc.returncode}:\n{child.tail()}")
            time.sleep(0.05)
        raise StackError(f"router not listening after {timeout:g} s:\n{child.tail()}")

    def fleet_world(self, robot: str) -> Path | None:
        """A fleet robot's own world: one tag, id = the robot's index, at the origin (robot 0
        keeps the thesis' tag 0). None for a single robot or a given world."""
        if self.config.robots == 1 or self.config.world is not None:
            return None
        i = self.robot_names.index(robot)
        path = self.log_dir / f"world-{robot}.yaml"
        path.write_text(f"# fleet robot {robot}: its own tag\n"
                        f"tags:\n  - {{id: {i}, family: 36h11, size: 0.20, x: 0.0, y: 0.0, yaw_deg: 0.0}}\n")
        return path

    def robot_children(self, robot: str) -> list[drivers.Child]:
        """The robot's processes for namespace ``robot``, from its driver."""
        c = self.config
        drv = drivers.get(c.driver)
        if c.mode not in drv.modes:
            raise StackError(f"the {drv.name} robot cannot run in {c.mode} mode "
                             f"(it runs: {', '.join(drv.modes)})")
        world = c.world or self.fleet_world(robot)
        return drv.children(drivers.Launch(robot=robot, mode=c.mode, world=world, start=c.start,
                                           args=tuple(c.driver_args)))

    def service_args(self, name: str, robot: str | None = None) -> list[str]:
        c = self.config
        if name == "detector":
            # lockstep: the tracker's refresh off the frame's path (the loop waits for each frame's
            # tags); realtime keeps it on the path, one window search fewer per refresh (CPU: fleets)
            defer = ["--defer-refresh"] if c.mode == "lockstep" else []
            return ["detector", *defer, *c.detector_args]
        if name == "controller":
            args = ["controller"]
            if c.params:
                args += ["--params", str(c.params)]
            if c.profile:
                args += ["--profile", c.profile]
            return args + list(c.controller_args)
        raise ValueError(f"unknown service {name!r}")

    def plan(self) -> list[tuple[str, list[str], str, str]]:
        """(child name, ibvs argv, robot namespace, ready token) of every process to start."""
        out = []
        for robot in self.robot_names:
            for name in self.service_names:
                if name == ROBOT:
                    out += [(self.child_name(ch.name, robot), ch.argv, robot, ch.token)
                            for ch in self.robot_children(robot)]
                else:
                    out.append((self.child_name(name, robot), self.service_args(name, robot), robot, name))
        return out

    def start(self) -> Stack:
        plan = self.plan()  # a bad driver or mode fails before anything starts
        if self.config.start_router:
            self._start_router()
        if self.config.restart.mode != "never" and plan:  # a ground router has nothing to supervise
            self.supervisor = Supervisor(self, self.config.restart)
            self.supervisor.attach()
        for name, argv, robot, token in plan:
            child = self._spawn(name, argv, robot, user=service_user(argv, token))
            if self.supervisor is not None:
                self.supervisor.watch(child)
        return self

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Block until every service's liveliness token is up; StackError if one dies."""
        pending = [(robot, token) for _name, _argv, robot, token in self.plan()]
        if not pending:
            return
        with Node("stack", self.settings, liveliness=False, handle_signals=False, wait_s=timeout) as node:
            assert node.session is not None
            deadline = time.monotonic() + timeout
            while pending:
                dead = self.dead()
                if dead is not None:
                    raise StackError(self.death_report(dead))
                if self.supervisor is not None and (gone := self.supervisor.given_up()):
                    raise StackError("; ".join(f"{n} {why}" for n, why in gone.items()))
                robot, service = pending[0]
                if wait_for_liveliness(node.session, Keys(robot).alive(service), 0.2):
                    pending.pop(0)
                elif time.monotonic() > deadline:
                    logs = "\n".join(f"--- {c.name}\n{c.tail(10)}" for c in self.children)
                    names = ", ".join(f"alive/{t} of {r}" for r, t in pending)
                    raise StackError(f"not ready after {timeout:g} s: {names}\n{logs}")

    # -- supervise -------------------------------------------------------------------------------
    def dead(self) -> Child | None:
        """The child whose exit ends the stack: any (restart never), or the router (on-failure:
        the supervisor restarts the services)."""
        for c in self.children:
            if c.proc.poll() is not None and (self.supervisor is None or c.name == "router"):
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
        """Start a service again (fault tests: detector killed, then back; the supervisor)."""
        self.children = [c for c in self.children if c.name != name or c.proc.poll() is None]
        for child, argv, robot, token in self.plan():
            if child == name:
                return self._spawn(name, argv, robot, append=True, user=service_user(argv, token))
        raise KeyError(name)

    respawn = restart

    def stop(self, timeout: float = 5.0) -> dict[str, int | None]:
        """SIGTERM services (reverse start order), then the router; SIGKILL stragglers."""
        codes: dict[str, int | None] = {}
        if self.supervisor is not None:  # no restart of what is being stopped
            self.supervisor.halt()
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
        if self.supervisor is not None:
            self.supervisor.stop()
        if self.credentials is not None:  # the router is gone: they open nothing any more
            self.credentials.remove()
            self.credentials = None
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
