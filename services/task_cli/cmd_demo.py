"""``ibvs demo``: the thesis' chapter-6 flight on the embedded stack, recorded and plotted."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from services.common.bus import ENV_ROBOT
from services.common.cli_errors import EXIT_NO_SERVER, STATUS_EXIT, CliError
from services.common.logs import setup_logging
from services.common.protocol import GoalEvent
from services.controller.cli import profile_option
from services.controller.params import profile_names
from services.task_cli.flight import REST_S, THESIS_SCENARIOS, FlightReport, fly
from services.task_cli.stack import Stack, StackConfig, StackError


def _print_report(rep: FlightReport, plot: Path | None) -> None:
    def f(v: float | None, unit: str, fmt: str = ".2f") -> str:
        return "n/a" if v is None else f"{v:{fmt}} {unit}"

    click.echo(f"scenario {rep.scenario}: {rep.status}" + (f" ({rep.message})" if rep.message else ""))
    click.echo(f"  convergence time (goal accepted -> {rep.status}): {rep.duration_s:.2f} s sim, "
               f"{rep.iterations} frames")
    click.echo(f"  settling time (camera within 1 cm and 0.5 deg for good): {f(rep.settling_time_s, 's')}")
    click.echo(f"  final camera error (ground truth, at rest {REST_S:g} s after the result): "
               f"{f(rep.rest_position_error_mm, 'mm')}, rotation {f(rep.rest_angle_error_deg, 'deg', '.3f')}")
    click.echo(f"  at the result: {f(rep.final_position_error_mm, 'mm')}, yaw "
               f"{f(rep.final_yaw_error_deg, 'deg', '.3f')}, body speed "
               f"{f(rep.speed_at_result_m_s, 'm/s', '.4f')}")
    click.echo(f"  max tilt {rep.max_tilt_deg:.1f} deg, max speed {rep.max_speed_m_s:.3f} m/s, "
               f"overshoot {rep.overshoot_m * 100:.1f} cm; {rep.wall_s:.1f} s wall")
    if plot is not None:
        click.echo(f"  plot: {plot}")


@click.command("demo")
@click.option("--scenario", type=click.Choice(sorted(THESIS_SCENARIOS)), default="large", show_default=True,
              help="The thesis' large or small initial displacement (chapter 6.1).")
@click.option("--plot", "plot", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write the thesis-style figure here (and the recording next to it, .mcap).")
@click.option("--profile", default=None, callback=profile_option,
              help=f"Controller parameter profile: {', '.join(profile_names())} or a profile YAML file "
                   "(default: the controller's default; with --scenario-seed: the flight's).")
@click.option("--scenario-seed", "scenario_seed", type=int, default=None,
              help="Fly this flight of a sweep instead (`ibvs sweep`: its seed, the same start, goal, "
                   "weather and parameters), from --spec or the default random ranges.")
@click.option("--spec", "spec_path", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=None, help="The sweep spec of --scenario-seed (docs/sweep.md).")
@click.option("--variant", type=int, default=0, show_default=True,
              help="With --scenario-seed: the sweep's variant (profile x parameters).")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as one JSON object.")
@click.option("--robot", envvar=ENV_ROBOT, default="uav", show_default=True)
@click.option("--endpoint", default="tcp/127.0.0.1:0", show_default=True,
              help="Where the demo's own router listens (port 0: any free port).")
@click.option("--log-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Keep the services' logs here.")
@click.option("--timeout", "timeout", type=float, default=60.0, show_default=True,
              help="Goal timeout (sim s).")
@click.option("--log-level", default="WARNING", show_default=True)
def command(scenario: str, plot: Path | None, profile: str | None, scenario_seed: int | None,
            spec_path: Path | None, variant: int, as_json: bool, robot: str, endpoint: str,
            log_dir: Path | None, timeout: float, log_level: str) -> None:
    """Start the stack in lockstep, fly the thesis' goal (camera 1 m above tag 0, yaw 0) from the
    thesis' start pose, record, plot, print the result and its ground-truth figures."""
    setup_logging(log_level, "demo")
    sc = THESIS_SCENARIOS[scenario]
    flight = None
    if scenario_seed is not None:
        from services.task_cli.sweep.spec import SpecError, flight_for, load_spec, sweep_default

        try:
            spec = load_spec(spec_path) if spec_path else sweep_default()
            flight = flight_for(spec, scenario_seed, variant)
        except SpecError as exc:
            raise click.BadParameter(str(exc), param_hint="--spec/--scenario-seed") from None
        sc, scenario, timeout = flight.to_scenario(), flight.scenario, flight.timeout_s
        profile = profile or flight.profile
    x, y, z, yaw = sc.start
    start = f"{x},{y},{z},{yaw}"
    rec_path = plot.with_suffix(".mcap") if plot is not None else None
    if not as_json:
        click.echo("starting the stack (lockstep) ...", err=True)
    try:
        with Stack(StackConfig(endpoint=endpoint, robot=robot, mode="lockstep", profile=profile,
                               start=start, log_dir=log_dir, log_level="INFO",
                               world=Path(flight.world) if flight and flight.world else None,
                               driver_args=tuple(flight.sim_args) if flight else ())) as stack:
            from services.common.cli_session import cli_node

            with cli_node(stack.settings, "demo") as node:
                recorder = None
                if rec_path is not None:
                    from services.task_cli.record import Recorder

                    recorder = Recorder(node, node.keys, rec_path, images="every-10")
                    recorder.start()
                try:
                    if not as_json:
                        click.echo(f"flying scenario {scenario}: start ({x}, {y}, {z}) m yaw {yaw} deg, "
                                   f"goal: camera 1 m above tag {sc.tag_id}", err=True)
                    def on_event(ev: GoalEvent) -> None:
                        # the plot's t = 0 is the acceptance, recorded exactly
                        if recorder is not None and ev.kind == "accepted" and ev.accepted is not None:
                            recorder.write("servo/accepted", ev.accepted)

                    if flight is not None:  # the sweep's flight: its parameters, feature set and hold
                        from services.task_cli.sweep.worker import fly_flight, set_params

                        if flight.params and not (r := set_params(node, flight.params)).ok:
                            raise CliError(f"parameters rejected: {r.message}", EXIT_NO_SERVER)
                        rep, _ = fly_flight(node, flight, on_event=on_event)
                    else:
                        rep = fly(node, sc, goal=sc.goal(timeout_s=timeout), on_event=on_event)
                finally:
                    if recorder is not None:
                        recorder.stop()
    except StackError as exc:
        raise CliError(str(exc), EXIT_NO_SERVER) from None
    plotted = None
    if plot is not None and rec_path is not None:
        from services.task_cli.plot import plot_recording
        from services.task_cli.record import read_recording

        plot_recording(read_recording(rec_path), plot, title=f"ibvs demo: {scenario} displacement")
        plotted = plot
    if as_json:
        from schemas.tools import DemoReport

        click.echo(DemoReport(
            scenario=rep.scenario, status=rep.status, duration_s=rep.duration_s,
            settling_time_s=rep.settling_time_s, final_position_error_mm=rep.final_position_error_mm,
            final_yaw_error_deg=rep.final_yaw_error_deg, plot=str(plotted) if plotted else None,
            rest_position_error_mm=rep.rest_position_error_mm, rest_angle_error_deg=rep.rest_angle_error_deg,
            rest_yaw_error_deg=rep.rest_yaw_error_deg, speed_at_result_m_s=rep.speed_at_result_m_s,
            max_tilt_deg=rep.max_tilt_deg, max_speed_m_s=rep.max_speed_m_s,
            overshoot_m=rep.overshoot_m, iterations=rep.iterations, message=rep.message,
            recording=str(rec_path) if rec_path else None,
        ).model_dump_json())
    else:
        _print_report(rep, plotted)
    sys.exit(STATUS_EXIT.get(rep.status, EXIT_NO_SERVER))
