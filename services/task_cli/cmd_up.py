"""``ibvs up``: the whole stack on this machine, supervised, stopped by one Ctrl-C.

``--driver`` picks the robot (services/robot/drivers.py: the sim by default, or a real camera,
...); options ``ibvs up`` does not know itself go to that driver (``ibvs up --driver camera
--source clip.mp4 --calibration cam.yaml``). ``--services`` starts a subset, e.g. the detector and
the controller against a robot started elsewhere."""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from pathlib import Path

import click

from services.common.bus import DEFAULT_ENDPOINT, ENV_ENDPOINT, ENV_ROBOT
from services.common.logs import setup_logging
from services.common.signals import StopOnSignals
from services.controller.cli import profile_option
from services.controller.params import profile_names
from services.task_cli.stack import Stack, StackConfig, StackError
from services.task_cli.supervisor import RestartPolicy


class _PluginsHelp(click.Command):
    """``ibvs up --help`` ends with what the registries hold, installed plug-ins included
    (listed when help is asked for: the registries are not loaded to start the stack)."""

    def format_epilog(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        super().format_epilog(ctx, formatter)
        from services.controller.featureset import feature_set_names
        from services.controller.laws import law_names
        from services.detector import backends

        with formatter.section("Registered (built in and plug-ins, docs/architecture.md)"):
            formatter.write_dl([("feature sets", ", ".join(feature_set_names())),
                                ("control laws", ", ".join(law_names()) + " (parameter law)"),
                                ("detector backends", ", ".join(backends.names()))])


def _driver_names() -> list[str]:
    from services.robot.drivers import drivers

    return sorted(drivers())


def _driver_help() -> str:
    from services.robot.drivers import drivers

    return "The robot: " + "; ".join(f"{d.name}: {d.summary}" for d in drivers().values()) + "."


def parse_services(text: str) -> tuple[str, ...]:
    """``robot,detector,controller`` (any subset, in the stack's order)."""
    from services.task_cli.stack import SERVICES

    names = tuple(p.strip() for p in text.split(",") if p.strip())
    bad = [n for n in names if n not in SERVICES]
    if bad or not names:
        raise click.BadParameter(f"{', '.join(bad) or text!r}: expected a comma-separated subset of "
                                 f"{', '.join(SERVICES)}", param_hint="--services")
    return tuple(s for s in SERVICES if s in names)


@click.command("up", cls=_PluginsHelp, context_settings={"ignore_unknown_options": True})
@click.option("--driver", type=click.Choice(_driver_names()), default="sim", show_default=True,
              help=_driver_help())
@click.option("--services", "services", default="robot,detector,controller", show_default=True,
              help="Which to start: a subset, e.g. detector,controller against a robot started elsewhere.")
@click.option("--mode", type=click.Choice(["realtime", "lockstep"]), default="realtime", show_default=True,
              help="Simulator clock: paced to the wall clock, or one frame per answered command.")
@click.option("--world", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="World YAML (default: the packaged world).")
@click.option("--params", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Controller parameters YAML.")
@click.option("--profile", default=None, callback=profile_option,
              help=f"Controller parameter profile: {', '.join(profile_names())} or a profile YAML file "
                   "(e.g. from `ibvs tune`).")
@click.option("--start", "start", metavar="X,Y,Z,YAW_DEG", help="Robot start pose in the world.")
@click.option("--robot", envvar=ENV_ROBOT, default="uav", show_default=True,
              help="Robot namespace: keys live under ibvs/<robot> (which robot: --driver).")
@click.option("--endpoint", envvar=ENV_ENDPOINT, default=DEFAULT_ENDPOINT, show_default=True,
              help="Where the router listens (port 0: any free port).")
@click.option("--log-dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write each service's log here (<service>.log; default: a new folder "
                   "ibvs-up-<date>-<time>-* in the temporary directory). Kept after the stop.")
@click.option("--log-level", default="INFO", show_default=True)
@click.option("--role", type=click.Choice(["onboard", "ground"]), default=None,
              help="Split deployment (docs/deploy.md). onboard: router + services, the router also "
                   "listening for the ground on --link (TLS); ground: a router only, connected to the "
                   "onboard --link, for the operator's tools. Both authenticate and apply the ACL.")
@click.option("--secrets", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="This host's folder made by `ibvs certs` (OUT/onboard or OUT/ground).")
@click.option("--link", metavar="tls/HOST:PORT", default=None,
              help="The host-to-host TLS endpoint [default: tls/127.0.0.1:7448].")
@click.option("--join", "join", metavar="ENDPOINT", default=None,
              help="Start no router: the services join the router at ENDPOINT.")
@click.option("--robots", type=click.IntRange(1, 64), default=1, show_default=True,
              help="A fleet on one router: robots <robot>0..<robot>N-1, each its own services, "
                   "namespace ibvs/<robot>N and tag (id N).")
@click.option("--zenoh-config", "zenoh_config", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              default=None, help="Client config of the services (credentials), e.g. with --join.")
@click.option("--supersample", type=click.IntRange(1, 4), default=None,
              help="The sim camera integrates each pixel over SxS points (`ibvs sim --supersample`; "
                   "default 2, around the tags); 1 is GL's point sampling.")
@click.option("--dry-run", is_flag=True,
              help="The controller servos goals open loop without a vehicle (`ibvs controller --dry-run`).")
@click.option("--restart", "restart", type=click.Choice(["on-failure", "never"]), default="on-failure",
              show_default=True,
              help="on-failure: a service that exits is started again (backoff 0.5 s doubling to 8 s); "
                   "5 exits within 60 s, or 3 in a row before it became ready, and it is given up and "
                   "reported; the router and the other services stay up. never: the first exit stops "
                   "everything (fail-fast).")
@click.option("--insecure", is_flag=True,
              help="The old open bus: no credentials, no access list; any local user or process may "
                   "send goals and put cmd_vel (default: closed, credentials made for this run).")
@click.argument("driver_args", nargs=-1, type=click.UNPROCESSED)
def command(driver: str, services: str, driver_args: tuple[str, ...], mode: str, world: Path | None,
            params: Path | None, profile: str | None, start: str | None,
            robot: str, endpoint: str, log_dir: Path | None, log_level: str, role: str | None,
            secrets: Path | None, link: str | None, join: str | None, robots: int,
            zenoh_config: Path | None, supersample: int | None, dry_run: bool, restart: str,
            insecure: bool) -> None:
    """Start router + robot + detector + controller; Ctrl-C or SIGTERM stops them all.

    Options not listed here go to the robot's driver (e.g. `--source`, `--calibration` of
    `--driver camera`; see `ibvs <driver> --help`)."""
    setup_logging(log_level, "up")
    parts = parse_services(services)
    if role is not None and secrets is None:
        raise click.UsageError(f"--role {role} needs --secrets DIR/{role} (make them with `ibvs certs`)")
    if role == "ground" and join is not None:
        raise click.UsageError("--role ground runs a router only: --join makes no sense with it")
    if role is not None and join is None:
        link = link or "tls/127.0.0.1:7448"
    if start is not None:
        from services.task_cli.cmd_sim_tools import parse_pose4

        parse_pose4(start)  # fail early, with one line
    if insecure and (role is not None or zenoh_config is not None):
        raise click.UsageError("--insecure opens the bus: it makes no sense with --role or --zenoh-config")
    if insecure:
        click.echo("ibvs: warning: --insecure: the bus is open to every local user and process "
                   "(no credentials, no access list)", err=True)
    if log_dir is None:
        log_dir = default_log_dir()
    stop = threading.Event()
    StopOnSignals(stop).install()  # SIGINT/SIGTERM: no lock taken in a signal handler (signals.py)
    stack = Stack(StackConfig(endpoint=join or endpoint, robot=robot, mode=mode, world=world, params=params,
                              profile=profile, start=start, log_dir=log_dir, log_level=log_level,
                              role=role, secrets=secrets, link=link, start_router=join is None,
                              robots=robots, zenoh_config=zenoh_config, driver=driver, services=parts,
                              restart=RestartPolicy(mode=restart),  # type: ignore[arg-type]
                              insecure=insecure,
                              controller_args=("--dry-run",) if dry_run else (),
                              driver_args=(("--supersample", str(supersample)) if supersample else ())
                              + tuple(driver_args)))
    code = 0
    try:
        stack.start()
        stack.wait_ready()
        click.echo(ready_line(stack, mode))
        sys.stdout.flush()
        link_log = LinkLog(stack) if role is not None and join is None else None
        while not stop.wait(0.2):
            if link_log is not None:
                link_log.echo_new()
            echo_supervisor(stack)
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


def echo_supervisor(stack: Stack) -> None:
    """A service given up, as an error line (exits and restarts are in the supervisor's log lines)."""
    sup = stack.supervisor
    while sup is not None and not sup.events.empty():
        ev = sup.events.get_nowait()
        if ev.kind == "given-up":
            click.echo(f"ibvs: error: {ev.text}", err=True)


def ready_line(stack: Stack, mode: str) -> str:
    c = stack.config
    router = f"router on {stack.endpoint}" if c.start_router else f"joined {stack.endpoint}"
    if c.role is not None and c.start_router:
        router += f" ({c.role}, link {c.link}: " + ("listening" if c.role == "onboard" else "dialing") + ")"
    # after the endpoint's ";": scripts read "router on <endpoint>;"
    bus = (f"; bus closed: credentials in {stack.credentials.folder}" if stack.credentials is not None
           else "; bus INSECURE: open to every local user" if c.insecure else "")
    if not stack.service_names:
        return f"ready: {router}{bus}; tools attach here. logs in {stack.log_dir}. Ctrl-C stops it."
    robots = ", ".join(stack.robot_names)
    names = [f"{c.driver} robot ({mode})" if s == "robot" else s for s in stack.service_names]
    return (f"ready: {router}{bus}; {', '.join(names)} alive (robot{'s' if c.robots > 1 else ''} "
            f"{robots}); logs in {stack.log_dir}. Ctrl-C stops all.")


def default_log_dir() -> Path:
    """A new folder per run that outlives the run: the logs are there to read after a stop or a crash."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(tempfile.mkdtemp(prefix=f"ibvs-up-{stamp}-"))


class LinkLog:
    """Echoes the router's "link up" / "link down" lines (services/common/router.py) as they come,
    so that the operator sees the radio link's state in the `ibvs up` console."""

    def __init__(self, stack: Stack) -> None:
        self.path = stack.child("router").log_path
        self.offset = 0

    def echo_new(self) -> None:
        try:
            with self.path.open("rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return
        end = data.rfind(b"\n") + 1  # whole lines only
        self.offset += end
        for line in data[:end].decode(errors="replace").splitlines():
            if "link up" in line or "link down" in line:
                click.echo(line.split("ibvs.router: ", 1)[-1], err="link down" in line)
                sys.stdout.flush()
