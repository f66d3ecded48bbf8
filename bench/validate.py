"""`make validate`: regenerate docs/validation.md (tables and plots) in one command.

    python bench/validate.py                 # full: 50 random scenarios, extras, loop at 30/60/100 Hz
    python bench/validate.py --random 10 --loop-seconds 10   # quicker

Writes docs/validation.md and docs/validation/*.png (the thesis' Figure 6.1/6.2 panels of both
thesis cases for both profiles, made by `ibvs plot` from recordings of the flights), and the
feature-set x law comparison of `bench/features.py` (docs/validation/features.json,
features-*.png; `--features-random 0` leaves the last one as it is) and the accuracy-at-range
sweep of `bench/flight.py --depth-sweep` with both camera models (docs/validation/depth_sweep.json;
`--sweep-starts 0` leaves the last one, `--sweep-only` re-flies only it), and the wide-angle
lens comparison of `bench/flight.py --distortion-compare` (docs/validation/distortion.json;
`--distortion-random 0` leaves the last one, `--distortion-only` re-flies only it).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import features as features_bench  # noqa: E402
import flight as flight_bench  # noqa: E402
import loop as loop_bench  # noqa: E402

from services.common.cli_session import cli_node  # noqa: E402
from services.common.protocol import GoalEvent  # noqa: E402
from services.sim.world import load_world  # noqa: E402
from services.task_cli.flight import REST_S, THESIS_SCENARIOS, fly  # noqa: E402
from services.task_cli.plot import plot_recording  # noqa: E402
from services.task_cli.record import Recorder, read_recording  # noqa: E402
from services.task_cli.stack import Stack, StackConfig  # noqa: E402

DOCS = ROOT / "docs"
FIG = DOCS / "validation"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    from importlib.metadata import version

    import mujoco
    import zenoh  # noqa: F401

    return (f"{platform.node()}: {os.cpu_count()} cores, {cpu}; Python {platform.python_version()}, "
            f"MuJoCo {mujoco.__version__}, eclipse-zenoh {version('eclipse-zenoh')}, "
            f"opencv {version('opencv-python-headless')}")


def plotted_flights(log) -> list[tuple[str, str, dict, str]]:
    """Both thesis cases for both profiles, recorded and plotted."""
    FIG.mkdir(parents=True, exist_ok=True)
    out = []
    for profile in ("default", "thesis"):
        with Stack(StackConfig(mode="lockstep", profile=profile, log_level="WARNING")) as stack, \
                cli_node(stack.settings, "validate") as node:
            for name, sc in THESIS_SCENARIOS.items():
                mcap = FIG / f"{name}-{profile}.mcap"
                png = FIG / f"{name}-{profile}.png"
                with Recorder(node, node.keys, mcap, images="none") as rec:
                    def on_event(ev: GoalEvent, rec: Recorder = rec) -> None:
                        if ev.kind == "accepted" and ev.accepted is not None:
                            rec.write("servo/accepted", ev.accepted)

                    rep = fly(node, sc, goal=sc.goal(timeout_s=60.0), on_event=on_event)
                plot_recording(read_recording(mcap), png, title=f"{name} displacement, profile {profile}")
                mcap.unlink()  # the figure is the artefact; recordings are regenerated on demand
                log(f"  {profile:<8} {name:<6} {rep.status} -> {png.relative_to(ROOT)}")
                out.append((profile, name, rep.summary(), str(png.relative_to(DOCS))))
    return out


def f(v, nd=2, unit=""):
    return "n/a" if v is None else f"{v:.{nd}f}{unit}"


# (sim camera points per pixel side, goals with yaw + lateral offset): the straight and the yawed
# goals with the point-sampled camera (--supersample 1) and the default pixel-area one (None)
SWEEP_RUNS = ((1, False), (None, False), (1, True), (None, True))


def run_sweep(starts: int, log) -> dict:
    """bench/flight.py's depth sweep, straight and yawed goals, both camera models, in one run."""
    return {"starts": starts, "runs": [flight_bench.depth_sweep(starts=starts, supersample=s, yawed=y, log=log)
                                       for s, y in SWEEP_RUNS]}


def run_distortion(n_random: int, log) -> None:
    """bench/flight.py --distortion-compare on the thesis cases + ``n_random`` random scenarios,
    into docs/validation/distortion.json (its hand-written notes survive a re-run)."""
    thesis = [(THESIS_SCENARIOS["large"], False), (THESIS_SCENARIOS["small"], False)]
    tags = {t.id: (t.x, t.y) for t in load_world(None).tags}
    res = flight_bench.distortion_compare("default", thesis + flight_bench.random_scenarios(n_random, 1, tags),
                                          flight_bench.DEFAULT_DISTORTION, log=log)
    last = FIG / "distortion.json"
    if last.exists():
        res.setdefault("notes", json.loads(last.read_text()).get("notes", ""))
    last.write_text(json.dumps(res, indent=1))


def sweep_section(sweep: dict) -> str:
    L = ["## Accuracy at range (depth sweep)\n",
         f"Goals above tag 0 at 0.5-2.5 m, {sweep['starts']} starts per depth (above, below and "
         "beside the goal, turned up to 150 deg), `default` profile and tolerances, lockstep: goals straight "
         "above the tag (yaw 0), and goals with a lateral offset of 8-15 % of the depth and a yaw of 35, "
         "-120, 170 deg (`YAWED_GOALS`). The final ground-truth error at rest (2 s after the result) "
         "against the target 0.2 % of the depth + 0.5 mm and 0.2 deg "
         "(`python bench/flight.py --depth-sweep --compare-yawed`, each also with `--supersample 1`).\n",
         "| goals, sim camera | " + " | ".join(f"{d} m" for d in sweep["runs"][0]["depths"]) + " | all within |",
         "|---|" + "---|" * (len(sweep["runs"][0]["depths"]) + 1)]
    for run in sweep["runs"]:
        cam = flight_bench.sweep_camera(run, md=True)
        goals = "yawed + offset" if run.get("yawed") else "straight"
        cells = [f"{f(r['error_mm_max'])} / {r['target_mm']:.1f} mm, {f(r.get('angle_deg_max'), 3)} deg "
                 f"{'ok' if r['ok'] else 'MISSED'}" for r in run["depths"].values()]
        L.append(f"| {goals}, {cam} | " + " | ".join(cells) + f" | {'yes' if run['all_ok'] else 'no'} |")
    when = sweep["runs"][0].get("measured", "at the result (a sweep flown before the at-rest figures)")
    L.append(f"\nCells: worst flight (mm, deg; {when}) / target (mm). A point-sampled camera (GL samples the filtered "
             "texture at each pixel's centre) locks an axis-aligned tag edge to the pixel grid: the corner "
             "error swings with the tag's sub-pixel position, up to 0.06 px at yaw 0, which is what the "
             "goal yaw 0 of these flights ends at. A camera that integrates each pixel over its area, as a "
             "sensor does, brings that to <= 0.017 px (`services/detector/edges.py`); over the whole frame "
             "it costs about 3.5x the render time, in windows around the tags (below) no more than the "
             "point-sampled camera. The sim's default camera now draws the tags itself, 4x4 points a pixel, "
             "for less than GL's point sampling (below, \"The tags drawn without GL\").\n")
    L.append(ROTATED_TAGS)
    L.append(TAGS_ONLY_CAMERA)
    L.append(TAGS_DRAWN)
    return "\n".join(L) + "\n"


# Measured once by hand (bench/detector.py --against, 2026-12-17), not re-run by this script.
ROTATED_TAGS = """Rotated tags: the corners' worst radial bias over 8 sub-pixel positions of the tag, by depth and yaw (`python bench/detector.py --configs opencv --no-service --against <rev>`, its phase tables, both revisions in one run). The edge fit sampled one profile across each side per 2 px of side; on a side of simple slope the pixel lattice repeats every few pixels along the side (3:4, yaw 36.87 deg: every 5 px), the profiles met only some of its phases and the line fit kept their common error. One profile per pixel of side (`services/detector/edges.py`, since `9900108`):

| camera | worst at yaw 36.87, 0.5-2.5 m (px) | worst at yaw 60 (px) | worst over yaw 0-75, 0.5-2.5 m (px) |
|---|---|---|---|
| point-sampled, before / after | 0.051 / 0.010 | 0.027 / 0.023 | 0.062 / 0.061 (yaw 45 at 2.5 m, yaw 0 at 1.5 m) |
| pixel area (`--supersample 2`), before / after | 0.045 / 0.003 | 0.047 / 0.005 | 0.047 / 0.033 (yaw 45 at 1.5 m) |

Synthetic corner error (median / p95) 0.0121 / 0.0469 -> 0.0079 / 0.0342 px, for 4.64 -> 4.82 ms a frame (same run). The yawed depth-sweep flights (goal yaw 35 deg) came to rest turned 0.033 -> 0.003 deg at 1.5 m and 0.027 -> 0.006 deg at 2 m with the pixel-area camera, 1.28 -> 1.13 mm at 2 m, 1.97 -> 1.66 mm at 2.5 m (point-sampled: 0.046 -> 0.003 deg at 1.5 m, 0.039 -> 0.006 deg at 2 m); the straight flights within 0.05 mm of before but one, 5.13 -> 4.82 mm at 2.5 m point-sampled. What is left is yaw 45 (sides of slope 1:1, 0.033 px at 1.5 m) and yaw 0 (<= 0.016 px): every profile of such a side sees the same one or two phases, so no spacing averages them out. On synthetic pixel-area frames (4x4 points a pixel) the same fit reaches <= 0.018 px at yaw 45 and <= 0.003 at yaw 0: the rest is the 2x2 points a pixel of `--supersample 2`.
"""


# Measured once by hand (bench/render.py, bench/flight.py --compare-tags, the lockstep large case with
# and without the camera, 2026-12-17), not re-run by this script: kept as written so that a
# regeneration does not drop it.
TAGS_ONLY_CAMERA = """The pixel-area camera can be had for less: `ibvs sim --supersample 2 --supersample-tags` (now the default) renders the frame once point-sampled and again at 2x only in windows around the tags (printed face + 4 px; an off-centre GL frustum through the same fine-grid pixel centres), block-averaged and pasted in (`services/sim/render.py`). The tag pixels are those of the whole-frame 2x render (tested: > 99.9 % of window pixels within 1 gray level, corners within 0.01 px, tests/sim/test_sim_render.py). When the whole view is ground and tags (the simulator checks that the image's corner rays meet the ground plane), it skips the point-sampled pass and fills the frame with the ground's one gray level, learnt from the first such frame: the same pixels bit for bit (tests/sim/test_sim_render.py: views from 6 cm to 3 m, tilted up to 43 deg; a view reaching the horizon renders the pass). Render cost, thread CPU ms a frame with llvmpipe in the calling thread, median of 8 poses per depth, one run (`python bench/render.py`, load 0.4; "tags + pass": the same camera rendering the pass, as before):

| depth (m) | point-sampled | 2x whole frame | 2x tags only | 2x tags + pass | tags / point-sampled |
|---|---|---|---|---|---|
| 0.5 | 3.86 | 13.09 | 5.64 | 11.14 | 1.46 |
| 1.0 | 3.50 | 11.47 | 3.86 | 8.91 | 1.10 |
| 1.5 | 3.29 | 11.14 | 2.50 | 7.57 | 0.76 |
| 2.0 | 2.75 | 10.56 | 1.88 | 6.50 | 0.68 |
| 2.5 | 2.98 | 10.56 | 1.68 | 6.60 | 0.56 |

What the tags-only camera costs is its windows: the textured tag at 2x (its trilinear texture fetches), 4x its area. In a flight it costs no more than the point-sampled camera: the lockstep large case (`ibvs sim --supersample 2 --supersample-tags` against the point-sampled camera, then the default, alternating, 2 flights each) took 12.85 against 13.07 ms a frame (medians) and 3.2 against 3.8 s of the sim's CPU, and came to rest 0.38 against 0.25 mm from the goal. Same flights (lockstep, yawed goals with a lateral offset, 2 starts, `python bench/flight.py --depth-sweep --yawed --starts 2 --depths 1.0,2.0 --compare-supersample 2 --compare-tags`), worst error at rest (mm) / angle (deg), re-flown with the one-profile-per-pixel edge fit: point-sampled 0.42 / 0.005 at 1 m, 1.05 / 0.006 at 2 m; 2x whole frame 0.48 / 0.005, 1.08 / 0.006; 2x tags only 0.48 / 0.005, 1.08 / 0.006 (every flight the same to 0.01 mm as with the whole-frame 2x). Since then the tags-only camera is the sim's default (`ibvs sim --supersample 1` for GL's point sampling; a lens camera stays point-sampled by default, its whole frame remapped), and the flights on this page were flown with it until the tags were drawn (below).
"""

# Measured once by hand (bench/render.py --accuracy, bench/flight.py --camera-compare, 2026-12-18), not
# re-run by this script: kept as written so that a regeneration does not drop it.
TAGS_DRAWN = """
**The tags drawn without GL** (2026-12-18, now the default; `ibvs sim --gl-tags` for GL's windows). When the whole view is ground and tags, the image of a tag is a homography of its print, evenly lit: `services/sim/tag_drawing.py` warps each print (`cv2.warpPerspective`, bilinear) onto 4 x 4 points a pixel and block-averages them, reading a copy of the print prefiltered to at most 2 points a texel (an area-averaged pyramid in 2^(1/4) steps, what GL's mipmaps do); the gray levels are GL's lighting, `round(255 min(1, c (ambient + diffuse)))` (tested against GL's frames for three lights and grounds). No GL call is left in such a frame. The detector's corners on tag 0 at 0.5-2.5 m, 6 quarter-pixel positions each (`python bench/render.py --accuracy`, load 0.2), worst radial bias / largest corner error (px):

| yaw (deg) | GL's windows, 2 x 2 points | drawn, 4 x 4 points |
|---|---|---|
| 0 | 0.0137 / 0.0248 | 0.0144 / 0.0154 |
| 1 | 0.0048 / 0.0354 | 0.0073 / 0.0243 |
| 17 | 0.0048 / 0.0179 | 0.0065 / 0.0153 |
| 45 | 0.0330 / 0.0368 | 0.0126 / 0.0238 |
| 80 | 0.0022 / 0.0101 | 0.0023 / 0.0118 |

Render cost in the same run, thread CPU ms a frame: 1.44 / 0.92 / 0.75 / 0.63 / 0.58 drawn against 3.05 / 1.87 / 1.38 / 1.13 / 1.00 for GL's windows at 0.5 / 1 / 1.5 / 2 / 2.5 m (in a process, llvmpipe also renders on its own threads). The same flights with both (`python bench/flight.py --camera-compare --random 10 --profiles default`, lockstep): the large case 404 iterations either way, at rest 0.09 against 0.38 mm; the small case 0.67 against 0.59 mm; the random 10 all succeed, at rest median 0.40 / 0.40 mm, worst 0.94 / 0.93 mm; pipeline speed median 3.96x against 3.08x real time. Not drawn: the 2 mm sides of a tag's box (GL draws a sliver of ambient gray outside the white margin at oblique views).
"""


def measure_loop(seconds: float, log) -> dict:
    """The real-time loop at 30, 60 and 100 Hz (wall clock: a quiet machine), dated."""
    rows = [loop_bench.run_rate(float(r), seconds, log) for r in (30, 60, 100)]
    return {"rows": rows, "target_met_60hz": loop_bench.target_met_60hz(rows),
            "measured_on": datetime.date.today().isoformat()}


def _rewrite(figures: Path, args, step=None) -> None:
    """The partial runs: docs/validation/figures.json's flights and settings, ``step(data)`` (a part
    re-flown or re-measured), then the page."""
    data = json.loads(figures.read_text())
    args.random, args.loop_seconds = data["args"]["random"], data["args"]["loop_seconds"]
    if step is not None:
        step(data)
    args.loop_kept = data["args"].get("loop_kept", False)
    out = write_report(data["flights"], data["loop"], [tuple(p) for p in data["plots"]], args, data["wall_s"])
    print(f"wrote {out.relative_to(ROOT)}")


def write_report(flights: dict, loop: dict, plots: list, args, wall_s: float) -> Path:
    L: list[str] = []
    w = L.append
    w("# Validation: the thesis' chapter 6, reproduced and beaten\n")
    w(f"Regenerated by `make validate` (`python bench/validate.py --random {args.random} "
      + (f"--keep-loop`: the real-time loop table is kept from the run of "
         f"{loop.get('measured_on', 'an earlier date')}; `--loop-only` re-measures it" if args.loop_kept
         else f"--loop-seconds {args.loop_seconds:g}`")
      + f") on {flights.get('measured_on', datetime.date.today().isoformat())}, "
      f"{wall_s / 60:.0f} min wall; the figures behind it are in `docs/validation/figures.json` "
      f"(`--report-only` rewrites this page from them).\n")
    w(f"Machine: {machine()}.\n")
    w("Flights are lockstep (bit-reproducible), figures in simulation seconds on ground truth "
      "(the simulator's `state`, which no service steers by). Settling = from goal acceptance until "
      "the camera stays within 1 cm and 0.5 deg of the goal. Caps: 0.2 m/s, 0.2 rad/s (the thesis').\n")
    w("## The thesis' cases, both profiles\n")
    w("| profile | case | result | settling (s) | SUCCEEDED after (s) | final error at rest (mm) "
      "| rotation at rest (deg) | at the result (mm) | speed at the result (m/s) "
      "| max tilt (deg) | max speed (m/s) | overshoot (cm) |")
    w("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for prof, d in flights["profiles"].items():
        for name, s in d["thesis_cases"].items():
            w(f"| {prof} | {name} | {s['status']} | {f(s['settling_time_s'])} | {f(s['duration_s'])} | "
              f"{f(s.get('rest_position_error_mm'))} | {f(s.get('rest_angle_error_deg'), 3)} | "
              f"{f(s['final_position_error_mm'])} | {f(s.get('speed_at_result_m_s'), 4)} | "
              f"{f(s['max_tilt_deg'], 1)} | {f(s['max_speed_m_s'], 3)} | {f(100 * s['overshoot_m'], 1)} |")
    w(f"\nFinal error at rest = the camera's ground-truth error {REST_S:g} s (sim) after the result, "
      "where it stays (`FlightReport.rest_*`, `bench/flight.py`); at the result = at the instant of "
      "success. Success is at rest: where the camera would stop on zero commands (the success window's "
      "error line extrapolated `success/coast_s` = 0.4 s) is within the tolerance as well as the mean "
      "error; before that test, the large case succeeded while crossing the goal at 13 mm/s, 1.56 mm "
      "off, and came to rest 5.36 mm off.\n")
    ratio = flights.get("large_settling_ratio", {})
    w(f"\nLarge-case settling ratio (thesis / default, same run): "
      f"{', '.join(f'{k} = {f(v)}' for k, v in ratio.items())} (target >= 1.4). The thesis reports "
      "> 12 s for this case; the 0.2 m/s cap makes 7.2 s the physical limit.\n")
    w("The `thesis` profile keeps the thesis' own stop criterion (translation error 1e-5, rotation "
      "5e-3): with a real detector in the loop the feature error never falls under 1e-5 for the "
      "required consecutive frames, so its goals end by timeout even though the robot has settled "
      "(its settling time is still measured on ground truth).\n")
    w("## Seeded random set\n")
    w("Start altitude 0.8–3 m with the requested tag in view, any yaw; goal depth 0.6–2.5 m, offsets up "
      "to 0.3 m, yaw over the full circle; a second tag in view in some.\n")
    w("| profile | n | success | settled (1 cm, 0.5 deg) | settling median (s) | settling worst (s) "
      "| final error at rest, median (mm) | worst (mm) | rotation at rest, worst (deg) "
      "| pipeline speed (x real time, median) |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for prof, d in flights["profiles"].items():
        r = d["random"]
        w(f"| {prof} | {r['n']} | {100 * r['success_rate']:.0f} % | {r.get('settled', 'n/a')} | "
          f"{f(r['settling_median_s'])} | {f(r['settling_worst_s'])} | {f(r.get('rest_error_mm_median'))} | "
          f"{f(r.get('rest_error_mm_worst'))} | {f(r.get('rest_angle_deg_worst'), 3)} | "
          f"{f(r.get('realtime_factor_median'), 1)} |")
    w("\nSettling worst is n/a when some flights never stayed inside the 1 cm / 0.5 deg band: deep goals "
      "(up to 2.5 m), where the detector's sub-pixel resolution is worth about 1 cm of depth.")
    if flights.get("notes"):  # written by hand into figures.json about one run (not carried over)
        w("\n" + flights["notes"])
    for prof, d in flights["profiles"].items():
        fails = d["random"]["failures"]
        if fails:
            reasons: dict[str, int] = {}
            for line in fails:
                why = line.split(": ", 1)[1] if ": " in line else line
                reasons[why] = reasons.get(why, 0) + 1
            w(f"\nFailures ({prof}): " + "; ".join(f"{n} x {why}" for why, n in reasons.items()))
    ex = flights.get("extras", {})
    if ex:
        w("\n## Disturbances and aggressive flight\n")
        if "noise_gust_random" in ex:
            r = ex["noise_gust_random"]
            goal = ", ".join(f"{k} {v:g} m" for k, v in (r.get("goal") or {}).items()) or "the profile's tolerances"
            w(f"- Camera noise and wind gusts (`ibvs sim {r.get('sim_args', '')}`), the random set, `default`, "
              f"goals with {goal}: success {100 * r['success_rate']:.0f} % of "
              f"{r['n']} (target >= 95 %), final ground-truth error at rest median "
              f"{f(r.get('rest_error_mm_median'))} mm, worst {f(r.get('rest_error_mm_worst'))} mm.")
        for comp in ("on", "off"):
            s = ex.get(f"vmax1_compensation_{comp}")
            if s:
                w(f"- `fast` profile (`v_max` 1.0 m/s), attitude compensation {comp}, large case: {s['status']}, settling "
                  f"{f(s['settling_time_s'])} s, overshoot {f(100 * s['overshoot_m'], 1)} cm, max tilt "
                  f"{f(s['max_tilt_deg'], 1)} deg (target with compensation: <= 3 s, <= 5 cm).")
        hw = ex.get("hold_wind")
        if hw:
            w(f"- Station keeping (`Goal.hold`, `ibvs task send --hold`), the large case in wind (`ibvs sim "
              f"{hw['sim_args']}`), ground truth over the {hw['watch_s']:g} s after the result "
              "(`python bench/flight.py --hold-compare`):")
            for key, label in (("no_hold", "without hold (zero commands, the sim's velocity loop alone)"),
                               ("hold", "with hold (the visual loop keeps servoing)")):
                r = hw.get(key, {})
                w(f"  - {label}: {r.get('status')}, at {REST_S:g} s {f(r.get('rest_mm'))} mm, at "
                  f"{hw['watch_s']:g} s {f(r.get('end_mm'))} mm, median {f(r.get('median_mm'))} mm, worst "
                  f"{f(r.get('worst_mm'))} mm.")
    w("\n## The real-time loop (wall clock)\n")
    w("Realtime mode, 640x480, a goal running the whole window. Latency = from the sim publishing "
      "frame k to the cmd_vel for k arriving in the sim.\n")
    w("| camera (Hz) | published | answered (late) | dropped by the sim | skipped by the detector "
      "| latency median (ms) | p99 (ms) |")
    w("|---|---|---|---|---|---|---|")
    for row in loop["rows"]:
        w(f"| {row['rate_hz']:.0f} | {row['frames_published']} | {row['frames_answered']} "
          f"({row['frames_answered_late']}) | {row['frames_dropped_sim']} | {row['frames_skipped_detector']} "
          f"| {f(row['latency_ms_median'], 1)} | {f(row['latency_ms_p99'], 1)} |")
    w(f"\nTarget (60 Hz sustained, no drops, p99 <= 20 ms): {'met' if loop.get('target_met_60hz') else 'NOT met'}.\n")
    w("## Plots (`ibvs plot`)\n")
    for prof, name, s, png in plots:
        w(f"### {name} displacement, `{prof}` profile: {s['status']}, settling {f(s['settling_time_s'])} s\n")
        w(f"![{name} {prof}]({png})\n")
    comparison = FIG / "features.json"
    if comparison.exists():  # bench/features.py: feature sets x laws
        w(features_bench.section(json.loads(comparison.read_text())))
    sweep = FIG / "depth_sweep.json"
    if sweep.exists():  # bench/flight.py --depth-sweep, both camera models
        w(sweep_section(json.loads(sweep.read_text())))
    lens = FIG / "distortion.json"
    if lens.exists():  # bench/flight.py --distortion-compare: pinhole | lens | lens ignored
        w(flight_bench.distortion_markdown(json.loads(lens.read_text())))
    w("## Raw figures\n")
    w("```json")
    w(json.dumps({"flights": {k: v for k, v in flights.items() if k != "scenarios"}, "loop": loop}, indent=1))
    w("```")
    out = DOCS / "validation.md"
    out.write_text("\n".join(L) + "\n")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--random", type=int, default=50)
    ap.add_argument("--loop-seconds", type=float, default=20.0)
    ap.add_argument("--features-random", type=int, default=10,
                    help="random scenarios of the feature-set x law comparison (0: keep the last one)")
    ap.add_argument("--sweep-starts", type=int, default=3,
                    help="starts per depth of the accuracy-at-range sweep (0: keep the last one)")
    ap.add_argument("--sweep-only", action="store_true",
                    help="re-fly only the depth sweep and rewrite docs/validation.md")
    ap.add_argument("--keep-loop", action="store_true",
                    help="fly everything but keep the real-time loop table of docs/validation/figures.json "
                         "(wall-clock latencies: measured on a quiet machine with --loop-only)")
    ap.add_argument("--distortion-random", type=int, default=10,
                    help="random scenarios of the lens comparison (bench/flight.py --distortion-compare; "
                         "0: keep the last one)")
    ap.add_argument("--distortion-only", action="store_true",
                    help="re-fly only the lens comparison and rewrite docs/validation.md")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite docs/validation.md from docs/validation/figures.json, flying nothing")
    ap.add_argument("--loop-only", action="store_true",
                    help="re-measure only the real-time loop (wall clock: do it on a quiet machine) and "
                         "rewrite docs/validation.md with the flights of docs/validation/figures.json")
    args = ap.parse_args()
    import time

    figures = FIG / "figures.json"
    if args.report_only:
        _rewrite(figures, args)
        return
    if args.sweep_only:
        _rewrite(figures, args, lambda data: (FIG / "depth_sweep.json").write_text(
            json.dumps(run_sweep(max(1, args.sweep_starts), print), indent=1)))
        return
    if args.distortion_only:
        _rewrite(figures, args, lambda data: run_distortion(max(1, args.distortion_random), print))
        return
    if args.loop_only:
        seconds = args.loop_seconds  # the command line's, not the last run's

        def remeasure(data: dict) -> None:
            data["loop"] = measure_loop(seconds, print)
            data["args"]["loop_seconds"], data["args"]["loop_kept"] = seconds, False
            figures.write_text(json.dumps(data, indent=1))
            args.loop_seconds = seconds
        _rewrite(figures, args, remeasure)
        return
    t0 = time.monotonic()
    log = print
    log("plots of the thesis cases:")
    plots = plotted_flights(log)
    log("flight benchmark:")
    cmd = [sys.executable, str(ROOT / "bench" / "flight.py"), "--random", str(args.random), "--extras", "--json"]
    flights = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout)
    flights["measured_on"] = datetime.date.today().isoformat()  # the page says when it was flown
    if args.features_random > 0:
        log("feature sets x control laws:")
        comparison = features_bench.run(args.features_random, 1, log, plots=True)
        last = FIG / "features.json"
        if last.exists():  # the hand-written reading of the table survives a re-run
            comparison.setdefault("notes", json.loads(last.read_text()).get("notes", ""))
        last.write_text(json.dumps(comparison, indent=1))
    if args.sweep_starts > 0:
        log("accuracy at range (depth sweep, both camera models):")
        (FIG / "depth_sweep.json").write_text(json.dumps(run_sweep(args.sweep_starts, log), indent=1))
    if args.distortion_random > 0:
        log("a wide-angle lens (pinhole | lens | lens ignored):")
        run_distortion(args.distortion_random, log)
    if args.keep_loop:
        last = json.loads(figures.read_text())
        loop, args.loop_seconds = last["loop"], last["args"]["loop_seconds"]
    else:
        log("loop benchmark:")
        loop = measure_loop(args.loop_seconds, log)
    args.loop_kept = args.keep_loop
    wall = time.monotonic() - t0
    figures.write_text(json.dumps({"args": {"random": args.random, "loop_seconds": args.loop_seconds,
                                            "loop_kept": bool(args.keep_loop)},
                                   "flights": flights, "loop": loop, "plots": plots, "wall_s": wall}, indent=1))
    out = write_report(flights, loop, plots, args, wall)
    log(f"wrote {out.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
