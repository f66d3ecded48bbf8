"""Flights in lockstep: the thesis' cases and a seeded random set, `default` vs `thesis` profiles.

    python bench/flight.py                 # large + small + 50 random, both profiles, table
    python bench/flight.py --random 10 --json
    python bench/flight.py --only large --extras   # + noise/gusts, + v_max 1.0 with/without compensation
    python bench/flight.py --depth-sweep --compare-supersample 2   # accuracy at 0.5-2.5 m, camera models
    python bench/flight.py --depth-sweep --yawed   # goals with a yaw and a lateral offset (issue 24)
    python bench/flight.py --only thesis-cases --profiles default --set success/coast_s=0  # old stop test
    python bench/flight.py --hold-compare          # the large case in wind, without / with Goal.hold
    python bench/flight.py --speed-compare         # lockstep speed before/after issue 24 (same run)
    python bench/flight.py --distortion-compare --random 10   # pinhole | lens | lens ignored
    python bench/flight.py --camera-compare --random 10       # tags drawn | GL's tag windows

Every figure is in simulation seconds (lockstep), measured on ground truth (the sim's `state`):
settling = from goal acceptance until the camera stays within 1 cm and 0.5 deg of the goal;
"at rest" = the ground-truth error REST_S (2 s) after the result, where the robot stays; "at the
result" = at the instant of success.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from schemas import ParamsRequest, ParamsResponse  # noqa: E402
from services.common.cli_session import cli_node  # noqa: E402
from services.common.protocol import ActionClient  # noqa: E402
from services.task_cli.flight import (  # noqa: E402
    REST_S,
    THESIS_SCENARIOS,
    FlightReport,
    Scenario,
    fly,
    rest_error,
)
from services.task_cli.stack import Stack, StackConfig  # noqa: E402
from services.task_cli.sweep.cpu import cpu_s, machine_cpu_s  # noqa: E402
from services.task_cli.sweep.spec import tag_in_view  # noqa: E402  (the default camera's view, shared with ibvs sweep)

# "Wind gusts on" for the disturbed random set: a 0.3 m/s mean wind along x plus Ornstein-Uhlenbeck
# gusts of sigma 0.2 m/s per axis (correlation 2 s), with camera noise sigma 0.1 (the thesis' value).
# Why sigma 0.2: as strong as the thesis' 0.2 m/s speed cap, the visual loop's authority; the sim's
# velocity loop (P + disturbance observer, services/sim/control.py) then holds the camera within a
# few mm. With sigma 0.5 m/s (gust peaks over 1 m/s, 5x the cap) a 1 mm goal cannot hold: the large
# case timed out (60 s) at 12.7 mm; such weather needs a looser goal tolerance_translation.
# At sigma 0.2 the camera wanders by a few mm (gust + noise). With the detector's earlier corner
# estimator 2 of 12 goals timed out at the default 1 mm tolerance (5.6 and 6.1 mm); since its edges
# are fitted at the half-level crossing (unbiased under blur, two-step fit on noisy frames) the
# set holds at the default tolerance, so the disturbed goals carry no tolerance of their own
# (--disturbed-tolerance M gives one).
DISTURBED_SIM_ARGS = ("--noise", "0.1", "--wind", "0.3,0.0", "--gust", "0.2")
DISTURBED_TOLERANCE_M = 0.0  # 0: the controller's default goal tolerance

def random_scenarios(n: int, seed: int, tags: dict[int, tuple[float, float]]) -> list[tuple[Scenario, bool]]:
    """(scenario, second tag in view at start) for the validation issue's random set."""
    rng = random.Random(seed)
    out: list[tuple[Scenario, bool]] = []
    ids = sorted(tags)
    while len(out) < n:
        tag_id = rng.choice(ids)
        tx, ty = tags[tag_id]
        z = rng.uniform(0.8, 3.0)
        yaw = rng.uniform(-180.0, 180.0)
        r = rng.uniform(0.0, 0.7 * z)
        a = rng.uniform(-math.pi, math.pi)
        start = (tx + r * math.cos(a), ty + r * math.sin(a), z, yaw)
        if not tag_in_view(start, (tx, ty)):
            continue
        depth = rng.uniform(0.6, 2.5)
        off = rng.uniform(0.0, 0.3)
        b = rng.uniform(-math.pi, math.pi)
        sc = Scenario(f"rand{len(out):02d}", start, tag_id=tag_id, depth=depth, x=off * math.cos(b),
                      y=off * math.sin(b), yaw_deg=rng.uniform(-180.0, 180.0))
        others = [t for t in ids if t != tag_id and tag_in_view(start, tags[t], margin=1.0)]
        out.append((sc, bool(others)))
    return out


@dataclass
class Row:
    profile: str
    variant: str
    second_tag: bool
    rep: FlightReport


def run_profile(profile: str, scenarios: list[tuple[Scenario, bool]], *, variant: str = "",
                driver_args: tuple[str, ...] = (), params: dict | None = None, timeout_s: float = 60.0,
                goal_overrides: dict | None = None, controller_args: tuple[str, ...] = (),
                hold_s: float = REST_S + 0.1, mode: str = "lockstep", log=print) -> list[Row]:
    rows = []
    cfg = StackConfig(mode=mode, profile=profile, driver_args=driver_args, log_level="WARNING",
                      controller_args=controller_args)
    with Stack(cfg) as stack, cli_node(stack.settings, "bench") as node:
        if params:
            r = node.call(node.keys.servo_params, ParamsRequest(set=params), ParamsResponse)
            if not r.ok:
                raise SystemExit(f"params rejected: {r.message}")
        for sc, second in scenarios:
            rep = fly(node, sc, goal=sc.goal(timeout_s=timeout_s, **(goal_overrides or {})), hold_s=hold_s)
            rows.append(Row(profile, variant, second, rep))
            log(f"  {profile:<8} {variant:<14} {sc.name:<7} {rep.status:<10} settle "
                f"{_f(rep.settling_time_s)} s  done {rep.duration_s:6.2f} s  at rest "
                f"{_f(rep.rest_position_error_mm)} mm {_f(rep.rest_angle_error_deg, 3)} deg (at the "
                f"result {_f(rep.final_position_error_mm)} mm, {_f(rep.speed_at_result_m_s, 4)} m/s)  "
                f"({rep.wall_s:.1f} s wall, {rep.realtime_factor or 0:.1f}x real time)")
    return rows


def _f(v: float | None, nd: int = 2) -> str:
    return "   n/a" if v is None else f"{v:6.{nd}f}"


def _median(vals: list[float | None]) -> float | None:
    v = [x for x in vals if x is not None]
    return statistics.median(v) if v else None


def summarize(rows: list[Row]) -> dict:
    ok = [r for r in rows if r.rep.status == "SUCCEEDED"]
    settle = [r.rep.settling_time_s for r in rows if r.rep.settling_time_s is not None]
    return {
        "n": len(rows),
        "success_rate": len(ok) / len(rows) if rows else 0.0,
        "settled": len(settle),
        "settling_median_s": statistics.median(settle) if settle else None,
        "settling_worst_s": max(settle) if len(settle) == len(rows) and settle else None,
        "realtime_factor_median": statistics.median([r.rep.realtime_factor for r in rows
                                                     if r.rep.realtime_factor]) if rows else None,
        "final_error_mm_median": _median([r.rep.final_position_error_mm for r in ok]),  # at the result
        "rest_error_mm_median": _median([r.rep.rest_position_error_mm for r in ok]),
        "rest_error_mm_worst": max((r.rep.rest_position_error_mm for r in ok
                                    if r.rep.rest_position_error_mm is not None), default=None),
        "rest_angle_deg_worst": max((r.rep.rest_angle_error_deg for r in ok
                                     if r.rep.rest_angle_error_deg is not None), default=None),
        "failures": [f"{r.rep.scenario}: {r.rep.status} {r.rep.message}" for r in rows
                     if r.rep.status != "SUCCEEDED"],
    }


def _sets(items: list[str]) -> dict:
    """--set KEY=VALUE options -> a parameter mapping (values parsed as YAML)."""
    out = {}
    for kv in items:
        k, _, v = kv.partition("=")
        out[k] = yaml.safe_load(v)
    return out


# -- issue 21: a distorted lens, side by side with the pinhole camera --------------------------------
# A wide-angle lens: k1 = -0.3 (barrel), k2 = 0.09 keeps the radial map monotonic over the whole
# 640x480 / 100 deg image (with k2 = 0 it folds over at r = 1.05, inside the image's r = 1.49).
DEFAULT_DISTORTION = "plumb_bob:-0.3,0.09,0,0,0"
def distortion_variants(distortion: str) -> list[tuple[str, tuple[str, ...], tuple[str, ...]]]:
    """(name, sim args, controller args): the pinhole camera, the lens undistorted by the
    controller, the lens the controller ignores (takes for a pinhole). Each the sim's default camera:
    the pinhole's pixels integrate their area around the tags, the lens' are point-sampled."""
    lens = ("--distortion", distortion)
    return [("pinhole", (), ()), ("lens", lens, ()), ("lens-ignored", lens, ("--ignore-distortion",))]


# -- a one-period camera-to-actuation latency (ibvs sim --latency), side by side with none ----------
LATENCY_ONE_PERIOD = f"{1 / 30:.4f}"  # s: one period of the sim camera's 30 Hz


def latency_variants() -> list[tuple[str, tuple[str, ...], tuple[str, ...]]]:
    """(name, sim args, controller args): lockstep as the stacks run it (the answer to frame k acts
    from k's capture), and with one camera period of latency (from k + 1's: pipelined)."""
    return [("no latency", (), ()), ("one period", ("--latency", LATENCY_ONE_PERIOD), ())]


def camera_variants() -> list[tuple[str, tuple[str, ...], tuple[str, ...]]]:
    """(name, sim args, controller args): the default camera (the tags drawn without GL when the
    view is ground and tags, services/sim/tag_drawing.py) and the same with GL's windows."""
    return [("tags drawn", (), ()), ("GL tags", ("--gl-tags",), ())]


def distortion_compare(profile: str, scenarios: list[tuple[Scenario, bool]], distortion: str,
                       log=print) -> dict:
    return {**variants_compare(profile, scenarios, distortion_variants(distortion), log),
            "distortion": distortion}


def variants_compare(profile: str, scenarios: list[tuple[Scenario, bool]],
                     variants: list[tuple[str, tuple[str, ...], tuple[str, ...]]], log=print) -> dict:
    """The scenarios flown once per (name, sim args, controller args) variant, lockstep: per variant
    the thesis cases and the random set's summary (at the result and at rest), and wall speed."""
    out: dict = {"profile": profile, "at_rest_after_s": REST_S, "variants": {}}
    for name, sim_args, ctl_args in variants:
        log(f"{name}: sim {' '.join(sim_args) or '(pinhole)'} controller {' '.join(ctl_args) or '(default)'}")
        rows = run_profile(profile, scenarios, variant=name, driver_args=sim_args, controller_args=ctl_args,
                           hold_s=REST_S + 0.2, log=log)
        flights = [{"scenario": r.rep.scenario, "status": r.rep.status,
                    "settling_time_s": r.rep.settling_time_s, "duration_s": r.rep.duration_s,
                    "iterations": r.rep.iterations, "wall_s": r.rep.wall_s,
                    "realtime_factor": r.rep.realtime_factor,
                    "error_mm": r.rep.final_position_error_mm,
                    "yaw_error_deg": r.rep.final_yaw_error_deg,
                    "at_rest_error_mm": (r.rep.rest_position_error_mm
                                         if r.rep.status == "SUCCEEDED" else None)} for r in rows]
        rand = [f for f in flights if f["scenario"].startswith("rand")]
        ok = [f for f in rand if f["status"] == "SUCCEEDED"]

        def stat(key: str, fn, fs=ok):
            xs = [f[key] for f in fs if f[key] is not None]
            return fn(xs) if xs else None
        out["variants"][name] = {
            "sim_args": list(sim_args), "controller_args": list(ctl_args),
            "thesis_cases": {f["scenario"]: f for f in flights if f["scenario"] in THESIS_SCENARIOS},
            "random": {"n": len(rand), "succeeded": len(ok),
                       "settled": sum(f["settling_time_s"] is not None for f in rand),
                       "error_mm_median": stat("error_mm", statistics.median),
                       "error_mm_max": stat("error_mm", max),
                       "at_rest_error_mm_median": stat("at_rest_error_mm", statistics.median),
                       "at_rest_error_mm_max": stat("at_rest_error_mm", max),
                       "settling_median_s": stat("settling_time_s", statistics.median),
                       "failures": [f"{f['scenario']}: {f['status']}" for f in rand
                                    if f["status"] != "SUCCEEDED"]},
            "realtime_factor_median": stat("realtime_factor", statistics.median, flights),
            "flights": flights}
    return out


def _cell(x, nd: int = 2) -> str:
    return "n/a" if x is None else (x if isinstance(x, str) else f"{x:.{nd}f}")


def print_distortion_table(res: dict) -> None:
    """One column per variant (camera, latency), one row per figure."""
    v = res["variants"]
    names = list(v)
    what = f"distortion {res['distortion']}" if "distortion" in res else "variants"
    print(f"\n{what}, profile {res['profile']} (sim s, ground truth; at rest = "
          f"{res['at_rest_after_s']:g} s after the result):")
    print(f"  {'':<30}" + "".join(f"{n:>16}" for n in names))

    def row(label: str, get, nd: int = 2) -> None:
        print(f"  {label:<30}" + "".join(f"{_cell(get(v[n]), nd):>16}" for n in names))
    for c in v[names[0]]["thesis_cases"]:
        row(f"{c}: status", lambda d, c=c: d["thesis_cases"][c]["status"])
        row(f"{c}: settling s", lambda d, c=c: d["thesis_cases"][c]["settling_time_s"])
        row(f"{c}: error at result mm", lambda d, c=c: d["thesis_cases"][c]["error_mm"])
        row(f"{c}: error at rest mm", lambda d, c=c: d["thesis_cases"][c]["at_rest_error_mm"])
        row(f"{c}: yaw error deg", lambda d, c=c: d["thesis_cases"][c]["yaw_error_deg"], 3)
    if v[names[0]]["random"]["n"]:
        row("random: succeeded", lambda d: f"{d['random']['succeeded']}/{d['random']['n']}")
        for key, label in (("error_mm_median", "error at result median mm"),
                           ("error_mm_max", "error at result max mm"),
                           ("at_rest_error_mm_median", "error at rest median mm"),
                           ("at_rest_error_mm_max", "error at rest max mm"),
                           ("settled", "settled within 1 cm"), ("settling_median_s", "settling median s")):
            row(f"random: {label}", lambda d, key=key: d["random"][key])
        for n in names:
            for f in v[n]["random"]["failures"]:
                print(f"      {n}: {f}")
    row("speed: x real time, median", lambda d: d.get("realtime_factor_median"))


def distortion_markdown(res: dict) -> str:
    """docs/validation.md's section (bench/validate.py) from :func:`distortion_compare`'s result."""
    v = res["variants"]
    names = list(v)
    heads = {"pinhole": "pinhole camera", "lens": "lens, undistorted (default)",
             "lens-ignored": "lens, `--ignore-distortion`"}
    L = ["## A wide-angle lens (distortion)\n",
         f"The same lockstep flights with three cameras, `{res['profile']}` profile and tolerances, each "
         "the sim's default (the pinhole's pixels integrate their area around the tags, a lens camera's "
         "are point-sampled): the sim's pinhole camera; the lens "
         f"`{res['distortion']}` (`ibvs sim --distortion`: barrel, k1 = -0.3, "
         "113 deg of horizontal field where the pinhole's focal length sees 100) with the controller "
         "undistorting "
         "the corners; the same lens with `ibvs controller --ignore-distortion` (it takes the lens for "
         "a pinhole). The detector fits the tag sides in the undistorted image in both lens columns; "
         "its corners stay raw pixels. Errors are ground truth (mm), at the result and "
         f"{res['at_rest_after_s']:g} s later (at rest: the robot hovers on zero commands) "
         f"(`python bench/flight.py --distortion-compare --random {v[names[0]]['random']['n']} "
         f"--profiles {res['profile']}`).\n",
         "| | " + " | ".join(heads.get(n, n) for n in names) + " |",
         "|---|" + "---|" * len(names)]

    def row(label: str, get, nd: int = 2) -> None:
        L.append(f"| {label} | " + " | ".join(_cell(get(v[n]), nd) for n in names) + " |")
    for c in v[names[0]]["thesis_cases"]:
        row(f"{c}: status", lambda d, c=c: d["thesis_cases"][c]["status"])
        row(f"{c}: settling (s)", lambda d, c=c: d["thesis_cases"][c]["settling_time_s"])
        row(f"{c}: error at result (mm)", lambda d, c=c: d["thesis_cases"][c]["error_mm"])
        row(f"{c}: error at rest (mm)", lambda d, c=c: d["thesis_cases"][c]["at_rest_error_mm"])
    if v[names[0]]["random"]["n"]:
        row("random: succeeded", lambda d: f"{d['random']['succeeded']}/{d['random']['n']}")
        row("random: error at result, median / max (mm)",
            lambda d: f"{_cell(d['random']['error_mm_median'])} / {_cell(d['random']['error_mm_max'])}")
        row("random: error at rest, median / max (mm)",
            lambda d: f"{_cell(d['random']['at_rest_error_mm_median'])} / "
                      f"{_cell(d['random']['at_rest_error_mm_max'])}")
        row("random: settled within 1 cm / settling median (s)",
            lambda d: f"{d['random'].get('settled', 'n/a')} / {_cell(d['random']['settling_median_s'])}")
    if res.get("notes"):
        L.append("\n" + res["notes"])
    return "\n".join(L) + "\n\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--random", type=int, default=50, help="number of random scenarios (default 50)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--profiles", default="default,thesis")
    ap.add_argument("--only", choices=["large", "small", "thesis-cases"], default=None,
                    help="fly only this thesis case (or both) and no random set")
    ap.add_argument("--extras", action="store_true",
                    help="also: the random set with camera noise 0.1 + wind 0.3 m/s + gusts sigma 0.2 m/s "
                         "(tau 2 s; gusts as strong as the 0.2 m/s cap: see DISTURBED_SIM_ARGS), goals "
                         "with tolerance_translation --disturbed-tolerance; and the `fast` profile "
                         "(v_max 1.0) on the large case with and without attitude compensation")
    ap.add_argument("--disturbed-tolerance", type=float, default=DISTURBED_TOLERANCE_M,
                    help="goal tolerance_translation (m) of the disturbed set, 0 = the profile's "
                         "(default %(default)s: what gusts of sigma 0.2 m/s allow)")
    ap.add_argument("--disturbance", default=" ".join(DISTURBED_SIM_ARGS),
                    help="sim arguments of the disturbed set (default: %(default)s)")
    ap.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                    help="the sim's mode for the thesis cases and the random set (default lockstep)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="controller parameter for every profile's flights (YAML value), e.g. "
                         "success/coast_s=0 (the stop test before issue 24)")
    ap.add_argument("--speed-compare", action="store_true",
                    help="only: the large case in lockstep, pipeline before/after issue 24's speed work "
                         "(TCP + refresh on the frame's path | shared memory + deferred refresh | that "
                         "with one camera period of latency, pipelined; after and pipelined again with "
                         "the imu at the frames only, --imu-rate 0), alternating")
    ap.add_argument("--rounds", type=int, default=2, help="flights per variant of --speed-compare")
    ap.add_argument("--variants", default=None, metavar="A,B,...",
                    help="only these variants of --speed-compare (default: all of "
                         f"{', '.join(SPEED_VARIANTS)})")
    ap.add_argument("--hold-compare", action="store_true",
                    help="only: the large case in wind (--disturbance) without and with Goal.hold")
    ap.add_argument("--distortion-compare", action="store_true",
                    help="fly the thesis cases (or --only) and the random set with the pinhole camera, "
                         "the --distortion lens, and that lens ignored by the controller, side by side "
                         "(first of --profiles)")
    ap.add_argument("--latency-compare", action="store_true",
                    help="fly the thesis cases (or --only) and the random set in lockstep without and "
                         f"with one camera period of latency (ibvs sim --latency {LATENCY_ONE_PERIOD}), "
                         "side by side (first of --profiles)")
    ap.add_argument("--camera-compare", action="store_true",
                    help="fly the thesis cases (or --only) and the random set in lockstep with the "
                         "default camera (tags drawn without GL) and with --gl-tags, side by side (first "
                         "of --profiles)")
    ap.add_argument("--distortion", default=DEFAULT_DISTORTION,
                    help="the lens of --distortion-compare (ibvs sim --distortion; default %(default)s)")
    ap.add_argument("--json", action="store_true", help="print one JSON object at the end")
    args = ap.parse_args()
    log = (lambda *a, **k: print(*a, **k, file=sys.stderr)) if args.json else print
    t0 = time.monotonic()
    if args.speed_compare:
        log("lockstep speed, large case, before/after/pipelined (alternating):")
        res = speed_compare(args.rounds, log=log,
                            variants=args.variants.split(",") if args.variants else None)
        if args.json:
            print(json.dumps(res))
        return
    if args.hold_compare:
        res = hold_compare(driver_args=tuple(args.disturbance.split()), mode=args.mode, log=log)
        if args.json:
            print(json.dumps(res))
        return
    thesis = [(THESIS_SCENARIOS["large"], False), (THESIS_SCENARIOS["small"], False)]
    if args.only == "large":
        thesis = thesis[:1]
    elif args.only == "small":
        thesis = thesis[1:]
    tags = {0: (0.0, 0.0), 18: (1.0, 0.0)}
    try:
        from services.sim.world import load_world

        tags = {t.id: (t.x, t.y) for t in load_world(None).tags}
    except Exception:  # the bench still runs on the documented default
        pass
    rand = [] if args.only else random_scenarios(args.random, args.seed, tags)
    profiles = [p for p in args.profiles.split(",") if p]
    if args.distortion_compare or args.latency_compare or args.camera_compare:
        flights = thesis + rand
        variants = latency_variants() if args.latency_compare else camera_variants()
        res = (distortion_compare(profiles[0], flights, args.distortion, log=log) if args.distortion_compare
               else variants_compare(profiles[0], flights, variants, log=log))
        res["wall_s"] = time.monotonic() - t0
        if args.json:
            print(json.dumps(res))
        else:
            print_distortion_table(res)
            print(f"  ({res['wall_s']:.0f} s wall)")
        return
    rows: list[Row] = []
    for prof in profiles:
        log(f"profile {prof}:")
        rows += run_profile(prof, thesis + rand, mode=args.mode, params=_sets(args.set), log=log)
    out: dict = {"profiles": {}, "scenarios": []}
    for prof in profiles:
        mine = [r for r in rows if r.profile == prof]
        out["profiles"][prof] = {
            "thesis_cases": {r.rep.scenario: r.rep.summary() for r in mine
                             if r.rep.scenario in THESIS_SCENARIOS},
            "random": summarize([r for r in mine if r.rep.scenario.startswith("rand")]),
        }
    for r in rows:
        out["scenarios"].append({"profile": r.profile, "second_tag_in_view": r.second_tag, **r.rep.summary()})
    if len(profiles) >= 2:
        a, b = profiles[0], profiles[1]
        la = out["profiles"][a]["thesis_cases"].get("large", {}).get("settling_time_s")
        lb = out["profiles"][b]["thesis_cases"].get("large", {}).get("settling_time_s")
        out["large_settling_ratio"] = {f"{b}/{a}": (lb / la) if la and lb else None}
    if args.extras:
        extras: dict = {}
        if rand:
            dist_args = tuple(args.disturbance.split())
            tol = {"tolerance_translation": args.disturbed_tolerance} if args.disturbed_tolerance > 0 else {}
            log(f"default profile, disturbed ({' '.join(dist_args)}; goal {tol or 'default tolerances'}):")
            noisy = run_profile("default", rand, variant="noise+gust", driver_args=dist_args,
                                goal_overrides=tol, log=log)
            extras["noise_gust_random"] = {"sim_args": " ".join(dist_args), "goal": tol, **summarize(noisy)}
        log("fast profile (v_max 1.0 m/s), attitude compensation on / off:")
        for comp in (True, False):
            fast = run_profile("fast", [(THESIS_SCENARIOS["large"], False)],
                               variant=f"vmax1 comp={'on' if comp else 'off'}",
                               params={"v_max": 1.0, "attitude_compensation": comp}, log=log)
            extras[f"vmax1_compensation_{'on' if comp else 'off'}"] = fast[0].rep.summary()
        log("station keeping: the large case in wind without and with Goal.hold:")
        extras["hold_wind"] = hold_compare(driver_args=tuple(args.disturbance.split()), log=log)
        out["extras"] = extras
    out["wall_s"] = time.monotonic() - t0
    if args.json:
        print(json.dumps(out))
        return
    print("\nsummary (sim seconds, ground truth):")
    for prof, d in out["profiles"].items():
        for name, s in d["thesis_cases"].items():
            print(f"  {prof:<8} {name:<6} {s['status']:<10} settle {_f(s['settling_time_s'])} s  "
                  f"SUCCEEDED after {s['duration_s']:.2f} s  at rest {_f(s['rest_position_error_mm'])} mm "
                  f"{_f(s['rest_angle_error_deg'], 3)} deg (at the result {_f(s['final_position_error_mm'])} "
                  f"mm)  tilt {s['max_tilt_deg']:.1f} deg  "
                  f"speed {s['max_speed_m_s']:.3f} m/s  overshoot {100 * s['overshoot_m']:.1f} cm")
        rs = d["random"]
        if rs["n"]:
            print(f"  {prof:<8} random x{rs['n']}: success {100 * rs['success_rate']:.0f} %, settling median "
                  f"{_f(rs['settling_median_s'])} s worst {_f(rs['settling_worst_s'])} s, at rest median "
                  f"{_f(rs['rest_error_mm_median'])} worst {_f(rs['rest_error_mm_worst'])} mm "
                  f"{_f(rs['rest_angle_deg_worst'], 3)} deg")
            for f in rs["failures"]:
                print(f"      {f}")
    if "large_settling_ratio" in out:
        print(f"  large-case settling ratio {out['large_settling_ratio']}")
    for k, v in out.get("extras", {}).items():
        print(f"  {k}: {json.dumps(v)}")
    print(f"  ({out['wall_s']:.0f} s wall)")


# -- issue 24: lockstep speed, before/after in one run ------------------------------------------------

# The pipeline before issue 24's speed work and after it, switched by the stack's environment and the
# detector's flag: frames by TCP and the tracker's refresh on the frame's path, or frames through shared
# memory (services/common/shm.py) and the refresh after the tags are out (services/detector/tracking.py);
# "pipelined": after, with the sim's one camera period of latency (ibvs sim --latency: frame k + 1 is
# rendered while k is detected; another flight, the answers acting one frame later); "+imu0": the
# same with the imu at the frames only (ibvs sim --imu-rate 0: the samples the controller uses, the
# same flight; the 3-4 more a frame at 100 Hz cost ~1 ms of CPU together across the bus: docs/speed.md).
# "+inline": the same with the deferred refresh in the detector's own thread, as before it ran on a
# nice-19 thread of its own (ibvs detector --no-refresh-thread; the same flight).
# "+gl": the same with the tags' windows rendered by GL (ibvs sim --gl-tags), as before the sim
# drew them (services/sim/tag_drawing.py; another camera, so another flight).
# name: (environment, detector arguments, sim arguments)
SPEED_VARIANTS: dict[str, tuple[dict[str, str], tuple[str, ...], tuple[str, ...]]] = {
    "before": ({"IBVS_SHM": "0"}, ("--no-defer-refresh",), ()),
    "after": ({"IBVS_SHM": "1"}, (), ()),  # a lockstep stack's defaults: --defer-refresh
    "after+imu0": ({"IBVS_SHM": "1"}, (), ("--imu-rate", "0")),
    "pipelined": ({"IBVS_SHM": "1"}, (), ("--latency", LATENCY_ONE_PERIOD)),
    "pipelined+imu0": ({"IBVS_SHM": "1"}, (), ("--latency", LATENCY_ONE_PERIOD, "--imu-rate", "0")),
    "pipelined+imu0+inline": ({"IBVS_SHM": "1"}, ("--no-refresh-thread",),
                              ("--latency", LATENCY_ONE_PERIOD, "--imu-rate", "0")),
    "after+gl": ({"IBVS_SHM": "1"}, (), ("--gl-tags",)),
    "pipelined+imu0+gl": ({"IBVS_SHM": "1"}, (), ("--latency", LATENCY_ONE_PERIOD, "--imu-rate", "0",
                                                  "--gl-tags")),
}


class StageClock:
    """Where a lockstep frame's wall time goes, from outside: the arrival time of every ``tags``
    and ``cmd_vel`` message at this observer (small messages; the observer gets each about when
    its real subscriber does), and the detector's own ``processing_time_ms``. Per frame k:
    tags(k) -> cmd_vel(k) is the controller with its hops; cmd_vel(k) -> tags(k + 1) is the sim
    (command in, physics, render, the frame out), the frame's hop and the detector."""

    def __init__(self, node) -> None:
        from schemas import TagDetections, Twist

        self.tags: dict[int, float] = {}
        self.cmds: dict[int, float] = {}
        self.detect_ms: list[float] = []

        def on_tags(m: TagDetections) -> None:  # zenoh's thread: note and return
            self.tags[m.header.seq] = time.perf_counter()
            self.detect_ms.append(m.processing_time_ms)

        def on_cmd(m: Twist) -> None:
            self.cmds[m.header.seq] = time.perf_counter()

        self._subs = [node.subscriber(node.keys.tags, TagDetections, on_message=on_tags),
                      node.subscriber(node.keys.cmd_vel, Twist, on_message=on_cmd)]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()

    def summary(self) -> dict:
        """Medians in wall ms."""
        t, c = dict(self.tags), dict(self.cmds)
        ks = sorted(k for k in t if k in c and k + 1 in t)

        def med(xs: list[float]) -> float | None:
            return round(statistics.median(xs), 3) if xs else None

        return {"frames": len(ks),
                "frame_ms": med([1e3 * (t[k + 1] - t[k]) for k in ks]),
                "controller_ms": med([1e3 * (c[k] - t[k]) for k in ks]),
                "sim_frame_detector_ms": med([1e3 * (t[k + 1] - c[k]) for k in ks]),
                "detector_ms": med(self.detect_ms)}


def speed_flight(variant: str, scenario: Scenario, log=print) -> dict:
    """One lockstep flight of ``scenario`` on a fresh stack in ``variant``: wall, sim/wall, CPU ms per
    camera frame of each process (load-insensitive, unlike the wall), frames by shared memory."""
    from schemas import Diagnostics, DiagnosticsRequest

    env, det_args, sim_args = SPEED_VARIANTS[variant]
    cfg = StackConfig(mode="lockstep", profile="default", env=env, detector_args=det_args,
                      driver_args=sim_args, log_level="WARNING")
    with Stack(cfg) as stack, cli_node(stack.settings, "bench") as node:
        def diag(service: str) -> Diagnostics:
            return node.call(node.keys.diag(service), DiagnosticsRequest(), Diagnostics, timeout=10)

        f0 = diag("robot").counters.get("frames_published", 0.0)
        c0 = {c.name: (cpu_s(c.proc.pid) or 0.0) for c in stack.children}
        h0 = machine_cpu_s()
        clock = StageClock(node)
        try:
            rep = fly(node, scenario, goal=scenario.goal(timeout_s=60.0), hold_s=0.5)
        finally:
            clock.close()
        c1 = {c.name: (cpu_s(c.proc.pid) or 0.0) for c in stack.children}
        h1 = machine_cpu_s()
        frames = diag("robot").counters.get("frames_published", 0.0) - f0
        subs = {c.key: c.shm for c in diag("detector").channels if c.kind == "sub"}
        shm = subs.get(node.keys.camera_image, 0)
    cpu = {name: 1e3 * (c1[name] - c0[name]) / max(1.0, frames) for name in c0}
    row = {"variant": variant, "status": rep.status, "wall_s": rep.wall_s,
           "realtime_factor": rep.realtime_factor,
           "frames": int(frames), "frames_by_shm": shm, "cpu_ms_per_frame": cpu,
           "pipeline_cpu_ms_per_frame": sum(cpu.values()),
           "host_busy_pct": 100.0 * (h1[0] - h0[0]) / max(1.0, h1[1] - h0[1]),
           "rest_position_error_mm": rep.rest_position_error_mm, "iterations": rep.iterations,
           "final_position_error_mm": rep.final_position_error_mm,
           "stages_wall_ms": clock.summary()}
    st = row["stages_wall_ms"]
    log(f"  {variant:<9} {rep.status:<10} {rep.wall_s:6.2f} s wall, "
        f"{rep.realtime_factor or 0:5.2f}x real time, "
        f"{int(frames)} frames ({shm} by shm), CPU ms/frame "
        + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items())
        + f" (host busy {row['host_busy_pct']:.0f} %)")
    log(f"          wall ms per frame (medians): frame {st['frame_ms']}, tags -> cmd_vel (controller) "
        f"{st['controller_ms']}, cmd_vel -> next tags (sim, frame hop, detector) "
        f"{st['sim_frame_detector_ms']}, of which detection {st['detector_ms']}")
    return row


def speed_compare(rounds: int = 2, scenario: Scenario | None = None, log=print,
                  variants: list[str] | None = None) -> dict:
    """``SPEED_VARIANTS`` (or ``variants`` of them) alternating, ``rounds`` each, on the large case:
    medians and the ratios between them from the same run (per frame: the pipelined flight takes
    more frames to the goal); a ratio is left out when one of its variants was not flown."""
    sc = scenario or THESIS_SCENARIOS["large"]
    names = list(variants or SPEED_VARIANTS)
    unknown = [v for v in names if v not in SPEED_VARIANTS]
    if unknown:
        raise SystemExit(f"--variants: no {', '.join(unknown)} (one of {', '.join(SPEED_VARIANTS)})")
    runs: dict[str, list[dict]] = {v: [] for v in names}
    for _ in range(rounds):
        for v in names:
            runs[v].append(speed_flight(v, sc, log))
    out: dict = {"scenario": sc.name, "rounds": rounds, "runs": runs, "median": {}}
    for v, rs in runs.items():
        out["median"][v] = {
            "realtime_factor": statistics.median(r["realtime_factor"] or 0.0 for r in rs),
            "wall_s": statistics.median(r["wall_s"] for r in rs),
            "pipeline_cpu_ms_per_frame": statistics.median(r["pipeline_cpu_ms_per_frame"] for r in rs),
            "cpu_ms_per_frame": {k: statistics.median(r["cpu_ms_per_frame"][k] for r in rs)
                                 for k in rs[0]["cpu_ms_per_frame"]},
            "host_busy_pct": statistics.median(r["host_busy_pct"] for r in rs),
            "stages_wall_ms": {k: statistics.median(r["stages_wall_ms"][k] or 0.0 for r in rs)
                               for k in rs[0]["stages_wall_ms"]}}
    med = out["median"]

    def flown(*vs: str) -> bool:
        return all(v in med for v in vs)

    def ratio(a: str, b: str) -> dict:
        return {"realtime_factor": med[a]["realtime_factor"] / med[b]["realtime_factor"],
                "pipeline_cpu_ms_per_frame": med[a]["pipeline_cpu_ms_per_frame"]
                / med[b]["pipeline_cpu_ms_per_frame"]}

    trajs = {v: {(r["iterations"], r["final_position_error_mm"]) for r in rs} for v, rs in runs.items()}
    # before, after and after+imu0 fly the same flight; the pipelined ones theirs, the same every time;
    # each +gl variant its own, the same every time
    same = [v for v in ("before", "after", "after+imu0") if v in trajs]
    out["same_iterations"] = len(set().union(*(trajs[v] for v in same))) == 1 if same else None
    piped = [v for v in ("pipelined", "pipelined+imu0", "pipelined+imu0+inline") if v in trajs]
    out["pipelined_reproducible"] = len(set().union(*(trajs[v] for v in piped))) == 1 if piped else None
    out["gl_reproducible"] = all(len(trajs[v]) == 1 for v in ("after+gl", "pipelined+imu0+gl") if v in trajs)
    if flown("after", "before"):
        a, b = med["after"], med["before"]
        out["after_over_before"] = ratio("after", "before")
        log(f"  medians: before {b['realtime_factor']:.2f}x real time, "
            f"{b['pipeline_cpu_ms_per_frame']:.2f} CPU ms/frame; after {a['realtime_factor']:.2f}x, "
            f"{a['pipeline_cpu_ms_per_frame']:.2f} CPU ms/frame; after/before "
            f"{out['after_over_before']['realtime_factor']:.2f}x speed, "
            f"{out['after_over_before']['pipeline_cpu_ms_per_frame']:.2f}x CPU (target >= 10x real time)")
    if flown("pipelined", "after"):
        p, a = med["pipelined"], med["after"]
        pa, aa = p["stages_wall_ms"], a["stages_wall_ms"]
        out["pipelined_over_after"] = {"realtime_factor": p["realtime_factor"] / a["realtime_factor"],
                                       "frame_ms": pa["frame_ms"] / aa["frame_ms"]}
        log(f"  pipelined (one period of latency): {p['realtime_factor']:.2f}x real time, "
            f"frame {p['stages_wall_ms']['frame_ms']:.2f} ms; pipelined/after "
            f"{out['pipelined_over_after']['realtime_factor']:.2f}x speed, "
            f"{out['pipelined_over_after']['frame_ms']:.2f}x the wall per frame; "
            f"{p['stages_wall_ms']['frames']:.0f} frames to the goal and 0.5 s after against "
            f"{a['stages_wall_ms']['frames']:.0f}")
    if flown("after+imu0", "after"):
        i0 = med["after+imu0"]
        out["imu0_over_after"] = ratio("after+imu0", "after")
        log(f"  imu at the frames only (--imu-rate 0): after+imu0 {i0['realtime_factor']:.2f}x real time, "
            f"{i0['pipeline_cpu_ms_per_frame']:.2f} CPU ms/frame "
            f"({out['imu0_over_after']['realtime_factor']:.2f}x the speed, "
            f"{out['imu0_over_after']['pipeline_cpu_ms_per_frame']:.2f}x the CPU of after)")
    if flown("pipelined+imu0"):
        pi = med["pipelined+imu0"]
        log(f"  pipelined+imu0 {pi['realtime_factor']:.2f}x real time, {pi['pipeline_cpu_ms_per_frame']:.2f} "
            f"CPU ms/frame")
    out["drawn_over_gl"] = {v: ratio(v, f"{v}+gl") for v in ("after", "pipelined+imu0")
                            if flown(v, f"{v}+gl")}
    for v, r in out["drawn_over_gl"].items():
        d, g = med[v], med[f"{v}+gl"]
        log(f"  tags drawn (the default) against GL's (--gl-tags), {v}: {d['realtime_factor']:.2f}x "
            f"against {g['realtime_factor']:.2f}x real time ({r['realtime_factor']:.2f}x the speed), "
            f"{r['pipeline_cpu_ms_per_frame']:.2f}x the CPU a frame (sim {d['cpu_ms_per_frame']['sim']:.2f} "
            f"against {g['cpu_ms_per_frame']['sim']:.2f} ms)")
    log(f"  same flights: {out['same_iterations']} (before, after, after+imu0), "
        f"{out['pipelined_reproducible']} (both pipelined), {out['gl_reproducible']} (each +gl)")
    return out


# -- issue 24: station keeping against wind ---------------------------------------------------------

HOLD_WATCH_S = 10.0  # sim s after the result over which the hold comparison watches the camera


def hold_compare(*, driver_args: tuple[str, ...] = DISTURBED_SIM_ARGS, mode: str = "lockstep",
                 log=print) -> dict:
    """The large case in wind, the goal without and with ``hold``: ground truth after the result
    (at REST_S, at HOLD_WATCH_S, the median and worst over that window). Without hold the robot
    hovers on zero commands (the sim's velocity loop alone rejects the wind); with it the visual
    loop keeps it at the goal."""
    sc = THESIS_SCENARIOS["large"]
    out: dict = {"sim_args": " ".join(driver_args), "mode": mode, "watch_s": HOLD_WATCH_S}
    cfg = StackConfig(mode=mode, profile="default", driver_args=driver_args, log_level="WARNING")
    with Stack(cfg) as stack, cli_node(stack.settings, "bench") as node:
        for hold in (False, True):
            rep = fly(node, sc, goal=sc.goal(timeout_s=60.0, hold=hold), hold_s=HOLD_WATCH_S + 0.1)
            row: dict = {"status": rep.status, "duration_s": rep.duration_s,
                         "at_result_mm": rep.final_position_error_mm, "rest_mm": rep.rest_position_error_mm}
            if hold:
                assert node.session is not None
                row["cancel"] = ActionClient(node.session, node.keys).cancel().message
            if rep.errors and rep.status == "SUCCEEDED":
                t_res = rep.errors[0].stamp + rep.duration_s
                after = [1000.0 * e.position_m for e in rep.errors
                         if t_res - 1e-9 <= e.stamp <= t_res + HOLD_WATCH_S + 1e-9]
                end = rest_error(rep.errors, t_res, HOLD_WATCH_S)
                row.update(end_mm=1000.0 * end.position_m if end else None,
                           median_mm=statistics.median(after) if after else None,
                           worst_mm=max(after) if after else None)
            out["hold" if hold else "no_hold"] = row
            log(f"  large, wind, hold {'on ' if hold else 'off'}: {rep.status} after {rep.duration_s:.1f} s; "
                f"ground truth after the result: at {REST_S:g} s {_f(row.get('rest_mm'))} mm, at "
                f"{HOLD_WATCH_S:g} s {_f(row.get('end_mm'))} mm, median {_f(row.get('median_mm'))} worst "
                f"{_f(row.get('worst_mm'))} mm")
    return out


# -- issue 16: depth sweep (ground-truth error against goal depth) ---------------------------------
# Separate from main()'s sets (run with --depth-sweep, or call depth_sweep()): goals straight above
# tag 0 at each depth, from several starts around it; the target is the bound.

SWEEP_DEPTHS = (0.5, 1.0, 1.5, 2.0, 2.5)  # m, goal depth (tag in the desired camera frame)
# --yawed goals (issue 24): per start, a goal with a lateral offset (x, y as fractions of the depth:
# the tag stays well inside the image) and a yaw about the optical axis (deg)
YAWED_GOALS = ((0.15, -0.1, 35.0), (-0.1, 0.12, -120.0), (0.08, 0.1, 170.0), (-0.12, -0.08, 75.0))
SWEEP_MAX_ANGLE_DEG = 0.2  # issue 24: the rotation bound at rest


def sweep_target_mm(depth_m: float) -> float:
    """Issue 16: final ground-truth error <= 0.2 % of the goal depth + 0.5 mm."""
    return 0.002 * depth_m * 1000.0 + 0.5


def sweep_scenarios(depths: tuple[float, ...] = SWEEP_DEPTHS, starts: int = 3,
                    yawed: bool = False) -> list[tuple[Scenario, bool]]:
    """``starts`` start poses per goal depth: above, below and beside the goal, turned; goals
    straight above the tag, or with ``yawed`` the i-th of :data:`YAWED_GOALS`."""
    out = []
    for d in depths:
        cands = [(0.25, -0.15, d + 0.4, 25.0), (-0.2, 0.2, max(0.6, d - 0.3), -40.0),
                 (0.1, 0.25, d + 0.1, 120.0), (-0.3, -0.1, d + 0.6, -150.0)]
        for i, st in enumerate(cands[:starts]):
            fx, fy, yaw = YAWED_GOALS[i] if yawed else (0.0, 0.0, 0.0)
            out.append((Scenario(f"d{d:.1f}s{i}{'y' if yawed else ''}", st, tag_id=0, depth=d,
                                 x=fx * d, y=fy * d, yaw_deg=yaw), False))
    return out


DEFAULT_CAMERA = "the tags drawn, 4x4 points a pixel (default)"  # the sim's camera with no option


def sweep_camera(res: dict, md: bool = False) -> str:
    """A depth sweep's sim camera in words (``md``: options in backticks, for docs/validation.md).
    A sweep names its default camera when flown (``camera``): the default may change after."""
    ss, tags = res.get("supersample"), res.get("supersample_tags")
    if ss is None and tags is None:
        return res.get("camera") or DEFAULT_CAMERA
    q = "`" if md else ""
    if ss == 1:
        return f"point-sampled ({q}--supersample 1{q})"
    where = "whole frame" if tags is False else "around the tags"
    return f"pixel area {ss}x{ss} ({where})" if ss is not None else f"pixel area ({where})"


def depth_sweep(profile: str = "default", *, starts: int = 3, detector_args: tuple[str, ...] = (),
                depths: tuple[float, ...] = SWEEP_DEPTHS, tolerance_m: float = 0.0,
                supersample: int | None = None, yawed: bool = False, params: dict | None = None, log=print,
                supersample_tags: bool | None = None) -> dict:
    """Lockstep flights to each goal depth from ``starts`` starts; per depth the final ground-truth
    position error (mm), its component along the optical axis (the depth error: > 0 = too far)
    and the issue's target. ``tolerance_m`` > 0: the goals' tolerance_translation (the profile
    scales it by depth^success/depth_exponent: the default profile's 1 mm is 6.25 mm at 2.5 m, more
    than the issue's 5.5 mm bound there). ``supersample`` (None: the sim's default camera, 2 around
    the tags): the sim camera's points per pixel side (``ibvs sim --supersample``; 1 = GL's point
    sampling), ``supersample_tags`` True / False: only around the tags / over the whole frame
    (``--supersample-tags`` / ``--supersample-frame``; None: the sim's default). ``yawed``: goals
    with a lateral offset and a yaw (:data:`YAWED_GOALS`). The error is where the camera stays:
    ground truth REST_S after the result (``FlightReport.rest_*``). ``params``: set on the
    controller before the flights."""
    rows = []
    overrides = {"tolerance_translation": tolerance_m} if tolerance_m > 0 else {}
    driver_args: tuple[str, ...] = ("--supersample", str(supersample)) if supersample is not None else ()
    if supersample_tags is not None:
        driver_args += ("--supersample-tags" if supersample_tags else "--supersample-frame",)
    cfg = StackConfig(mode="lockstep", profile=profile, detector_args=detector_args, log_level="WARNING",
                      driver_args=driver_args)
    with Stack(cfg) as stack, cli_node(stack.settings, "bench") as node:
        if params:
            r = node.call(node.keys.servo_params, ParamsRequest(set=params), ParamsResponse)
            if not r.ok:
                raise SystemExit(f"params rejected: {r.message}")
        for sc, _ in sweep_scenarios(depths, starts, yawed):
            rep = fly(node, sc, goal=sc.goal(timeout_s=60.0, **overrides))
            depth_err = None
            if rep.errors and rep.status == "SUCCEEDED":
                rest = rest_error(rep.errors, rep.errors[0].stamp + rep.duration_s)
                if rest is not None:  # level camera: world z = camera height
                    depth_err = 1000.0 * rest.offset_world[2]
            rows.append((sc, rep, depth_err))
            log(f"  {' '.join(detector_args) or 'opencv':<16} {sc.name:<9} {rep.status:<10} at rest "
                f"{_f(rep.rest_position_error_mm)} mm {_f(rep.rest_angle_error_deg, 3)} deg (depth "
                f"{_f(depth_err)} mm, target {sweep_target_mm(sc.depth):.1f}; at the result "
                f"{_f(rep.final_position_error_mm)} mm)  done {rep.duration_s:.1f} s  "
                f"{rep.wall_s:.1f} s wall")
    by_depth: dict = {}
    for sc, rep, dz in rows:
        r = by_depth.setdefault(f"{sc.depth:.1f}", {"target_mm": round(sweep_target_mm(sc.depth), 2),
                                                     "flights": []})
        r["flights"].append({"scenario": sc.name, "start": list(sc.start),
                             "goal": {"x": sc.x, "y": sc.y, "yaw_deg": sc.yaw_deg}, "status": rep.status,
                             "error_mm": rep.rest_position_error_mm, "angle_deg": rep.rest_angle_error_deg,
                             "depth_error_mm": dz, "error_at_result_mm": rep.final_position_error_mm,
                             "duration_s": rep.duration_s})
    for r in by_depth.values():
        fl = r["flights"]
        errs = [f["error_mm"] for f in fl if f["error_mm"] is not None]
        angs = [f["angle_deg"] for f in fl if f["angle_deg"] is not None]
        r["error_mm_max"] = max(errs) if len(errs) == len(fl) else None
        r["angle_deg_max"] = max(angs) if len(angs) == len(fl) else None
        r["duration_s_max"] = max(f["duration_s"] for f in fl)
        r["ok"] = all(f["status"] == "SUCCEEDED" for f in fl) and r["error_mm_max"] is not None \
            and r["error_mm_max"] <= r["target_mm"] and r["angle_deg_max"] <= SWEEP_MAX_ANGLE_DEG
    camera = {"supersample": supersample, "supersample_tags": supersample_tags}
    return {"profile": profile, "detector_args": list(detector_args), **camera,
            "camera": sweep_camera(camera), "starts": starts, "goal": overrides,
            "yawed": yawed, "params": params or {},
            "measured": f"ground truth {REST_S:g} s (sim) after the result",
            "max_angle_deg": SWEEP_MAX_ANGLE_DEG,
            "depths": by_depth, "all_ok": all(r["ok"] for r in by_depth.values())}


def sweep_main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="issue 16 depth sweep: goals at 0.5-2.5 m, several starts")
    ap.add_argument("--depth-sweep", action="store_true")
    ap.add_argument("--starts", type=int, default=3, help="starts per goal depth (default 3)")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--with-apriltag", action="store_true",
                    help="also fly the sweep with the detector's pupil backend (AprilTag 3, decimate 2)")
    ap.add_argument("--tolerance", type=float, default=0.0,
                    help="goal tolerance_translation, m (default 0: the profile's)")
    ap.add_argument("--depths", default=",".join(str(d) for d in SWEEP_DEPTHS))
    ap.add_argument("--supersample", type=int, default=None,
                    help="the sim camera's points per pixel side (ibvs sim --supersample; default: the "
                         "sim's, 2 around the tags; 1 = point-sampled)")
    ap.add_argument("--compare-supersample", type=int, default=0, metavar="S",
                    help="also fly the sweep with --supersample S over the whole frame, side by side in "
                         "one run")
    ap.add_argument("--compare-tags", action="store_true",
                    help="with --compare-supersample S: also fly it with --supersample-tags (pixel area "
                         "only around the tags), side by side")
    ap.add_argument("--yawed", action="store_true",
                    help="goals with a lateral offset and a yaw (YAWED_GOALS) instead of straight above")
    ap.add_argument("--compare-yawed", action="store_true",
                    help="fly the straight and the yawed goals side by side in one run")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="controller parameter for the sweep (YAML value), e.g. success/depth_exponent=1")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    log = (lambda *a, **k: print(*a, **k, file=sys.stderr)) if args.json else print
    depths = tuple(float(d) for d in args.depths.split(","))
    params = _sets(args.set)
    kw = dict(starts=args.starts, depths=depths, tolerance_m=args.tolerance, params=params, log=log)
    out = {}
    if args.compare_yawed:
        out["opencv"] = depth_sweep(args.profile, supersample=args.supersample, **kw)
        out["opencv+yawed"] = depth_sweep(args.profile, supersample=args.supersample, yawed=True, **kw)
    else:
        out["opencv"] = depth_sweep(args.profile, supersample=args.supersample, yawed=args.yawed, **kw)
    if args.compare_supersample > 0:
        out[f"opencv+supersample{args.compare_supersample}"] = depth_sweep(
            args.profile, supersample=args.compare_supersample, supersample_tags=False, yawed=args.yawed,
            **kw)
        if args.compare_tags:
            out[f"opencv+supersample{args.compare_supersample}-tags"] = depth_sweep(
                args.profile, supersample=args.compare_supersample, yawed=args.yawed, supersample_tags=True,
                **kw)
    if args.with_apriltag:
        out["pupil"] = depth_sweep(args.profile, detector_args=("--backend", "pupil"), yawed=args.yawed, **kw)
    if args.json:
        print(json.dumps(out))
        return
    for res in out.values():
        det = " ".join(res["detector_args"]) or "opencv"
        print(f"\ndepth sweep ({det} detector, profile {res['profile']} {res['params'] or ''}, sim "
              f"camera {sweep_camera(res)}, "
              f"{res['starts']} starts per depth, goals "
              f"{'yawed + offset' if res['yawed'] else 'straight above'}; {res['measured']}):")
        for d, r in res["depths"].items():
            errs = " ".join(_f(f["error_mm"]) for f in r["flights"])
            dz = " ".join(_f(f["depth_error_mm"]) for f in r["flights"])
            print(f"  {d} m: error {errs} mm (depth {dz}), max {_f(r['error_mm_max'])} <= "
                  f"{r['target_mm']:.1f} mm, angle max {_f(r['angle_deg_max'], 3)} <= {SWEEP_MAX_ANGLE_DEG} "
                  f"deg, slowest {r['duration_s_max']:.1f} s: {'ok' if r['ok'] else 'MISSED'}")


if __name__ == "__main__":
    sweep_main() if "--depth-sweep" in sys.argv[1:] else main()
