"""Crash-only supervision of a stack's services (``ibvs up --restart on-failure``).

A service that exits is started again after a backoff; a crash loop is stopped and reported, never
looped forever; the router is never taken down by a service's failure (the stack stops it only on
Ctrl-C). Two halves:

- :class:`RestartBook`: the decisions, pure (tests call it with their own clock): restart after
  ``backoff_s * 2**k`` (capped at ``backoff_max_s``), give up after ``max_exits`` exits within
  ``window_s`` or ``start_failures`` exits in a row before the service became ready;
- :class:`Supervisor`: the wiring. One waiter thread per child (``Popen.wait``: an exit is seen at
  once, not at the next poll), the restarts, and a bus presence ``alive/supervisor`` +
  ``diag/supervisor`` whose counters say, per service, ``<name>.restarts``, ``<name>.last_exit``
  (exit code; -N = killed by signal N), ``<name>.up`` and ``<name>.given_up``.

When the controller dies with a goal in flight its goal stream just ends; the supervisor, which
follows ``servo/feedback``, publishes that goal's ABORTED result on ``servo/result`` naming the
controller and its exit, so the client's reply says what happened (docs/protocol.md).
"""

from __future__ import annotations

import logging
import queue
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from schemas import Feedback, Result, clip

if TYPE_CHECKING:
    from services.task_cli.stack import Child, Stack

log = logging.getLogger("ibvs.supervisor")

RestartMode = Literal["never", "on-failure"]


@dataclass(frozen=True)
class RestartPolicy:
    """When a service that exited is started again (wall seconds)."""

    mode: RestartMode = "never"  # never: the first exit stops the stack (fail-fast, the tests' default)
    backoff_s: float = 0.5  # the first restart's delay; doubled at each exit in a row
    backoff_max_s: float = 8.0
    max_exits: int = 5  # this many exits within window_s: a crash loop, given up
    window_s: float = 60.0
    start_failures: int = 3  # this many exits in a row before the service ever became ready: given up

    def __post_init__(self) -> None:
        if self.mode not in ("never", "on-failure"):
            raise ValueError(f"restart mode {self.mode!r}: expected never or on-failure")
        if not (self.backoff_s > 0 and self.backoff_max_s >= self.backoff_s and self.window_s > 0
                and self.max_exits >= 1 and self.start_failures >= 1):
            raise ValueError(f"restart policy out of range: {self}")


def exit_text(code: int | None) -> str:
    """``code 1`` / ``killed by SIGKILL`` (Popen gives -N for a death by signal N)."""
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


@dataclass
class ServiceRecord:
    """One service's history, as the book keeps it."""

    exits: list[float] = field(default_factory=list)  # wall times (the policy's clock) of exits
    restarts: int = 0
    in_a_row: int = 0  # exits since the service was last ready
    unready_in_a_row: int = 0  # exits in a row that came before it became ready
    ready: bool = False
    last_exit: int | None = None
    given_up: str | None = None  # why it is no longer restarted


class RestartBook:
    """Decides, for each exit, the delay before the restart or why the service is given up."""

    def __init__(self, policy: RestartPolicy) -> None:
        self.policy = policy
        self.records: dict[str, ServiceRecord] = {}

    def record(self, name: str) -> ServiceRecord:
        return self.records.setdefault(name, ServiceRecord())

    def ready(self, name: str) -> None:
        r = self.record(name)
        r.ready, r.in_a_row, r.unready_in_a_row = True, 0, 0

    def exited(self, name: str, code: int | None, now: float) -> float | None:
        """Seconds to wait before the restart, or None: given up (the reason in ``given_up``)."""
        p, r = self.policy, self.record(name)
        r.last_exit = code
        r.exits = [t for t in r.exits if now - t < p.window_s] + [now]
        r.in_a_row += 1
        r.unready_in_a_row = r.unready_in_a_row + 1 if not r.ready else 1
        was_ready, r.ready = r.ready, False
        if len(r.exits) >= p.max_exits:
            r.given_up = f"{len(r.exits)} exits within {p.window_s:g} s (last: {exit_text(code)})"
            return None
        if not was_ready and r.unready_in_a_row >= p.start_failures:
            r.given_up = (f"exited {r.unready_in_a_row} times in a row before becoming ready "
                          f"(last: {exit_text(code)})")
            return None
        return min(p.backoff_max_s, p.backoff_s * 2 ** (r.in_a_row - 1))


@dataclass(frozen=True)
class Event:
    """What the supervisor tells ``ibvs up``'s console: ``exit``, ``restart``, ``ready``, ``given-up``."""

    kind: str
    service: str
    text: str


class Supervisor:
    """Restarts the stack's children by :class:`RestartPolicy`; serves ``diag/supervisor``."""

    def __init__(self, stack: Stack, policy: RestartPolicy) -> None:
        self.stack, self.policy = stack, policy
        self.book = RestartBook(policy)
        self.events: queue.Queue[Event] = queue.Queue()
        self._stopping = threading.Event()
        self._lock = threading.Lock()
        self._due: list[tuple[float, str]] = []  # (monotonic time, child name) of restarts to make
        self._thread = threading.Thread(target=self._run, name="supervisor", daemon=True)
        self._node = None
        self._goal: str | None = None  # the controller's goal in flight (from servo/feedback)
        self._result_pub = None
        self._plan: list = []
        self.on_event: Callable[[Event], None] | None = None

    # -- bus presence ------------------------------------------------------------------------------
    def attach(self) -> None:
        """Join the stack's router (once it listens): ``alive/supervisor``, ``diag/supervisor``,
        readiness from the services' tokens and the goal in flight."""
        from services.common.bus import Node

        self._plan = self.stack.plan()  # (child, argv, robot, token), once
        node = Node("supervisor", self.stack.settings_for(self.stack.robot_names[0], "supervisor"),
                    handle_signals=False, wait_s=20)
        node.__enter__()
        self._node = node
        self._result_pub = node.publisher(node.keys.servo_result, Result)
        node.subscriber(node.keys.servo_feedback, Feedback, on_message=self._on_feedback)
        node.subscriber(node.keys.servo_result, Result, on_message=self._on_result)
        for robot in self.stack.robot_names:
            node.liveliness_subscriber(f"ibvs/{robot}/alive/*",
                                       lambda key, alive, r=robot: self._on_token(r, key, alive))
        node.counters.update({"restarts": lambda: sum(r.restarts for r in self.book.records.values())})
        node.ready()
        self._thread.start()

    def _counters_for(self, names: list[str]) -> None:
        if self._node is None:
            return
        for name in names:
            if name == "router" or f"{name}.restarts" in self._node.counters:
                continue
            rec = self.book.record(name)
            self._node.counters.update({
                f"{name}.restarts": lambda r=rec: r.restarts,
                f"{name}.last_exit": lambda r=rec: r.last_exit if r.last_exit is not None else 0,
                f"{name}.up": lambda n=name: int(self._alive(n)),
                f"{name}.given_up": lambda r=rec: int(r.given_up is not None),
            })

    def _alive(self, name: str) -> bool:
        try:
            return self.stack.child(name).proc.poll() is None
        except KeyError:
            return False

    def _on_feedback(self, fb: Feedback) -> None:
        self._goal = fb.goal_id

    def _on_result(self, res: Result) -> None:
        if res.goal_id == self._goal:
            self._goal = None

    def _on_token(self, robot: str, key: str, alive: bool) -> None:
        if not alive:
            return
        token = key.rsplit("/", 1)[-1]
        for name, _argv, r, tok in self._plan:
            if r == robot and tok == token:
                rec = self.book.record(name)
                if not rec.ready:
                    self.book.ready(name)
                    if rec.restarts:
                        self._emit("ready", name, f"{name} is back (restart {rec.restarts})")

    # -- supervision -------------------------------------------------------------------------------
    def watch(self, child: Child) -> None:
        """Wait for ``child``'s exit on a thread of its own."""
        self._counters_for([child.name])
        threading.Thread(target=self._wait, args=(child,), name=f"wait:{child.name}", daemon=True).start()

    def _wait(self, child: Child) -> None:
        code = child.proc.wait()
        if self._stopping.is_set() or child.name == "router":
            return  # the router's exit is the stack's (Stack.dead), never restarted under it
        self._exited(child, code)

    def _exited(self, child: Child, code: int) -> None:
        name = child.name
        with self._lock:
            delay = self.book.exited(name, code, time.monotonic())
            rec = self.book.record(name)
        self._emit("exit", name, f"{name} exited ({exit_text(code)})")
        if name.split(".", 1)[0] == "controller":
            self._abort_goal(name, code, delay is not None)
        if delay is None:
            self._emit("given-up", name, f"{name} is not restarted: {rec.given_up}; its last log lines:\n"
                       f"{child.tail(10)}")
            return
        self._emit("restart", name, f"{name}: restart {rec.restarts + 1} in {delay:.1f} s")
        with self._lock:
            self._due.append((time.monotonic() + delay, name))

    def _run(self) -> None:
        """The one thread that starts children again. It must live as long as the stack: the
        children's parent-death signal (PR_SET_PDEATHSIG) fires when the THREAD that forked them
        ends, so a child started from a short-lived thread was SIGTERMed at once."""
        while not self._stopping.wait(0.05):
            now = time.monotonic()
            with self._lock:
                due = [n for t, n in self._due if t <= now]
                self._due = [(t, n) for t, n in self._due if t > now]
            for name in due:
                self._restart(name)

    def _restart(self, name: str) -> None:
        if self._stopping.is_set():
            return
        with self._lock:
            self.book.record(name).restarts += 1
        try:
            child = self.stack.respawn(name)
        except Exception as exc:  # could not even start it: counted as an exit
            log.exception("could not restart %s", name)
            self._emit("exit", name, f"{name} could not be started: {exc}")
            return
        self.watch(child)

    def _abort_goal(self, name: str, code: int, restarting: bool) -> None:
        """The controller died with a goal in flight: its stream ended without a result; say why."""
        gid, pub = self._goal, self._result_pub
        if gid is None or pub is None:
            return
        self._goal = None
        then = "the supervisor restarts it" if restarting else "it is not restarted (crash loop)"
        msg = clip(f"{name} exited ({exit_text(code)}) during the goal: {then}; "
                   "the robot stops on its watchdog")
        try:
            pub.put(Result(goal_id=gid, status="ABORTED", message=msg))
        except Exception:
            log.exception("could not publish the aborted result of goal %s", gid)

    def _emit(self, kind: str, service: str, text: str) -> None:
        # the log is the console of `ibvs up` (its stderr); events are for the callers' decisions
        (log.error if kind == "given-up" else log.warning if kind == "exit" else log.info)("%s", text)
        ev = Event(kind, service, text)
        self.events.put(ev)
        if self.on_event is not None:
            self.on_event(ev)

    def given_up(self) -> dict[str, str]:
        with self._lock:
            return {n: r.given_up for n, r in self.book.records.items() if r.given_up is not None}

    def halt(self) -> None:
        """No restart from now on (the stack is stopping its children)."""
        self._stopping.set()

    def stop(self) -> None:
        """Halt, then end the thread and the bus presence: only once the children are gone, since
        the thread's end sends the children it started their parent-death SIGTERM."""
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join(5)
        if self._node is not None:
            self._node.__exit__(None, None, None)
            self._node = None
