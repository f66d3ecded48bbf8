"""Ray workers that fly :class:`~services.task_cli.sweep.spec.Flight` s, results as they finish.

Local by default, on loopback only: ``ray.init(_node_ip_address="127.0.0.1")``, no dashboard, no
usage stats; ``--address`` joins an existing cluster instead. Each worker is one Ray actor (a
process) running one stack at a time (:class:`~services.task_cli.sweep.worker.FlightWorker`), 1 CPU each.

Faults: a flight whose worker process died (``RayActorError``) or whose stack died or raised
(the worker's exception) is flown again once on another worker; the record says so in ``faults``.
A second fault gives a record with status ``WORKER_FAILED``. A dead worker is replaced.
"""

from __future__ import annotations

import collections
import logging
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.task_cli.sweep.spec import Flight

log = logging.getLogger("ibvs.sweep.pool")

LOOPBACK = "127.0.0.1"


class RayUnavailable(RuntimeError):
    """Ray did not start (or the cluster at --address did not answer); the text says why."""


def init_ray(workers: int | None, address: str | None = None) -> int:
    """Start (or join, with ``address``) Ray; returns the number of workers to use (default: the
    CPUs Ray has). Local Ray binds every socket to 127.0.0.1 (checked with ss, docs/sweep.md)."""
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # no usage report leaves the machine
    if not address:
        # ray.init(_node_ip_address="127.0.0.1") alone is not enough: Ray 2.x swaps a loopback
        # node address for the machine's primary one (services.resolve_ip_for_localhost) unless
        # "clusters" are off, and then its gRPC servers, agents and workers bind 127.0.0.1 only.
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    import ray
    from ray._private import ray_constants

    if not address and ray_constants.ENABLE_RAY_CLUSTER and not ray.is_initialized():
        raise RuntimeError(
            "ray was imported before init_ray: set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 "
            "first, or local Ray would listen on every address"
        )

    # The workers import this tree's code like the driver (a worktree or a checkout on PYTHONPATH).
    env = {k: os.environ[k] for k in ("PYTHONPATH", "MUJOCO_GL") if k in os.environ}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    if not address:
        env["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    if ray.is_initialized():
        pass
    elif address:
        try:
            ray.init(address=address, runtime_env={"env_vars": env}, log_to_driver=False)
        except Exception as exc:
            raise RayUnavailable(f"cannot join the Ray cluster at {address}: {exc}") from None
    else:
        _init_local(ray, workers, env)
    return workers or max(1, int(ray.cluster_resources().get("CPU", 1)))


def _init_local(ray: Any, workers: int | None, env: dict[str, str], attempts: int = 3) -> None:
    """Start local Ray, up to ``attempts`` times: on an overloaded machine Ray 2.x's raylet can die
    waiting (15 s, hard-coded) for its dashboard agent's port file, or the driver gives up on the
    node after 30 s (hard-coded: "The current node timed out during startup"; Ray issue 65983);
    at load ~20 on 2 cores two attempts in a row failed."""
    for attempt in range(1, attempts + 1):
        try:
            ray.init(
                # "local": a new instance, never the cluster of a `ray start` on this machine or of
                # RAY_ADDRESS (ray.init() would join it: its addresses, not loopback)
                address="local",
                num_cpus=workers or os.cpu_count() or 1,
                _node_ip_address=LOOPBACK,
                include_dashboard=False,
                runtime_env={"env_vars": env},
                log_to_driver=False,
            )
            return
        except Exception as exc:
            ray.shutdown()
            if attempt == attempts:
                raise RayUnavailable(f"local Ray did not start ({attempts} attempts): {exc} (on a machine "
                                     "this busy its raylet may time out waiting for its agents)") from None
            log.warning("local Ray did not start (%s): once more", _first_line(exc))


@dataclass
class _Slot:
    actor: Any
    pid_ref: Any = None  # asked first: actor tasks run in order, a later ask waits for the flights
    key: tuple | None = None  # stack key of its last flight (reused when the next one matches)
    busy: bool = False


@dataclass
class _Job:
    flight: Flight
    attempt: int = 1
    avoid: int | None = None  # slot index that faulted on it
    faults: list[dict[str, Any]] = field(default_factory=list)


class Pool:
    """``submit`` flights, iterate :meth:`results` (records in completion order); more can be
    submitted while iterating (``ibvs tune``). ``on_dispatch(slot, pid, flight)`` is told where
    each flight goes."""

    def __init__(
        self,
        workers: int,
        log_dir: str | None = None,
        on_dispatch: Callable[[int, int, Flight], None] | None = None,
    ) -> None:
        import ray

        from services.task_cli.sweep.worker import FlightWorker

        self._ray = ray
        self._cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(FlightWorker)
        self._log_dir = log_dir
        self.slots = [self._new_slot() for _ in range(workers)]
        self.pids: dict[int, int] = {}
        self._pending: collections.deque[_Job] = collections.deque()
        self._running: dict[Any, tuple[int, _Job]] = {}
        self.on_dispatch = on_dispatch
        self.replaced = 0

    def _new_slot(self) -> _Slot:
        actor = self._cls.remote(self._log_dir)
        return _Slot(actor, actor.pid.remote())

    def submit(self, flight: Flight) -> None:
        self._pending.append(_Job(flight))

    def _pick(self, i: int) -> _Job | None:
        """The next job for slot ``i``: one its running stack can fly, else the first it may take."""
        slot = self.slots[i]
        first = None
        for job in self._pending:
            if job.avoid == i and len(self.slots) > 1:
                continue
            if job.flight.stack_key() == slot.key:
                first = job
                break
            first = first or job
        if first is not None:
            self._pending.remove(first)
        return first

    def _dispatch(self) -> None:
        for i, slot in enumerate(self.slots):
            if slot.busy or not self._pending:
                continue
            job = self._pick(i)
            if job is None:
                continue
            ref = slot.actor.fly.remote(job.flight.model_dump(mode="json"))
            slot.busy, slot.key = True, job.flight.stack_key()
            self._running[ref] = (i, job)
            if self.on_dispatch is not None:
                self.on_dispatch(i, self.pid(i), job.flight)

    def pid(self, i: int) -> int:
        if i not in self.pids:
            self.pids[i] = self._ray.get(self.slots[i].pid_ref, timeout=120)
        return self.pids[i]

    def results(self) -> Iterator[dict[str, Any]]:
        ray = self._ray
        while True:
            self._dispatch()
            if not self._running:
                return
            # in steps of 1 s: a Ctrl-C is raised here between them (one ray.wait without a
            # timeout did not return to Python for it: `ibvs tune` went on after SIGINT)
            done, _ = ray.wait(list(self._running), num_returns=1, timeout=1.0)
            if not done:
                continue
            ref = done[0]
            i, job = self._running.pop(ref)
            slot = self.slots[i]
            slot.busy = False
            try:
                rec = ray.get(ref)
            except ray.exceptions.RayActorError as exc:  # the worker process died
                pid = self.pids.pop(i, None)
                self.slots[i] = self._new_slot()
                self.replaced += 1
                rec = self._fault(i, job, pid, f"worker died: {_first_line(exc)}")
            except ray.exceptions.RayTaskError as exc:  # the stack died or the flight raised
                slot.key = None
                cause = exc.cause if exc.cause is not None else exc
                rec = self._fault(i, job, self.pids.get(i), f"{type(cause).__name__}: {_first_line(cause)}")
            if rec is not None:
                rec["attempts"] = job.attempt
                rec["faults"] = job.faults
                yield rec

    def _fault(self, i: int, job: _Job, pid: int | None, why: str) -> dict[str, Any] | None:
        log.warning("flight %s on worker %d (pid %s): %s", job.flight.id, i, pid, why)
        job.faults.append({"attempt": job.attempt, "worker": i, "worker_pid": pid, "error": why})
        if job.attempt < 2:
            job.attempt += 1
            job.avoid = i
            self._pending.appendleft(job)
            return None
        return {
            "id": job.flight.id,
            "seed": job.flight.seed,
            "variant": job.flight.variant,
            "status": "WORKER_FAILED",
            "message": why,
            "flight": job.flight.model_dump(mode="json"),
            "result": None,
            "ground_truth": None,
            "worker_pid": pid,
            "wall_s": None,
        }

    def describe(self, flight: Flight) -> dict[str, Any]:
        """The running controller's values and descriptors on ``flight``'s stack: a worker that has
        it running answers (no stack start), else the first worker starts one."""
        i = next((i for i, s in enumerate(self.slots) if s.key == flight.stack_key()), 0)
        self.slots[i].key = flight.stack_key()
        return self._ray.get(self.slots[i].actor.describe.remote(flight.model_dump(mode="json")), timeout=300)

    def close(self, graceful: bool = True) -> None:
        """Stop every worker (graceful: let each stop its stack first)."""
        ray = self._ray
        if graceful:
            refs = [s.actor.close.remote() for s in self.slots]
            try:
                ray.get(refs, timeout=30)
            except Exception:  # a dead worker: nothing to stop
                log.debug("worker close", exc_info=True)
        for s in self.slots:
            try:
                ray.kill(s.actor)  # its stack's services get SIGTERM from the kernel (parent death)
            except Exception:  # Ray itself going down (Ctrl-C reached it too)
                log.debug("ray.kill", exc_info=True)
        self._running.clear()
        self._pending.clear()


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return (lines[0] if lines else type(exc).__name__)[:500]


def ray_pids() -> list[int]:
    """Pids of this machine's Ray processes by their command line: raylet, GCS, agents, monitors
    and the Python workers (the ones that fly are among them; Linux ``/proc``)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if re.search(r"ray::|raylet|gcs_server|/ray/", cmd):
                out.append(int(d))
    return out


def shutdown() -> None:
    import ray

    if ray.is_initialized():
        ray.shutdown()
