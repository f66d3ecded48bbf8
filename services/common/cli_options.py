"""Options every ``ibvs`` command takes: ``--robot``, ``--endpoint``, ``--zenoh-config``, ``--log-level``."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import click

from services.common.bus import DEFAULT_ENDPOINT, ENV_ENDPOINT, ENV_ROBOT, ENV_ZENOH_CONFIG, BusSettings


def bus_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """Adds the bus options; the command receives ``settings: BusSettings`` instead of them."""
    import functools

    @click.option("--robot", envvar=ENV_ROBOT, default="uav", show_default=True,
                  help=f"Robot namespace: keys live under ibvs/<robot> (env {ENV_ROBOT}).")
    @click.option("--endpoint", envvar=ENV_ENDPOINT, default=DEFAULT_ENDPOINT, show_default=True,
                  help=f"Zenoh router endpoint (env {ENV_ENDPOINT}).")
    @click.option("--zenoh-config", "zenoh_config", envvar=ENV_ZENOH_CONFIG, default=None,
                  type=click.Path(dir_okay=False), help=f"Zenoh config file (env {ENV_ZENOH_CONFIG}).")
    @click.option("--log-level", envvar="IBVS_LOG_LEVEL", default="INFO", show_default=True,
                  type=click.Choice(["DEBUG", "INFO", "WARNING", "ERROR"], case_sensitive=False))
    @functools.wraps(f)
    def wrapper(*args: Any, robot: str, endpoint: str, zenoh_config: str | None, log_level: str,
                **kwargs: Any) -> Any:
        from services.common.logs import setup_logging

        setup_logging(log_level, f.__name__)
        try:
            settings = BusSettings.from_env(robot=robot, endpoint=endpoint, config_file=zenoh_config)
        except ValueError as exc:
            raise click.BadParameter(str(exc)) from None
        return f(*args, settings=settings, **kwargs)

    return wrapper


def requester_name(tool: str) -> str:
    """Who asks, for the servers' logs (``ParamsRequest.requester``): 'TOOL@HOST:PID', at most 64."""
    import os
    import socket

    return f"{tool}@{socket.gethostname()}:{os.getpid()}"[:64]


def profile_option(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    """``--profile``: a built-in profile name or a profile YAML file (made absolute: the services
    may run elsewhere); a clear usage error otherwise."""
    if value is None:
        return None

    from services.controller.params import ParamError, load_file, profile_path

    try:
        p = profile_path(value)
        load_file(p)  # a bad file fails here with the reason, not in the controller's log
    except ParamError as exc:
        raise click.BadParameter(str(exc)) from None
    return str(p.resolve()) if value.endswith((".yaml", ".yml")) or "/" in value else value

