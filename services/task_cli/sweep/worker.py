"""One sweep worker: an isolated lockstep stack (own router on a free loopback port, own robot
namespace) kept across flights that share its profile and sim arguments, and one flight at a time
on it through ``services.task_cli.flight.fly`` (the flight code of ``ibvs demo`` and the benches).

Plain Python: :mod:`.pool` runs it as a Ray actor, ``ibvs demo --scenario-seed`` and the plain-loop
baseline of ``bench/sweep.py`` call it directly.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

from schemas import ROBOT, Diagnostics, DiagnosticsRequest, ParamsRequest, ParamsResponse, Result
from services.common.bus import CallError, Node
from services.common.protocol import GoalEvent
from services.task_cli.flight import FlightReport, fly, rest_error
from services.task_cli.stack import Stack, StackConfig
from services.task_cli.sweep import cpu
from services.task_cli.sweep.spec import Flight

log = logging.getLogger("ibvs.sweep.worker")


class StackDied(RuntimeError):
    """A service of the worker's stack died during a flight; the message has its last log lines."""


# The imu at the frames only: the one sample a frame the controller uses, the same flight bit for bit
# and ~10 % less CPU a frame (docs/speed.md); a sweep records no imu. A flight's own sim_args come
# after it, so `--imu-rate 100` there wins.
SWEEP_SIM_ARGS = ("--imu-rate", "0")


def stack_config(flight: Flight, robot: str, log_dir: Path | None = None) -> StackConfig:
    return StackConfig(
        mode="lockstep",
        robot=robot,
        profile=flight.profile,
        world=Path(flight.world) if flight.world else None,
        driver_args=(*SWEEP_SIM_ARGS, *flight.sim_args),  # the sim driver's `ibvs sim` arguments
        log_level="WARNING",
        log_dir=log_dir,
    )


def set_params(node: Node, changes: dict[str, Any]) -> ParamsResponse:
    """Set controller parameters (``servo/params``); an empty set just reads them. A set the
    controller rejects (its error reply "rejected: <why>", nothing applied) is ``ok=False`` with
    the reason: the flight's result, not a fault of the worker."""
    try:
        req = ParamsRequest(set=changes, requester="ibvs sweep")
        return node.call(node.keys.servo_params, req, ParamsResponse, timeout=10)
    except CallError as exc:
        if exc.no_server or not exc.reason.startswith("rejected"):
            raise
        return ParamsResponse(ok=False, message=exc.reason)


def lockstep_misses(node: Node) -> int | None:
    """The sim's count of frames it stepped past without their cmd_vel (its lockstep timeout ran
    out: what the wall clock decided, so a flight with one is not re-flyable bit for bit), None
    when the robot does not say."""
    try:
        d = node.call(node.keys.diag(ROBOT), DiagnosticsRequest(), Diagnostics, timeout=5)
    except Exception:  # a robot without the counter or gone: nothing to say
        return None
    v = d.counters.get("misses")
    return int(v) if v is not None else None


def fly_flight(node: Node, flight: Flight, on_event: Any = None) -> tuple[FlightReport, Result | None]:
    """Fly ``flight`` on a running stack whose parameters are already set; returns the report and
    the wire Result (None when none came)."""
    got: dict[str, Result] = {}

    def events(ev: GoalEvent) -> None:
        if ev.kind == "result" and ev.result is not None:
            got["result"] = ev.result
        if on_event is not None:
            on_event(ev)

    sc = flight.to_scenario()
    rep = fly(
        node,
        sc,
        goal=sc.goal(timeout_s=flight.timeout_s, features=flight.features),
        hold_s=flight.hold_s,
        on_event=events,
    )
    return rep, got.get("result")


def ground_truth(rep: FlightReport, hold_s: float) -> dict[str, Any]:
    """The report's ground-truth figures plus the error where the robot came to rest: the first
    state ``hold_s`` sim s after the result (success fires while it may still drift); the last
    state when the flight has none that late (no result: no hold)."""
    out = rep.summary()
    out["rest_position_error_mm"] = out["rest_yaw_error_deg"] = out["rest_after_result_s"] = None
    if rep.errors and rep.status != "NO_REPLY":
        t_end = rep.result_stamp if rep.result_stamp is not None else rep.errors[0].stamp + rep.duration_s
        # not simply the last state: the sim goes on while the states are collected, so how many
        # came after the hold is the wall clock's doing (the figure differed between two runs)
        rest = rest_error(rep.errors, t_end, hold_s) or rep.errors[-1]
        out["rest_position_error_mm"] = rest.position_m * 1000.0
        out["rest_yaw_error_deg"] = abs(rest.yaw_deg)
        out["rest_after_result_s"] = rest.stamp - t_end
    return out


class FlightWorker:
    """Flies :class:`Flight` dicts one at a time; restarts its stack when the stack key changes or
    after a fault. Any exception leaves no stack behind (the next flight starts a fresh one)."""

    def __init__(self, log_dir: str | None = None) -> None:
        self.robot = f"sweep{os.getpid()}"
        self.log_dir = Path(log_dir) if log_dir else None
        self._stack: Stack | None = None
        self._node: Node | None = None
        self._key: tuple | None = None
        self._base: dict[str, Any] = {}  # the profile's values, to undo the last flight's sets
        self._set: set[str] = set()
        # the last stack start, until a flight reports it: (wall s, CPU s of its services so far)
        self._started: tuple[float, float] | None = None

    def pid(self) -> int:
        return os.getpid()

    def _ensure(self, flight: Flight) -> Node:
        if self._key != flight.stack_key() or self._stack is None:
            self.close()
            t0 = time.monotonic()
            sub = self.log_dir / f"{self.robot}-{int(time.time() * 1000)}" if self.log_dir else None
            stack = Stack(stack_config(flight, self.robot, sub))
            stack.__enter__()
            self._stack = stack
            try:
                node = Node("sweep", stack.settings, liveliness=False, handle_signals=False, wait_s=10)
                node.__enter__()
            except BaseException:
                self.close()
                raise
            self._node, self._key = node, flight.stack_key()
            r = set_params(node, {})
            self._base, self._set = dict(r.params), set()
            self._started = (time.monotonic() - t0, sum(cpu.snapshot(self._pids()[1:]).values()))
        assert self._node is not None
        return self._node

    def describe(self, flight: dict) -> dict[str, Any]:
        """The running controller's parameter values and descriptors (ranges) for ``flight``'s stack."""
        node = self._ensure(Flight.model_validate(flight))
        r = node.call(node.keys.servo_params, ParamsRequest(describe=True), ParamsResponse, timeout=10)
        return {"params": r.params, "descriptors": {k: d.model_dump() for k, d in r.descriptors.items()}}

    def fly(self, flight_dict: dict) -> dict[str, Any]:
        flight = Flight.model_validate(flight_dict)
        t0 = time.monotonic()
        try:
            node = self._ensure(flight)
            cpu0 = cpu.snapshot(self._pids())
            changes = {k: self._base[k] for k in self._set - set(flight.params) if k in self._base}
            changes.update(flight.params)
            if changes:
                r = set_params(node, changes)
                if not r.ok:  # a bad combination (e.g. lambda/inf > lambda/zero): this flight's result
                    self._set = set()
                    set_params(node, {k: self._base[k] for k in changes if k in self._base})
                    return self._record(flight, "PARAMS_REJECTED", r.message, None, None, t0)
            self._set = set(flight.params)
            t_fly, misses0 = time.monotonic(), lockstep_misses(node)
            rep, result = fly_flight(node, flight)
            t_fly = time.monotonic() - t_fly
            cpu_s = cpu.delta(cpu0, cpu.snapshot(self._pids()))
            misses1 = lockstep_misses(node)
        except BaseException:
            dead = self._stack.dead() if self._stack is not None else None
            report = self._stack.death_report(dead) if dead is not None and self._stack is not None else None
            self.close()
            if report is not None:
                raise StackDied(report) from None
            raise
        assert self._stack is not None
        dead = self._stack.dead()
        if dead is not None:  # a flight on a dying stack is not a figure of the controller
            report = self._stack.death_report(dead)
            self.close()
            raise StackDied(report)
        rec = self._record(flight, rep.status, rep.message, rep, result, t0)
        rec["fly_wall_s"] = t_fly  # the flight alone: from the reset to the end of its hold
        rec["cpu_s"] = cpu_s  # per process, over the flight (cpu.py): the work, whatever the cores
        # 0: every frame waited for its command (re-flyable from the seed); None: not known
        rec["lockstep_misses"] = misses1 - misses0 if misses0 is not None and misses1 is not None else None
        return rec

    def _pids(self) -> list[tuple[str, int]]:
        kids = [(c.name, c.proc.pid) for c in self._stack.children] if self._stack is not None else []
        return [("worker", os.getpid()), *kids]

    def _record(
        self,
        flight: Flight,
        status: str,
        message: str,
        rep: FlightReport | None,
        result: Result | None,
        t0: float,
    ) -> dict[str, Any]:
        started, self._started = self._started, None
        return {
            "id": flight.id,
            "seed": flight.seed,
            "variant": flight.variant,
            "status": status,
            "message": message,
            "flight": flight.model_dump(mode="json"),
            "result": result.model_dump(mode="json") if result is not None else None,
            "ground_truth": ground_truth(rep, flight.hold_s) if rep is not None else None,
            "worker_pid": os.getpid(),
            "wall_s": time.monotonic() - t0,
            # a stack start before this flight (None: the stack was reused): wall s, its services' CPU s
            "stack_start_s": started[0] if started else None,
            "stack_start_cpu_s": started[1] if started else None,
        }

    def close(self) -> None:
        if self._node is not None:
            try:
                self._node.close()
            except Exception:  # the router may be gone already
                log.debug("node close failed", exc_info=True)
            self._node = None
        if self._stack is not None:
            self._stack.close()
            self._stack = None
        self._key = None
