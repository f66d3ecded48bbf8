"""``ibvs controller [--params FILE | --profile default|thesis]``."""

from __future__ import annotations

import logging

import click

from services.common.bus import BusSettings, Node
from services.common.cli_options import bus_options

from .params import ParamError, Params, load_file, profile_path

log = logging.getLogger("ibvs.controller")


@click.command("controller")
@click.option("--params", "params_file", type=click.Path(dir_okay=False, exists=True), default=None,
              help="Parameter YAML (flat keys as in the thesis' params.yaml); overrides --profile.")
@click.option("--profile", default="default", show_default=True,
              help="Built-in parameter profile: default (tuned, thesis caps), thesis (the thesis' "
                   "values) or fast (1 m/s); or a profile YAML file (e.g. from `ibvs tune`).")
@click.option("--dry-run", is_flag=True,
              help="Servo goals open loop without a vehicle (a camera alone, `ibvs replay`): cmd_vel is "
                   "published, nothing obeys it. Without it, a goal whose vehicle sends no imu while "
                   "tags arrive is ABORTED after stale_timeout, naming the vehicle.")
@click.option("--ignore-distortion", is_flag=True, default=False,
              help="Take the camera for a pinhole whatever camera/info says about its lens (for "
                   "side-by-side comparisons: wrong for a real lens).")
@bus_options
def command(params_file: str | None, profile: str, dry_run: bool, ignore_distortion: bool,
            settings: BusSettings) -> None:
    """IBVS action server: tags -> cmd_vel, goal protocol on servo/*, parameters on servo/params.

    Environment overrides: IBVS_CTRL_<KEY> (key upper-cased, '/' -> '_'), e.g. IBVS_CTRL_K_P=1.2.
    """
    try:
        params = Params.load(params_file, profile=profile)
    except ParamError as exc:
        raise click.BadParameter(str(exc)) from None
    from .server import ControllerService, another_controller

    with Node("controller", settings) as node:
        if another_controller(node):
            # not answering goals beside the first one, nor commanding the robot
            raise click.ClickException(
                f"a controller is already running for robot {settings.robot!r} (its liveliness token "
                f"{node.keys.alive('controller')} is up): not starting a second one")
        service = ControllerService(node, params, dry_run=dry_run, ignore_distortion=ignore_distortion)
        if dry_run:
            log.warning("dry run: goals servo open loop; no vehicle needs to obey cmd_vel")
        service.run()
        if service.outranked_by is not None:
            raise click.ClickException(
                f"another controller for robot {settings.robot!r} started first (commander "
                f"{service.outranked_by}) and commands the robot: this one stopped")
    log.info("controller stopped")


def profile_option(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """``--profile``: a built-in profile name or a profile YAML file (made absolute: the services
    may run elsewhere); a clear usage error otherwise."""
    if value is None:
        return None

    try:
        p = profile_path(value)
        load_file(p)  # a bad file fails here with the reason, not in the controller's log
    except ParamError as exc:
        raise click.BadParameter(str(exc)) from None
    return str(p.resolve()) if value.endswith((".yaml", ".yml")) or "/" in value else value
