"""``ibvs``: one console script, one sub-command per job.

Sub-commands live next to the code they drive and are imported only when used (fast ``--help``,
and a service's dependencies are not loaded by another's command). The table below is the one
place that names them.
"""

from __future__ import annotations

import importlib
import os
import sys

import click

# name -> "module:attribute" of a click command
COMMANDS: dict[str, str] = {
    "router": "services.task_cli.cmd_router:command",
    "schemas": "services.task_cli.cmd_schemas:command",
    "sim": "services.sim.cli:command",
    "vehicle": "services.mavlink.cli:command",
    "camera": "services.camera.cli:command",
    "replay": "services.task_cli.cmd_replay:command",
    "detector": "services.detector.cli:command",
    "controller": "services.controller.cli:command",
    "tags": "services.detector.cli:tags_command",
    "task": "services.task_cli.cmd_task:command",
    "reset": "services.task_cli.cmd_sim_tools:reset_command",
    "state": "services.task_cli.cmd_sim_tools:state_command",
    "world": "services.task_cli.cmd_sim_tools:world_command",
    "up": "services.task_cli.cmd_up:command",
    "certs": "services.task_cli.cmd_certs:command",
    "credentials": "services.task_cli.cmd_credentials:command",  # docker-compose.yml's init service
    "demo": "services.task_cli.cmd_demo:command",
    "record": "services.task_cli.cmd_record:record_command",
    "export": "services.task_cli.cmd_record:export_command",
    "plot": "services.task_cli.cmd_record:plot_command",
    # introspection, like ros2 topic/param (issue 13)
    "keys": "services.task_cli.cmd_keys:command",
    "echo": "services.task_cli.cmd_echo:command",
    "hz": "services.task_cli.cmd_hz:command",
    "params": "services.task_cli.cmd_params:command",
    "diag": "services.task_cli.cmd_diag:command",
    "health": "services.task_cli.cmd_health:command",
    "view": "services.view.cli:command",
    "foxglove": "services.task_cli.cmd_foxglove:command",
    # many flights on Ray (issue 25)
    "sweep": "services.task_cli.sweep.cli:sweep_command",
    "tune": "services.task_cli.sweep.cli:tune_command",
    "ros2": "services.ros2.cli:command",  # issue 22: runs under .venv-ros2
    "ros2-robot": "services.ros2.cli:robot_command",  # `ibvs up --driver ros2`
}


class LazyGroup(click.Group):
    """A group whose commands are imported on first use (click's documented lazy pattern)."""

    def __init__(self, *args: object, lazy: dict[str, str], **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.lazy = dict(lazy)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self.lazy:
            mod_name, attr = self.lazy[cmd_name].split(":")
            try:
                mod = importlib.import_module(mod_name)
            except ModuleNotFoundError as exc:
                if exc.name and mod_name.startswith(exc.name):
                    return None  # that service is not built (yet)
                raise
            return getattr(mod, attr, None)
        return super().get_command(ctx, cmd_name)


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="aerial-ibvs")
def main() -> None:
    """aerial-ibvs: image-based visual servoing of a quadrotor over AprilTags, on zenoh.

    \b
    Exit codes of `ibvs task send`: 0 SUCCEEDED, 2 usage error, 3 REJECTED, 4 ABORTED,
    5 PREEMPTED, 6 CANCELED, 7 no server / server lost / timed out.
    """


def run(argv: list[str] | None = None) -> None:
    """Console entry point: usage errors and failures are ONE line on stderr, never a traceback
    (set IBVS_TRACEBACK=1 to see it)."""
    try:
        rv = main.main(args=argv, prog_name="ibvs", standalone_mode=False)
    except click.UsageError as exc:
        where = f" (see `{exc.ctx.command_path} --help`)" if exc.ctx is not None else ""
        click.echo(f"ibvs: error: {exc.format_message()}{where}", err=True)
        sys.exit(2)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except click.Abort:
        click.echo("ibvs: aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as exc:
        if os.environ.get("IBVS_TRACEBACK"):
            raise
        click.echo(f"ibvs: internal error: {type(exc).__name__}: {exc} (IBVS_TRACEBACK=1 for details)",
                   err=True)
        sys.exit(1)
    sys.exit(rv if isinstance(rv, int) else 0)


if __name__ == "__main__":
    run()
