"""``ibvs sweep SPEC.yaml`` and ``ibvs tune SPEC.yaml``: many lockstep flights on Ray (docs/sweep.md)."""

from __future__ import annotations

import contextlib
import json
import logging
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click

from services.common.cli_errors import CliError
from services.common.logs import setup_logging

log = logging.getLogger("ibvs.sweep")

EXIT_INTERRUPTED = 130


def _common(out_help: str) -> Any:
    """SPEC.yaml, --out and the Ray options, shared by ``ibvs sweep`` and ``ibvs tune``."""

    def deco(f: Any) -> Any:
        f = click.option("--log-level", default="WARNING", show_default=True)(f)
        f = click.option(
            "--log-dir",
            type=click.Path(file_okay=False, path_type=Path),
            default=None,
            help="Keep every worker stack's service logs here.",
        )(f)
        f = click.option(
            "--address",
            default=None,
            help="Join this Ray cluster (e.g. ray://head:10001) instead of a local Ray on 127.0.0.1.",
        )(f)
        f = click.option(
            "--workers",
            type=click.IntRange(1, 4096),
            default=None,
            help="Parallel workers, one stack each [default: the CPUs Ray has].",
        )(f)
        f = click.option(
            "--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None, help=out_help
        )(f)
        return click.argument(
            "spec_path", metavar="SPEC.yaml", type=click.Path(exists=True, dir_okay=False, path_type=Path)
        )(f)

    return deco


def _load(spec_path: Path) -> Any:
    """The spec, or a usage error (exit 2) saying what is wrong in it."""
    from services.task_cli.sweep.spec import SpecError, load_spec

    try:
        return load_spec(spec_path)
    except SpecError as exc:
        raise click.BadParameter(str(exc), param_hint="SPEC.yaml") from None


@contextlib.contextmanager
def _ray_session(what: str) -> Iterator[None]:
    """Ray goes down at the end, whatever happens; a Ray or spec problem is exit 1 with its reason."""
    from services.task_cli.sweep.pool import RayUnavailable, shutdown
    from services.task_cli.sweep.run import SweepError

    try:
        yield
    except (ValueError, SweepError, RayUnavailable) as exc:
        raise CliError(f"{what}{exc}", 1) from None
    finally:
        shutdown()


def refly_worst(spec_path: Path, rec: dict[str, Any], out_dir: Path) -> dict[str, Any]:
    """Re-fly the worst flight from its seed with ``ibvs demo`` (recorded), for its Figure 6.1."""
    from services.task_cli.stack import ibvs_argv

    png = out_dir / "worst.png"
    cmd = ibvs_argv(
        "demo",
        "--spec",
        str(spec_path),
        "--scenario-seed",
        str(rec["seed"]),
        "--variant",
        str(rec["variant"]),
        "--plot",
        str(png),
        "--json",
    )
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    try:
        demo = json.loads(p.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        return {"id": rec["id"], "ok": False, "error": (p.stderr or p.stdout).strip()[-500:]}
    return {
        "id": rec["id"],
        "ok": png.exists(),
        "plot": str(png),
        "status": demo.get("status"),
        "settling_time_s": demo.get("settling_time_s"),
        "final_position_error_mm": demo.get("final_position_error_mm"),
        "sweep_settling_time_s": (rec.get("ground_truth") or {}).get("settling_time_s"),
        "sweep_final_position_error_mm": (rec.get("ground_truth") or {}).get("final_position_error_mm"),
    }


def write_report(
    spec_path: Path,
    out_dir: Path,
    records: list[dict[str, Any]],
    limit_mm: float,
    *,
    plots: bool,
    worst_plot: bool,
    extra: dict[str, Any],
) -> dict[str, Any]:
    from services.task_cli.sweep import report

    summary = report.summarize(records, limit_mm, str(spec_path))
    variants = report.by_variant(records, limit_mm)
    report.print_summary(summary, variants, _console())
    out: dict[str, Any] = {**extra, "summary": summary, "variants": variants}
    if plots and records:
        out["plots"] = [str(p) for p in report.plot_sweep(records, out_dir, limit_mm)]
        if worst_plot:
            ranked = sorted(records, key=lambda r: report.badness(r, limit_mm), reverse=True)
            flown = [r for r in ranked if r.get("ground_truth")]
            if flown:
                out["worst_refly"] = w = refly_worst(spec_path, flown[0], out_dir)
                if w.get("ok"):
                    _console().print(
                        f"worst flight {w['id']} re-flown from its seed: {w['status']}, settling "
                        f"{w['settling_time_s']} s (in the sweep {w['sweep_settling_time_s']} s); "
                        f"Figure 6.1: {w['plot']}"
                    )
                else:
                    _console().print(f"worst flight {w['id']}: re-fly failed: {w.get('error')}")
    (out_dir / "summary.json").write_text(json.dumps(out, indent=1))
    return out


def _console() -> Any:
    from rich.console import Console

    return Console(stderr=True)


@click.command("sweep")
@_common("Results folder: flights.jsonl, summary.json, plots [default: ./sweep-<name>].")
@click.option("--resume", is_flag=True, help="Continue the sweep in --out: skip the flights already in it.")
@click.option("--no-plots", is_flag=True, help="Write no plots (and do not re-fly the worst flight).")
@click.option("--no-worst", is_flag=True, help="Do not re-fly the worst flight for its Figure 6.1.")
@click.option("--report-only", is_flag=True, help="Fly nothing: redo the summary and plots of --out.")
def sweep_command(
    spec_path: Path,
    out_dir: Path | None,
    resume: bool,
    no_plots: bool,
    no_worst: bool,
    report_only: bool,
    workers: int | None,
    address: str | None,
    log_dir: Path | None,
    log_level: str,
) -> None:
    """Fly every flight of SPEC.yaml (scenarios x variants) on Ray workers, one isolated lockstep
    stack each; one JSON line per flight, a summary table, plots; exit 130 when interrupted
    (the finished flights are kept: --resume goes on)."""
    from services.task_cli.sweep.run import JSONL, read_jsonl, run_flights
    from services.task_cli.sweep.spec import SpecError, expand

    setup_logging(log_level, "sweep")
    spec = _load(spec_path)
    try:
        flights = expand(spec)
    except SpecError as exc:
        raise click.BadParameter(str(exc), param_hint="SPEC.yaml") from None
    out_dir = out_dir or Path(f"sweep-{spec.name}")
    if report_only:
        records = read_jsonl(out_dir / JSONL)
        if not records:
            raise CliError(f"{out_dir / JSONL}: no flights to report", 1)
        write_report(
            spec_path,
            out_dir,
            records,
            spec.final_error_limit_mm,
            plots=not no_plots,
            worst_plot=not no_worst,
            extra={"spec": str(spec_path)},
        )
        return
    _console().print(f"sweep {spec.name}: {len(flights)} flights -> {out_dir / JSONL}")
    with _ray_session(""):
        outcome = run_flights(
            flights, out_dir, workers=workers, address=address, resume=resume, log_dir=log_dir
        )
    extra = {
        "spec": str(spec_path),
        "flown": outcome.flown,
        "skipped": outcome.skipped,
        "interrupted": outcome.interrupted,
        "workers": outcome.workers,
        "replaced_workers": outcome.replaced_workers,
        "wall_s": outcome.wall_s,
    }
    _console().print(
        f"flew {outcome.flown} flights on {outcome.workers} workers in {outcome.wall_s:.1f} s "
        f"(skipped {outcome.skipped} already done; workers replaced: {outcome.replaced_workers})"
    )
    write_report(
        spec_path,
        out_dir,
        outcome.records,
        spec.final_error_limit_mm,
        plots=not no_plots and not outcome.interrupted,
        worst_plot=not no_worst,
        extra=extra,
    )
    if outcome.interrupted:
        _console().print(
            f"interrupted: {len(outcome.records)} of {len(flights)} flights in {out_dir / JSONL}; "
            f"`ibvs sweep {spec_path} --out {out_dir} --resume` goes on"
        )
        sys.exit(EXIT_INTERRUPTED)


@click.command("tune")
@_common("Results folder: tuned.yaml, tune.json, trials.jsonl, holdout/ [default: ./tune-<name>].")
@click.option(
    "--trials", type=click.IntRange(1, 100_000), default=None, help="Override the spec's tune.trials."
)
def tune_command(
    spec_path: Path,
    out_dir: Path | None,
    trials: int | None,
    workers: int | None,
    address: str | None,
    log_dir: Path | None,
    log_level: str,
) -> None:
    """Search the controller parameters of SPEC.yaml's `tune:` section (Optuna, trials in parallel on
    Ray workers) to minimise the median settling time subject to every flight SUCCEEDED and at rest
    within final_error_limit_mm; write the best as a profile YAML (`ibvs up --profile FILE`) and
    compare it with the `compare` profiles on a held-back scenario set."""
    from services.task_cli.sweep.tune import run_tune

    setup_logging(log_level, "tune")
    spec = _load(spec_path)
    if spec.tune is None:
        raise click.BadParameter("the spec has no `tune:` section (docs/sweep.md)", param_hint="SPEC.yaml")
    if trials is not None:
        spec.tune.trials = trials
    out_dir = out_dir or Path(f"tune-{spec.name}")
    con = _console()
    try:
        with _ray_session("tune: "):
            out = run_tune(
                spec, spec_path, out_dir, workers=workers, address=address, log_dir=log_dir, console=con
            )
    except KeyboardInterrupt:
        con.print(f"interrupted: every finished trial's flights are in {out_dir / 'trials.jsonl'}")
        sys.exit(EXIT_INTERRUPTED)
    print_tune(out, con)
    if out["interrupted"]:
        sys.exit(EXIT_INTERRUPTED)


def print_tune(out: dict[str, Any], con: Any) -> None:
    from rich.table import Table

    b = out["best"]
    con.print(
        f"best trial {b['trial']}: objective {b['value']:.3f}; "
        + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in b["params"].items())
    )
    con.print(f"profile: {out['profile']}  (ibvs up --profile {out['profile']})")
    t = Table(title=f"held-back set ({out['holdout']}), sim s, ground truth")
    for c in (
        "profile",
        "n",
        "success",
        "good",
        "settling p50",
        "p90",
        "max",
        "rest err p90 mm",
        "thesis cases",
    ):
        t.add_column(c)
    for label, c in out["compare"].items():
        s = c["summary"]
        t.add_row(
            label,
            str(s["n"]),
            f"{100 * s['success_rate']:.0f} %",
            f"{100 * s['good_rate']:.0f} %",
            *(
                f"{v:.2f}" if v is not None else "n/a"
                for v in (
                    s["settling_s"]["p50"],
                    s["settling_s"]["p90"],
                    s["settling_s"]["max"],
                    s["rest_error_mm"]["p90"],
                )
            ),
            ", ".join(
                f"{k} {v:.2f} s" if v is not None else f"{k} n/a"
                for k, v in c["thesis_cases_settling_s"].items()
            ),
        )
    con.print(t)
