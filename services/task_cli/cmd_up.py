"""``ibvs up``: the whole stack on this machine, supervised, stopped by one Ctrl-C."""

from __future__ import annotations

import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import click

from services.common.bus import DEFAULT_ENDPOINT, ENV_ENDPOINT, ENV_ROBOT
from services.common.logs import setup_logging
from services.controller.params import profile_names
from services.task_cli.stack import Stack, StackConfig, StackError


@click.command("up")
@click.option("--mode", type=click.Choice(["realtime", "lockstep"]), default="realtime", show_default=True,
              help="Simulator clock: paced to the wall clock, or one frame per answered command.")
@click.option("--world", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="World YAML (default: the packaged world).")
@click.option("--params", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Controller parameters YAML.")
@click.option("--profile", type=click.Choice(profile_names()), default=None,
              help="Controller parameter profile.")
@click.option("--start", "start", metavar="X,Y,Z,YAW_DEG", help="Robot start pose in the world.")
@click.option("--robot", envvar=ENV_ROBOT, default="uav", show_default=True)
@click.option("--endpoint", envvar=ENV_ENDPOINT, default=DEFAULT_ENDPOINT, show_default=True,
              help="Where the router listens (port 0: any free port).")
@click.option("--log-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write each service's log here (<service>.log; default: a new folder "
                   "ibvs-up-<date>-<time>-* in the temporary directory). Kept after the stop.")
@click.option("--log-level", default="INFO", show_default=True)
def command(mode: str, world: Path | None, params: Path | None, profile: str | None, start: str | None,
            robot: str, endpoint: str, log_dir: Path | None, log_level: str) -> None:
    """Start router + sim + detector + controller; Ctrl-C or SIGTERM stops them all."""
    setup_logging(log_level, "up")
    if start is not None:
        from services.task_cli.cmd_sim_tools import parse_pose4

        parse_pose4(start)  # fail early, with one line
    if log_dir is None:
        log_dir = default_log_dir()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    stack = Stack(StackConfig(endpoint=endpoint, robot=robot, mode=mode, world=world, params=params,
                              profile=profile, start=start, log_dir=log_dir, log_level=log_level))
    code = 0
    try:
        stack.start()
        stack.wait_ready()
        click.echo(f"ready: router on {stack.endpoint}; sim ({mode}), detector, controller alive "
                   f"(robot {robot}); logs in {stack.log_dir}. Ctrl-C stops all.")
        sys.stdout.flush()
        while not stop.wait(0.2):
            dead = stack.dead()
            if dead is not None:
                click.echo(f"ibvs: error: {stack.death_report(dead)}", err=True)
                code = 1
                break
    except StackError as exc:
        click.echo(f"ibvs: error: {exc}", err=True)
        code = 1
    finally:
        codes = stack.stop()
        click.echo("stopped: " + ", ".join(f"{k} ({v})" for k, v in codes.items())
                   + f"; logs kept in {stack.log_dir}", err=True)
    sys.exit(code)


def default_log_dir() -> Path:
    """A new folder per run that outlives the run: the logs are there to read after a stop or a crash."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(tempfile.mkdtemp(prefix=f"ibvs-up-{stamp}-"))
