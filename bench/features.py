"""Feature sets x control laws, side by side on the same seeded lockstep scenarios (issue 15):

    python bench/features.py                     # the large case + 10 random scenarios, 3 combos
    python bench/features.py --random 4 --json   # quicker
    python bench/features.py --write-docs        # + docs/validation/features.json, the plots, and
                                                 #   the comparison section of docs/validation.md

Combinations: moments + thesis (profile `default`, today's flights), moments + visp and
points + visp (profile `visp`: the same caps, tolerances and attitude compensation as `default`,
ViSP's law v = -lambda (L cVe eJe)^+ e). Every goal uses the same stop test (the moment error:
1 mm x Z*^2, 3 mrad, mean of 10 frames), so only the features and the law differ.

Figures on ground truth (the sim's `state`): success rate; settling (camera within 1 cm and
0.5 deg of the goal for good); final error; the camera's path length over the straight line from
its start to its goal (1 = straight; the thesis claims moments give straight, decoupled motion);
the closest any tag corner came to the image border (px; the 640x480 image; small = about to
lose the tag).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from flight import random_scenarios  # noqa: E402

from services.common.cli_session import cli_node  # noqa: E402
from services.common.protocol import GoalEvent  # noqa: E402
from services.task_cli.flight import THESIS_SCENARIOS, FlightReport, Scenario, fly  # noqa: E402
from services.task_cli.stack import Stack, StackConfig  # noqa: E402

COMBOS = (("moments+thesis", "default", "moments"), ("moments+visp", "visp", "moments"),
          ("points+visp", "visp", "points"))
DOCS = ROOT / "docs"
FIG = DOCS / "validation"
BEGIN, END = "<!-- features:begin -->", "<!-- features:end -->"
TIMEOUT_S = 60.0


def fly_combo(profile: str, features: str, scenarios: list[Scenario], log, plot_case: str | None = None,
              label: str = "") -> tuple[list[FlightReport], str | None]:
    """Fly every scenario on one stack; record and plot ``plot_case`` (returns its png, docs-relative)."""
    from services.task_cli.plot import plot_recording
    from services.task_cli.record import Recorder, read_recording

    reps: list[FlightReport] = []
    png_rel = None
    cfg = StackConfig(mode="lockstep", profile=profile, log_level="WARNING")
    with Stack(cfg) as stack, cli_node(stack.settings, "bench-features") as node:
        for sc in scenarios:
            goal = sc.goal(timeout_s=TIMEOUT_S, features=features)
            if sc.name == plot_case:
                mcap = FIG / f"features-{label}.mcap"
                png = FIG / f"features-{label}.png"
                with Recorder(node, node.keys, mcap, images="none") as rec:
                    def on_event(ev: GoalEvent, rec: Recorder = rec) -> None:
                        if ev.kind == "accepted" and ev.accepted is not None:
                            rec.write("servo/accepted", ev.accepted)

                    rep = fly(node, sc, goal=goal, on_event=on_event)
                plot_recording(read_recording(mcap), png,
                               title=f"{sc.name} displacement, features {features}, profile {profile}")
                mcap.unlink()
                png_rel = str(png.relative_to(DOCS))
            else:
                rep = fly(node, sc, goal=goal)
            reps.append(rep)
            log(f"  {label:<15} {sc.name:<7} {rep.status:<10} settle {_f(rep.settling_time_s)} s  done "
                f"{rep.duration_s:6.2f} s  at rest {_f(rep.rest_position_error_mm)} mm  path/straight "
                f"{_f(rep.path_ratio, 3)}  border {_f(rep.min_border_margin_px, 0)} px  "
                f"({rep.wall_s:.1f} s wall)")
    return reps, png_rel


def _f(v, nd: int = 2) -> str:
    return "   n/a" if v is None else f"{v:6.{nd}f}"


def _median(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def summarize(reps: list[FlightReport]) -> dict:
    ok = [r for r in reps if r.status == "SUCCEEDED"]
    settle = [r.settling_time_s for r in reps]
    return {
        "n": len(reps),
        "success_rate": len(ok) / len(reps) if reps else 0.0,
        "settled": sum(s is not None for s in settle),
        "settling_median_s": _median(settle),
        "settling_worst_s": max(settle) if reps and all(s is not None for s in settle) else None,
        "final_error_mm_median": _median([r.rest_position_error_mm for r in ok]),  # at rest (REST_S)
        "path_ratio_median": _median([r.path_ratio for r in reps]),
        "path_ratio_worst": max((r.path_ratio for r in reps if r.path_ratio is not None), default=None),
        "border_margin_px_min": min((r.min_border_margin_px for r in reps
                                     if r.min_border_margin_px is not None), default=None),
        "border_margin_px_median": _median([r.min_border_margin_px for r in reps]),
        "failures": [f"{r.scenario}: {r.status} {r.message}" for r in reps if r.status != "SUCCEEDED"],
    }


def run(n_random: int, seed: int, log, plots: bool) -> dict:
    tags = {0: (0.0, 0.0), 18: (1.0, 0.0)}
    try:
        from services.sim.world import load_world

        tags = {t.id: (t.x, t.y) for t in load_world(None).tags}
    except Exception:  # the documented default world
        pass
    scenarios = [THESIS_SCENARIOS["large"]] + [sc for sc, _ in random_scenarios(n_random, seed, tags)]
    out: dict = {"args": {"random": n_random, "seed": seed, "timeout_s": TIMEOUT_S}, "combos": {},
                 "scenarios": [], "plots": {}}
    t0 = time.monotonic()
    for label, profile, features in COMBOS:
        log(f"{label} (profile {profile}, features {features}):")
        reps, png = fly_combo(profile, features, scenarios, log, plot_case="large" if plots else None,
                              label=label)
        out["combos"][label] = {"profile": profile, "features": features, "large": reps[0].summary(),
                                **summarize(reps)}
        out["scenarios"] += [{"combo": label, **r.summary()} for r in reps]
        if png:
            out["plots"][label] = png
    out["wall_s"] = time.monotonic() - t0
    return out


def section(data: dict) -> str:
    """The markdown of the comparison (between the markers in docs/validation.md)."""
    a = data["args"]
    L = [BEGIN, "## Feature sets and control laws, side by side\n",
         f"`python bench/features.py --random {a['random']} --seed {a['seed']} --write-docs` (lockstep, "
         f"{data['wall_s'] / 60:.0f} min wall on a loaded 2-core box; the figures are sim seconds on "
         "ground truth, so the load does not change them). The same "
         f"{a['random'] + 1} scenarios for each: the thesis' large case, then the seeded random set "
         f"(seed {a['seed']}, the generator of the section above). Profile `default` flies the thesis "
         "law, profile `visp` ViSP's v = -lambda (L cVe eJe)^+ e (L from the current features); both "
         "have the same caps (0.2 m/s, 0.2 rad/s), tolerances (the moment error, 1 mm x Z*^2, 3 mrad, "
         "10 frames) and attitude compensation. Path = the camera's ground-truth path from acceptance "
         "to the result over the straight line to its goal (1 = straight). Border = the closest any "
         "tag corner came to the image border (px, 640x480).\n",
         "| features + law | n | success | settled | settling median (s) | settling worst (s) "
         "| final error at rest, median (mm) | path / straight, median | worst | border min (px) "
         "| border median (px) |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    for label, c in data["combos"].items():
        L.append(f"| {label} | {c['n']} | {100 * c['success_rate']:.0f} % | {c['settled']} | "
                 f"{_f(c['settling_median_s']).strip()} | {_f(c['settling_worst_s']).strip()} | "
                 f"{_f(c['final_error_mm_median']).strip()} | {_f(c['path_ratio_median'], 3).strip()} | "
                 f"{_f(c['path_ratio_worst'], 3).strip()} | {_f(c['border_margin_px_min'], 0).strip()} | "
                 f"{_f(c['border_margin_px_median'], 0).strip()} |")
    L.append("\nThe large case alone:\n")
    L.append("| features + law | result | settling (s) | SUCCEEDED after (s) | final error at rest (mm) "
             "| path / straight | border min (px) | max tilt (deg) |")
    L.append("|---|---|---|---|---|---|---|---|")
    for label, c in data["combos"].items():
        s = c["large"]
        L.append(f"| {label} | {s['status']} | {_f(s['settling_time_s']).strip()} | {s['duration_s']:.2f} | "
                 f"{_f(s.get('rest_position_error_mm')).strip()} | {_f(s['path_ratio'], 3).strip()} | "
                 f"{_f(s['min_border_margin_px'], 0).strip()} | {s['max_tilt_deg']:.1f} |")
    for label, c in data["combos"].items():
        if c["failures"]:
            L.append(f"\nFailures ({label}): " + "; ".join(c["failures"]))
    if data.get("notes"):
        L.append("\n" + data["notes"].strip())
    for label, png in data.get("plots", {}).items():
        L.append(f"\n### large displacement, {label}\n")
        L.append(f"![large {label}]({png})")
    L.append(END)
    return "\n".join(L) + "\n"


def write_docs(data: dict) -> Path:
    """features.json, and the section in docs/validation.md (replaced between its markers, else
    appended before the raw figures): the rest of the page is left as it is."""
    (FIG / "features.json").write_text(json.dumps(data, indent=1))
    page = DOCS / "validation.md"
    text = page.read_text()
    sec = section(data)
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        text = head + sec + rest.split(END, 1)[1].lstrip("\n")
    elif "\n## Raw figures" in text:
        head, tail = text.split("\n## Raw figures", 1)
        text = head.rstrip("\n") + "\n\n" + sec + "\n## Raw figures" + tail
    else:
        text = text.rstrip("\n") + "\n\n" + sec
    page.write_text(text)
    return page


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--random", type=int, default=10, help="random scenarios besides the large case")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print one JSON object at the end")
    ap.add_argument("--write-docs", action="store_true",
                    help="write docs/validation/features.json, the plots and the section of "
                         "docs/validation.md")
    ap.add_argument("--notes", default="", help="a paragraph appended to the docs section")
    ap.add_argument("--section-only", action="store_true",
                    help="rewrite the docs section from docs/validation/features.json, flying nothing")
    args = ap.parse_args()
    log = (lambda *a, **k: print(*a, **k, file=sys.stderr)) if args.json else print
    if args.section_only:
        data = json.loads((FIG / "features.json").read_text())
        if args.notes:
            data["notes"] = args.notes
        print(f"wrote {write_docs(data).relative_to(ROOT)}")
        return
    data = run(args.random, args.seed, log, plots=args.write_docs)
    if args.notes:
        data["notes"] = args.notes
    if args.write_docs:
        log(f"wrote {write_docs(data).relative_to(ROOT)}")
    if args.json:
        print(json.dumps(data))
        return
    print("\nsummary (sim seconds, ground truth):")
    for label, c in data["combos"].items():
        print(f"  {label:<15} success {100 * c['success_rate']:.0f} % of {c['n']}, settling median "
              f"{_f(c['settling_median_s'])} s, final error at rest median "
              f"{_f(c['final_error_mm_median'])} mm, "
              f"path/straight median {_f(c['path_ratio_median'], 3)}, "
              f"border min {_f(c['border_margin_px_min'], 0)} px")
    print(f"  ({data['wall_s']:.0f} s wall)")


if __name__ == "__main__":
    main()
