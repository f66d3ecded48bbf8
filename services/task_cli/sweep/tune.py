"""``ibvs tune``: Optuna (TPE, ask/tell) over the controller's parameters, trials on the Ray workers.

A trial is the spec's scenario set flown with the base profile plus the trial's parameters. Its
objective (minimised), in sim seconds, with S the ``tune.objective`` statistic (median, mean or
max) of the flights' settling times:

    S                                          when every flight is good (SUCCEEDED and at rest
                                               within ``final_error_limit_mm`` of the goal),
    PENALTY_S + PENALTY_PER_BAD_S * (bad flights) + S   otherwise (any infeasible trial ranks
                                               below every feasible one: fewer bad flights
                                               first, then the faster).

The first trial is the base profile itself, then the spec's ``tune.enqueue`` candidates, then TPE.

Up to one trial per worker is open at a time; its flights interleave with the others' on the pool.
The best trial becomes a profile YAML (the base profile's values + the trial's), which is flown,
with the ``compare`` profiles, on a held-back scenario set that the search never saw.
"""

from __future__ import annotations

import datetime
import logging
import statistics
from pathlib import Path
from typing import Any

import yaml

from services.task_cli.flight import THESIS_SCENARIOS
from services.task_cli.sweep.spec import ExplicitScenario, Flight, SweepSpec, TuneSpec, expand

log = logging.getLogger("ibvs.tune")

PENALTY_S = 1000.0
PENALTY_PER_BAD_S = 100.0


STATS = {"median": statistics.median, "mean": statistics.fmean, "max": max}


def objective(
    records: list[dict[str, Any]], limit_mm: float, stat: str = "median"
) -> tuple[float, dict[str, Any]]:
    """(value to minimise, its figures) of one trial's flights (see the module doc); ``stat``: the
    settling statistic (``tune.objective``)."""
    from services.task_cli.sweep.report import good

    bad = [r["id"] for r in records if not good(r, limit_mm)]
    settle = [
        r["ground_truth"]["settling_time_s"]
        for r in records
        if r.get("ground_truth") and r["ground_truth"].get("settling_time_s") is not None
    ]
    figure = STATS[stat](settle) if settle else None
    if not bad and figure is not None:
        value = figure
    else:  # a flight that never settled counts its goal timeout
        worst = max((r["flight"]["timeout_s"] for r in records), default=0.0)
        value = PENALTY_S + PENALTY_PER_BAD_S * len(bad) + (figure if figure is not None else worst)
    return float(value), {f"{stat}_settling_s": figure, "bad": bad, "n": len(records),
                          "settling_s": {r["id"].split("-", 1)[-1]: (r.get("ground_truth") or {}).get(
                              "settling_time_s") for r in records}}


def search_space(tune: TuneSpec, descriptors: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Each tuned key -> {"kind", "low", "high"} or {"kind": "choice", "choices"}: the spec's range
    within the running controller's descriptor (a key the controller does not have is an error)."""
    space: dict[str, dict[str, Any]] = {}
    for key, rng in tune.params.items():
        d = descriptors.get(key)
        if d is None:
            raise ValueError(f"tune.params: the controller has no parameter {key!r}")
        if isinstance(rng, list):
            space[key] = {"kind": "choice", "choices": rng}
            continue
        if d["type"] == "bool":
            space[key] = {"kind": "choice", "choices": [False, True]}
            continue
        if d["type"] == "str":
            space[key] = {"kind": "choice", "choices": list(d["choices"])}
            continue
        if d["type"] not in ("float", "int"):
            raise ValueError(f"tune.params.{key}: a {d['type']} parameter cannot be searched")
        lo_d, hi_d = d.get("min"), d.get("max")
        lo, hi = rng.get("min", lo_d), rng.get("max", hi_d)
        if lo is None or hi is None:
            raise ValueError(f"tune.params.{key}: give min and max (the descriptor has no range)")
        lo = max(lo, lo_d) if lo_d is not None else lo
        hi = min(hi, hi_d) if hi_d is not None else hi
        if d.get("min_open") and lo_d is not None and lo <= lo_d:
            lo = lo_d + 1e-6 * max(1.0, abs(hi - lo_d))  # open lower bound: just above it
        if not lo < hi:
            raise ValueError(f"tune.params.{key}: empty range [{lo}, {hi}] (descriptor [{lo_d}, {hi_d}])")
        space[key] = {"kind": d["type"], "low": lo, "high": hi}
    return space


def suggest(trial: Any, space: dict[str, dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, s in space.items():
        if s["kind"] == "choice":
            out[k] = trial.suggest_categorical(k, s["choices"])
        elif s["kind"] == "int":
            out[k] = trial.suggest_int(k, int(s["low"]), int(s["high"]))
        else:
            out[k] = trial.suggest_float(k, float(s["low"]), float(s["high"]))
    return out


def trial_flights(base: list[Flight], number: int, params: dict[str, Any]) -> list[Flight]:
    return [f.model_copy(update={"id": f"t{number}-{f.id}", "params": {**f.params, **params}}) for f in base]


def holdout_spec(spec: SweepSpec) -> SweepSpec:
    """The held-back set: the thesis cases named, then random scenarios from the spec's ranges with
    seeds of their own. Written next to the results so each flight is re-flyable from its seed."""
    assert spec.tune is not None
    h = spec.tune.holdout
    cases = []
    for name in h.thesis_cases:
        sc = THESIS_SCENARIOS.get(name)
        if sc is None:
            raise ValueError(
                f"tune.holdout.thesis_cases: no case {name!r} (known: {sorted(THESIS_SCENARIOS)})"
            )
        cases.append(ExplicitScenario.of(sc))
    return spec.model_copy(
        update={
            "name": f"{spec.name}-holdout",
            "scenarios": cases,
            "vary": type(spec.vary)(),
            "params": {},
            "random": spec.random.model_copy(
                update={"count": h.count, "first_seed": max(h.first_seed, len(cases))}
            ),
            "tune": None,
        }
    )


def profile_yaml(base_profile: str, best: dict[str, Any], note: str) -> str:
    from services.controller.params import load_file, profile_path

    values = {**load_file(profile_path(base_profile)), **best}
    head = "".join(f"# {line}\n" for line in note.splitlines())
    return head + yaml.safe_dump(values, sort_keys=False)


def run_tune(
    spec: SweepSpec,
    spec_path: Path,
    out_dir: Path,
    *,
    workers: int | None = None,
    address: str | None = None,
    log_dir: Path | None = None,
    progress: bool = True,
    console: Any = None,
    pool: Any = None,
) -> dict[str, Any]:
    """Search, write ``out_dir/tuned.yaml``, fly the held-back set; returns the report (also
    written to ``out_dir/tune.json``). ``pool``: a running Pool to use (left open)."""
    import json
    import time

    import optuna

    from services.controller.params import Params
    from services.task_cli.sweep import report
    from services.task_cli.sweep.pool import Pool, init_ray
    from services.task_cli.sweep.run import JSONL, run_flights

    assert spec.tune is not None
    tune = spec.tune
    t0 = time.monotonic()
    out_dir.mkdir(parents=True, exist_ok=True)
    base = [f.model_copy(update={"profile": tune.base_profile}) for f in expand(spec)]
    if not base:
        raise ValueError("tune: the spec has no scenarios to tune on")
    own = pool is None
    if pool is None:
        pool = Pool(init_ray(workers, address), str(log_dir) if log_dir else None)
    n = len(pool.slots)
    limit = spec.final_error_limit_mm
    trials_log: list[dict[str, Any]] = []
    try:
        described = pool.describe(base[0])
        space = search_space(tune, described["descriptors"])
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=tune.seed))
        study.enqueue_trial(
            {k: described["params"][k] for k in space if _within(described["params"][k], space[k])}
        )  # the base profile first
        for extra in tune.enqueue:  # then the spec's candidates (a key outside the space: an error)
            unknown = set(extra) - set(space)
            if unknown:
                raise ValueError(f"tune.enqueue: {sorted(unknown)} not in tune.params")
            study.enqueue_trial(extra)
        open_trials: dict[int, tuple[Any, dict[str, Any], list[dict[str, Any]], int]] = {}
        asked = 0

        def ask() -> None:
            nonlocal asked
            trial = study.ask()
            params = suggest(trial, space)
            fl = trial_flights(base, trial.number, params)
            open_trials[trial.number] = (trial, params, [], len(fl))
            for f in fl:
                pool.submit(f)
            asked += 1

        while asked < min(n, tune.trials):
            ask()
        bar = _bar(tune.trials, console) if progress else None
        with (out_dir / "trials.jsonl").open("w") as fh:
            for rec in pool.results():
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                number = int(rec["id"].split("-", 1)[0][1:])
                trial, params, recs, total = open_trials[number]
                recs.append(rec)
                if len(recs) < total:
                    continue
                value, figures = objective(recs, limit, tune.objective)
                study.tell(trial, value)
                del open_trials[number]
                trials_log.append({"trial": number, "value": value, "params": params, **figures})
                if bar is not None:
                    bar.update(
                        bar.task_ids[0],
                        advance=1,
                        status=f"trial {number}: {value:.2f}; best {study.best_value:.2f}",
                    )
                if asked < tune.trials:
                    ask()
        if bar is not None:
            bar.stop()
        best = study.best_trial
        best_params = dict(best.params)
        note = (
            f"ibvs tune {spec_path.name} ({datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC): "
            f"trial {best.number} of {len(study.trials)}\n"
            f"objective {best.value:.3f} ({tune.objective} settling s over {len(base)} flights if all good, "
            f"else {PENALTY_S:g} + {PENALTY_PER_BAD_S:g} per bad flight + the median)\n"
            f"base profile {tune.base_profile}; tuned: {', '.join(sorted(best_params))}"
        )
        tuned = out_dir / "tuned.yaml"
        tuned.write_text(profile_yaml(tune.base_profile, best_params, note))
        Params.load(tuned)  # what `ibvs up --profile FILE` does: fails here if it would there
        hold = holdout_spec(spec)
        hold_path = out_dir / "holdout.yaml"
        hold_path.write_text(yaml.safe_dump(hold.model_dump(mode="json", exclude_none=True), sort_keys=False))
        profiles = [*tune.holdout.compare, str(tuned.resolve())]
        hold_flights = [f for prof in profiles for f in expand(hold.model_copy(update={"profiles": [prof]}))]
        hold_flights = [f.model_copy(update={"id": f"{_label(f.profile, tuned)}-{f.id}"})
                        for f in hold_flights]
        hold_dir = out_dir / "holdout"
        if (hold_dir / JSONL).exists():
            (hold_dir / JSONL).unlink()
        outcome = run_flights(hold_flights, hold_dir, progress=progress, pool=pool)
    except KeyboardInterrupt:  # Ctrl-C during the search: every trial so far is in trials.jsonl
        own = False
        pool.close(graceful=False)
        raise
    finally:
        if own:
            pool.close()
    compare = {}
    for prof in profiles:
        label = _label(prof, tuned)
        mine = [r for r in outcome.records if r["id"].startswith(f"{label}-")]
        s = report.summarize(mine, limit, str(hold_path), worst=3)
        cases = {
            r["flight"]["scenario"]: (r.get("ground_truth") or {}).get("settling_time_s")
            for r in mine
            if r["seed"] < len(hold.scenarios)
        }
        compare[label] = {"profile": prof, "summary": s, "thesis_cases_settling_s": cases}
    out = {
        "spec": str(spec_path),
        "trials": trials_log,
        "best": {"trial": best.number, "value": best.value, "params": best_params},
        "profile": str(tuned),
        "space": space,
        "holdout": str(hold_path),
        "compare": compare,
        "interrupted": outcome.interrupted,
        "wall_s": time.monotonic() - t0,
    }
    (out_dir / "tune.json").write_text(json.dumps(out, indent=1))
    return out


def _within(v: Any, s: dict[str, Any]) -> bool:
    if s["kind"] == "choice":
        return v in s["choices"]
    return isinstance(v, int | float) and s["low"] <= v <= s["high"]


def _label(profile: str, tuned: Path) -> str:
    return "tuned" if profile == str(tuned.resolve()) else Path(profile).stem


def _bar(total: int, console: Any) -> Any:
    from services.task_cli.sweep.run import progress_bar

    bar = progress_bar(console)
    bar.add_task("trials", total=total, status="")
    bar.start()
    return bar
