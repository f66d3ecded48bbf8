"""A sweep's figures from its JSON lines: summary (success, settling and final-error percentiles,
worst cases with their seeds), a rich table, and plots (histograms, settling vs start distance).

Pure functions of the records (no bus, no Ray): ``ibvs sweep --report-only`` redraws them.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

PERCENTILES = (50, 90, 99)


def _gt(rec: dict[str, Any], key: str) -> float | None:
    gt = rec.get("ground_truth") or {}
    v = gt.get(key)
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def good(rec: dict[str, Any], limit_mm: float) -> bool:
    """SUCCEEDED, and within ``limit_mm`` of the goal where it came to rest (ground truth)."""
    rest = _gt(rec, "rest_position_error_mm")
    return rec.get("status") == "SUCCEEDED" and rest is not None and rest <= limit_mm


def _pcts(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {f"p{p}": None for p in PERCENTILES} | {"max": None}
    a = np.asarray(values, dtype=float)
    return {f"p{p}": float(np.percentile(a, p)) for p in PERCENTILES} | {"max": float(a.max())}


def refly_command(rec: dict[str, Any], spec_path: str | None) -> str:
    spec = f" --spec {spec_path}" if spec_path else ""
    return f"ibvs demo{spec} --scenario-seed {rec['seed']} --variant {rec['variant']} --plot worst.png"


def badness(rec: dict[str, Any], limit_mm: float) -> tuple[int, float, float]:
    """Sort key, worst first: not good, then never settled, then the longest settling / largest
    rest error."""
    settle = _gt(rec, "settling_time_s")
    rest = _gt(rec, "rest_position_error_mm")
    return (
        0 if good(rec, limit_mm) else 1,
        math.inf if settle is None else settle,
        math.inf if rest is None else rest,
    )


def summarize(
    records: list[dict[str, Any]], limit_mm: float = 2.0, spec_path: str | None = None, worst: int = 5
) -> dict[str, Any]:
    n = len(records)
    ok = [r for r in records if r.get("status") == "SUCCEEDED"]
    settle = [v for r in records if (v := _gt(r, "settling_time_s")) is not None]
    statuses: dict[str, int] = {}
    for r in records:
        statuses[r.get("status", "?")] = statuses.get(r.get("status", "?"), 0) + 1
    ranked = sorted(records, key=lambda r: badness(r, limit_mm), reverse=True)
    return {
        "n": n,
        "statuses": statuses,
        "success_rate": len(ok) / n if n else 0.0,
        "good_rate": sum(good(r, limit_mm) for r in records) / n if n else 0.0,
        "final_error_limit_mm": limit_mm,
        "settled": len(settle),
        "settling_s": _pcts(settle),
        "rest_error_mm": _pcts([v for r in ok if (v := _gt(r, "rest_position_error_mm")) is not None]),
        "error_at_result_mm": _pcts([v for r in ok if (v := _gt(r, "final_position_error_mm")) is not None]),
        "duration_s": _pcts([float(r["result"]["duration_s"]) for r in ok if r.get("result")]),
        "retried": sum(1 for r in records if r.get("faults")),
        "faults": [{"id": r["id"], **f} for r in records for f in r.get("faults", [])],
        "worst": [
            {
                "id": r["id"],
                "seed": r["seed"],
                "variant": r["variant"],
                "status": r["status"],
                "message": r.get("message", ""),
                "settling_time_s": _gt(r, "settling_time_s"),
                "rest_position_error_mm": _gt(r, "rest_position_error_mm"),
                "refly": refly_command(r, spec_path),
            }
            for r in ranked[:worst]
        ],
    }


def by_variant(records: list[dict[str, Any]], limit_mm: float) -> list[dict[str, Any]]:
    """One summary per variant (profile x parameters)."""
    out = []
    for v in sorted({r["variant"] for r in records}):
        mine = [r for r in records if r["variant"] == v]
        fl = mine[0]["flight"]
        s = summarize(mine, limit_mm, worst=1)
        out.append({"variant": v, "profile": fl["profile"], "params": fl["params"], **s})
    return out


def _f(v: float | None, fmt: str = ".2f") -> str:
    return "n/a" if v is None else f"{v:{fmt}}"


def print_summary(
    s: dict[str, Any], variants: list[dict[str, Any]] | None = None, console: Any = None
) -> None:
    from rich.console import Console
    from rich.table import Table

    con = console or Console()
    t = Table(title=f"sweep: {s['n']} flights (sim s, ground truth)")
    t.add_column("figure")
    for p in (*(f"p{p}" for p in PERCENTILES), "max"):
        t.add_column(p, justify="right")
    for name, key in (
        ("settling (1 cm, 0.5 deg), s", "settling_s"),
        ("error at rest, mm", "rest_error_mm"),
        ("error at the result, mm", "error_at_result_mm"),
        ("goal duration, s", "duration_s"),
    ):
        t.add_row(name, *(_f(s[key][k]) for k in (*(f"p{p}" for p in PERCENTILES), "max")))
    con.print(t)
    con.print(
        f"success {100 * s['success_rate']:.1f} % ({s['statuses']}); SUCCEEDED and at rest within "
        f"{s['final_error_limit_mm']:g} mm: {100 * s['good_rate']:.1f} %; "
        f"settled {s['settled']} of {s['n']}; retried after a fault: {s['retried']}"
    )
    if variants and len(variants) > 1:
        vt = Table(title="per variant")
        for c in ("variant", "profile", "params", "success", "good", "settling p50", "p90", "rest p90 mm"):
            vt.add_column(c)
        for v in variants:
            vt.add_row(
                str(v["variant"]),
                v["profile"],
                ", ".join(
                    f"{k}={x:g}" if isinstance(x, float) else f"{k}={x}" for k, x in v["params"].items()
                ),
                f"{100 * v['success_rate']:.0f} %",
                f"{100 * v['good_rate']:.0f} %",
                _f(v["settling_s"]["p50"]),
                _f(v["settling_s"]["p90"]),
                _f(v["rest_error_mm"]["p90"]),
            )
        con.print(vt)
    wt = Table(title="worst flights (re-fly one with its command)")
    for c in ("id", "status", "settling s", "rest mm", "re-fly"):
        wt.add_column(c)
    for w in s["worst"]:
        wt.add_row(
            w["id"], w["status"], _f(w["settling_time_s"]), _f(w["rest_position_error_mm"]), w["refly"]
        )
    con.print(wt)
    for f in s["faults"]:
        con.print(
            f"fault: flight {f['id']} attempt {f['attempt']} on worker {f['worker']} "
            f"(pid {f['worker_pid']}): {f['error']}"
        )


def plot_sweep(records: list[dict[str, Any]], out_dir: Path, limit_mm: float = 2.0) -> list[Path]:
    """Histograms of settling time and rest error, and settling against start distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    settle = [v for r in records if (v := _gt(r, "settling_time_s")) is not None]
    rest = [
        v
        for r in records
        if r.get("status") == "SUCCEEDED" and (v := _gt(r, "rest_position_error_mm")) is not None
    ]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    a.hist(settle, bins=max(5, min(40, len(settle) // 2 or 1)), color="tab:blue")
    a.set_xlabel("settling time (1 cm, 0.5 deg), sim s")
    a.set_ylabel("flights")
    a.set_title(f"settled {len(settle)} of {len(records)}")
    b.hist(rest, bins=max(5, min(40, len(rest) // 2 or 1)), color="tab:green")
    b.axvline(limit_mm, color="tab:red", ls="--", label=f"{limit_mm:g} mm")
    b.set_xlabel("position error at rest (ground truth), mm")
    b.set_title(f"SUCCEEDED: {len(rest)}")
    b.legend()
    p = out_dir / "histograms.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)
    fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    for label, color, pick in (("good", "tab:blue", True), ("not good", "tab:red", False)):
        xs = [_gt(r, "straight_line_m") for r in records if good(r, limit_mm) is pick]
        ys = [_gt(r, "settling_time_s") for r in records if good(r, limit_mm) is pick]
        pts = [(x, y) for x, y in zip(xs, ys, strict=True) if x is not None and y is not None]
        if pts:
            ax.scatter(*zip(*pts, strict=True), s=14, color=color, label=label)
    ax.set_xlabel("camera distance to its goal at the start, m")
    ax.set_ylabel("settling time, sim s")
    ax.legend()
    p = out_dir / "settling_vs_distance.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)
    return written
