"""``ibvs sweep`` / ``ibvs tune`` against a real local Ray (one instance for the module) and real
lockstep stacks: a small sweep (loopback sockets only, a flight re-flown from its seed), a worker
killed mid-sweep, resume, a short tune that writes a profile the controller then runs on."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from ibvs_testing import REPO, ibvs_cmd, wait_until

from schemas import Result
from services.task_cli.sweep.spec import Flight, SweepSpec, expand

# A local Ray starts in ~5 s on a quiet machine but took minutes on an overloaded one (its first
# start can fail and is retried: services/task_cli/sweep/pool.py), which the module fixture pays.
pytestmark = pytest.mark.timeout(900)

# Short flights: starts close above tag 0, goals 1-1.2 m above it, small yaw.
SMALL = {
    "name": "t",
    "scenarios": [{"name": "near", "start": [0.15, -0.1, 1.2, 10.0]}],
    "random": {"count": 3, "altitude_m": [1.0, 1.3], "radius": [0.0, 0.15], "yaw_deg": [-15, 15],
               "depth_m": [1.0, 1.2], "offset_m": [0.0, 0.05], "goal_yaw_deg": [-10, 10]},
    "timeout_s": 20.0,
    "hold_s": 1.0,
    "final_error_limit_mm": 10.0,
}


@pytest.fixture(scope="module")
def pool() -> Iterator:
    """One local Ray and one pool of 2 workers for the module (Ray and stack start-up cost seconds)."""
    from services.task_cli.sweep.pool import Pool, init_ray, shutdown

    p = Pool(init_ray(2))
    try:
        yield p
    finally:
        p.close()
        shutdown()


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    d = tmp_path_factory.mktemp("sweep")
    spec_path = d / "spec.yaml"
    spec_path.write_text(json.dumps(SMALL))  # JSON is YAML
    return spec_path, expand(SweepSpec.model_validate(SMALL))


def ray_sockets() -> tuple[int, list[str]]:
    """(number of sockets of Ray's processes and ours, those not on 127.0.0.1), from ss."""
    from services.task_cli.sweep.pool import ray_pids

    pids = {os.getpid(), *ray_pids()}
    n, off = 0, []
    for proto in ("-tanp", "-uanp"):
        out = subprocess.run(["ss", proto], capture_output=True, text=True, check=True).stdout
        for line in out.splitlines()[1:]:
            if not pids & {int(p) for p in re.findall(r"pid=(\d+)", line)}:
                continue
            n += 1
            local = line.split()[3]
            if not (local.startswith("127.0.0.1:") or local.startswith("[::ffff:127.0.0.1]:")):
                off.append(line)
    return n, off


def test_small_sweep_two_workers_loopback_and_refly(pool, small: tuple[Path, list],
                                                    tmp_path: Path) -> None:
    from services.task_cli.sweep import report
    from services.task_cli.sweep.run import JSONL, read_jsonl, run_flights

    spec_path, flights = small
    sockets: list[tuple[int, list[str]]] = []
    out = run_flights(flights, tmp_path, pool=pool, progress=False,
                      on_record=lambda rec: sockets.append(ray_sockets()))
    assert not out.interrupted and out.flown == 4 and out.workers == 2
    recs = read_jsonl(tmp_path / JSONL)
    assert sorted(r["id"] for r in recs) == sorted(f.id for f in flights)
    assert len({r["worker_pid"] for r in recs}) == 2  # both workers flew
    for r in recs:
        assert r["status"] == "SUCCEEDED", r
        res = Result.model_validate(r["result"])  # the wire Result, as the controller sent it
        assert res.status == "SUCCEEDED" and res.duration_s > 0
        gt = r["ground_truth"]
        assert gt["settling_time_s"] is not None and gt["rest_position_error_mm"] is not None
        assert gt["rest_after_result_s"] >= 0.9  # the rest error is taken after the hold, not at success
        # what the flight cost, per process of the worker and its stack (CPU s from /proc)
        assert {"worker", "router", "sim", "detector", "controller"} <= set(r["cpu_s"]), r["cpu_s"]
        assert r["cpu_s"]["sim"] > 0 and 0 < r["fly_wall_s"] <= r["wall_s"]
        assert r["lockstep_misses"] is not None and r["lockstep_misses"] >= 0
    # each worker started its stack once (before its first flight) and kept it for the others
    started = [r for r in recs if r["stack_start_s"] is not None]
    assert sorted(r["worker_pid"] for r in started) == sorted({r["worker_pid"] for r in recs})
    assert all(r["stack_start_s"] > 0 and r["stack_start_cpu_s"] > 0 for r in started)
    # every socket of Ray's processes (and ours) while the flights ran was on loopback
    assert all(n > 0 for n, _ in sockets)
    assert [off for _, off in sockets if off] == []
    s = report.summarize(recs, SMALL["final_error_limit_mm"], str(spec_path))
    assert s["n"] == 4 and s["success_rate"] == 1.0 and s["settling_s"]["p50"] is not None
    pngs = report.plot_sweep(recs, tmp_path)
    assert all(p.stat().st_size > 0 for p in pngs)
    # the worst flight, re-flown from its seed alone on a fresh stack: the same figures
    worst = next(r for r in recs if r["id"] == s["worst"][0]["id"])
    cmd = ibvs_cmd("demo", "--spec", str(spec_path), "--scenario-seed", str(worst["seed"]), "--variant", "0",
                   "--json")
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=180)
    assert p.returncode == 0, p.stderr
    demo = json.loads(p.stdout.strip().splitlines()[-1])
    assert worst["lockstep_misses"] == 0  # every frame waited for its command: nothing the wall clock decided
    # (to 1e-9: each episode's sim clock starts where the last ended, time differences can differ
    # in the last float digit; the frames served must be the same)
    assert demo["iterations"] == worst["result"]["iterations"]
    assert demo["settling_time_s"] == pytest.approx(worst["ground_truth"]["settling_time_s"], abs=1e-9)
    assert demo["final_position_error_mm"] == pytest.approx(worst["ground_truth"]["final_position_error_mm"],
                                                            abs=1e-9)
    assert demo["duration_s"] == pytest.approx(worst["result"]["duration_s"], abs=1e-9)


def test_worker_killed_mid_sweep_is_retried_and_reported(pool, small: tuple[Path, list],
                                                         tmp_path: Path) -> None:
    from services.task_cli.sweep.run import run_flights

    _, flights = small
    killed: list[tuple[int, str]] = []

    def on_dispatch(slot: int, pid: int, flight) -> None:
        if not killed:  # the first flight's worker, while it flies (its stack is up from the sweep before)
            killed.append((pid, flight.id))
            threading.Timer(0.5, os.kill, (pid, signal.SIGKILL)).start()

    out = run_flights(flights[:3], tmp_path, pool=pool, progress=False, on_dispatch=on_dispatch)
    assert len(out.records) == 3 and not out.interrupted
    pid, fid = killed[0]
    rec = next(r for r in out.records if r["id"] == fid)
    assert rec["attempts"] == 2 and rec["status"] == "SUCCEEDED", rec
    assert rec["worker_pid"] != pid  # flown again on another worker
    assert rec["faults"][0]["worker_pid"] == pid and "died" in rec["faults"][0]["error"]
    assert out.replaced_workers == 1 and [f["id"] for f in out.faults] == [fid]
    assert all(r["status"] == "SUCCEEDED" for r in out.records)
    # the dead worker's stack went with it (its services die with their parent)
    left = f"sweep{pid}"
    assert wait_until(lambda: not stack_processes(left), 20.0), describe(stack_processes(left))


def stack_processes(robot: str) -> list[int]:
    """Pids of the processes whose environment names robot namespace ``robot``."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                env = Path(f"/proc/{d}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if f"IBVS_ROBOT={robot}".encode() in env:
                out.append(int(d))
    return out


def describe(pids: list[int]) -> list[str]:
    """What each process is and does (a CI run once found one left 20 s after the kill: pid only)."""
    out = []
    for pid in pids:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            status = dict(ln.split(":\t", 1) for ln in Path(f"/proc/{pid}/status").read_text().splitlines()
                          if ":\t" in ln)
            wchan = Path(f"/proc/{pid}/wchan").read_text()
        except OSError as exc:
            out.append(f"{pid}: gone ({exc})")
            continue
        out.append(f"{pid} ppid {status.get('PPid', '?').strip()} {status.get('State', '?').strip()} "
                   f"wchan {wchan}: {cmd}")
    return out


def test_rejected_parameters_are_the_flights_result(pool, small: tuple[Path, list], tmp_path: Path) -> None:
    """A combination the controller refuses (lambda/inf above lambda/zero) is a record with the
    reason, tried once, not a fault of the worker (it was retried on another one, stack restarts
    and all, when the controller's refusal came as an error reply)."""
    from services.task_cli.sweep.run import run_flights

    _, flights = small
    bad = flights[0].model_copy(update={"id": "bad", "params": {"lambda/zero": 1.5, "lambda/inf": 2.0}})
    out = run_flights([bad], tmp_path, pool=pool, progress=False)
    (rec,) = out.records
    assert rec["status"] == "PARAMS_REJECTED" and "lambda/inf" in rec["message"], rec
    assert rec["attempts"] == 1 and rec["faults"] == [] and out.replaced_workers == 0


def test_resume_skips_finished_flights(pool, small: tuple[Path, list], tmp_path: Path) -> None:
    from services.task_cli.sweep.run import JSONL, SweepError, read_jsonl, run_flights

    _, flights = small
    first = run_flights(flights[:2], tmp_path, pool=pool, progress=False)
    assert first.flown == 2 and first.workers == 2
    with (tmp_path / JSONL).open("a") as f:
        f.write('{"id": "s1001-v0", "status": "SUCC')  # a line cut short by a crash
    with pytest.raises(SweepError, match="--resume"):
        run_flights(flights, tmp_path, pool=pool, progress=False)
    again = run_flights(flights, tmp_path, pool=pool, progress=False, resume=True)
    assert again.skipped == 2 and again.flown == 2
    recs = read_jsonl(tmp_path / JSONL)
    assert sorted(r["id"] for r in recs) == sorted(f.id for f in flights)  # each once, none lost
    assert {r["id"] for r in recs[:2]} == {f.id for f in flights[:2]}  # the earlier lines kept as they were


def out_records(tune_dir: Path) -> list[dict]:
    from services.task_cli.sweep.run import JSONL, read_jsonl

    return read_jsonl(tune_dir / "holdout" / JSONL)


def test_tune_writes_a_profile_the_controller_runs(pool, tmp_path: Path) -> None:
    from services.controller.params import Params
    from services.task_cli.sweep.tune import run_tune

    spec = SweepSpec.model_validate({
        **SMALL, "scenarios": [], "random": {**SMALL["random"], "count": 1},
        "tune": {"trials": 2, "params": {"lambda/zero": {"min": 1.2, "max": 2.0}, "lambda/w": {"max": 2.0}},
                 "objective": "mean", "enqueue": [{"lambda/zero": 1.9, "lambda/w": 1.7}],
                 "holdout": {"thesis_cases": [], "count": 1, "compare": ["default"]}}})
    out = run_tune(spec, tmp_path / "spec.yaml", tmp_path, pool=pool, progress=False)
    assert len(out["trials"]) == 2
    # the base profile first, then the spec's candidate; the objective is the mean settling time
    by_number = {t["trial"]: t for t in out["trials"]}
    assert by_number[0]["params"] == {"lambda/zero": 1.5, "lambda/w": 1.0}  # `default`'s values
    assert by_number[1]["params"] == {"lambda/zero": 1.9, "lambda/w": 1.7}
    assert not by_number[0]["bad"], by_number[0]  # `default` flies the short set well within 10 mm
    assert by_number[0]["value"] == pytest.approx(by_number[0]["mean_settling_s"])
    w = out["space"]["lambda/w"]  # {max: 2} within the running controller's descriptor: (0, 100]
    assert w["high"] == 2.0 and 0.0 < w["low"] < 1e-3
    tuned = Path(out["profile"])
    best = out["best"]["params"]
    assert Params.load(tuned)["lambda/zero"] == pytest.approx(best["lambda/zero"])
    assert set(out["compare"]) == {"default", "tuned"}
    assert out["compare"]["tuned"]["summary"]["n"] == 1
    # `ibvs up --profile FILE`'s path: the controller started with the file (`controller --profile
    # FILE`, on the worker's stack that flew the held-back flight with it) serves its values
    flown = next(r for r in out_records(tmp_path) if r["flight"]["profile"] == str(tuned.resolve()))
    running = pool.describe(Flight.model_validate(flown["flight"]))["params"]
    assert running["lambda/zero"] == pytest.approx(best["lambda/zero"])
    assert running["lambda/w"] == pytest.approx(best["lambda/w"])
    bad = tmp_path / "bad.yaml"
    bad.write_text("lambda/zero: -1\n")
    p = subprocess.run(ibvs_cmd("up", "--profile", str(bad)), capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 2 and "lambda/zero" in p.stderr


def test_shipped_tuned_profile_is_default_with_the_tuned_gains() -> None:
    """`caps-tuned` (docs/sweep.md, the tune of the target) is `default` but for the four searched
    gains, on the thesis' caps: what was measured is what ships."""
    from services.controller.params import Params

    tuned, default = (Params.load(profile=p, environ={}).values for p in ("caps-tuned", "default"))
    changed = {k for k in default if tuned[k] != default[k]}
    assert changed == {"lambda/zero", "lambda/inf", "lambda/slope", "k/d"}
    assert tuned["v_max"] == default["v_max"] == 0.2 and tuned["w_max"] == default["w_max"] == 0.2
    assert tuned["lambda/zero"] == pytest.approx(2.8799278430905995, abs=0)
