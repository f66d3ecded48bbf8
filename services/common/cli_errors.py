"""Exit codes of the ``ibvs`` command and the one-line error that goes with them (here, not in
services.task_cli: the services' own sub-commands, e.g. ``ibvs detector``, use them too)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import click

from services.common.bus import CallError

EXIT_SUCCEEDED = 0
EXIT_USAGE = 2
EXIT_REJECTED = 3
EXIT_ABORTED = 4
EXIT_PREEMPTED = 5
EXIT_CANCELED = 6
EXIT_NO_SERVER = 7  # no server / server lost / timed out / router unreachable

STATUS_EXIT = {
    "SUCCEEDED": EXIT_SUCCEEDED,
    "REJECTED": EXIT_REJECTED,
    "ABORTED": EXIT_ABORTED,
    "PREEMPTED": EXIT_PREEMPTED,
    "CANCELED": EXIT_CANCELED,
}

EXIT_CODES_HELP = (
    "Exit codes: 0 SUCCEEDED, 2 usage error, 3 REJECTED, 4 ABORTED, 5 PREEMPTED, 6 CANCELED, "
    "7 no server / server lost / timed out."
)


class CliError(click.ClickException):
    """One clear line on stderr (``ibvs: error: ...``) and a chosen exit code, no traceback."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code

    def show(self, file=None) -> None:  # noqa: ANN001 - click's signature
        click.echo(f"ibvs: error: {self.format_message()}", err=True)


# What every command that cannot reach the stack adds to its one line (exit 7).
NO_SERVER_HINT = ("start the stack with `ibvs up`, or point --endpoint / --robot "
                  "(IBVS_ENDPOINT, IBVS_ROBOT) at it")


class NoServer(CliError):
    """The stack (router, or the service a command needs) is not there: exit 7, the same hint
    from every command."""

    def __init__(self, message: str) -> None:
        if NO_SERVER_HINT not in message:
            message = f"{message} ({NO_SERVER_HINT})"
        super().__init__(message, EXIT_NO_SERVER)


@contextmanager
def controller_call(key: str, exit_code: int = 1) -> Iterator[None]:
    """A query to the controller's ``key``: no reply -> :class:`NoServer` (exit 7, the hint); an
    error reply -> :class:`CliError` with the controller's reason and ``exit_code``."""
    try:
        yield
    except CallError as exc:
        if exc.no_server:
            raise NoServer(f"no reply on {key}: is `ibvs controller` running?") from None
        raise CliError(f"{key}: {exc.reason}", exit_code) from None
