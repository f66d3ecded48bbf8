"""``ibvs credentials``: the credentials of a ``docker compose up`` (the compose file's one-shot
``credentials`` service; services/common/compose_credentials.py, docs/docker.md)."""

from __future__ import annotations

from pathlib import Path

import click

from services.common.cli_errors import CliError
from services.common.logs import setup_logging


@click.command("credentials")
@click.option("--publish", "endpoint", required=True, metavar="ENDPOINT",
              help="The router's endpoint as the host's tools reach it (tcp/127.0.0.1:PORT): names "
                   "the folder and the link they follow.")
@click.option("--owner-of", "top", required=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="The bind-mounted host folder (the host user's XDG_RUNTIME_DIR or HOME): its owner "
                   "gets the folders and the tools credential.")
@click.option("--insecure", is_flag=True, envvar="IBVS_INSECURE",
              help="The old open bus: service files with no credentials, no link (env IBVS_INSECURE).")
@click.option("--log-level", envvar="IBVS_LOG_LEVEL", default="INFO", show_default=True)
def command(endpoint: str, top: Path, insecure: bool, log_level: str) -> None:
    """Make (once) or keep the credentials of a compose run: one file per container, each readable
    by that container's uid only, and the tools' link under the host user's runtime folder."""
    from services.common.compose_credentials import compose_credentials
    from services.common.credentials import runtime_root

    setup_logging(log_level, "credentials")
    root = runtime_root()
    if top.resolve() not in (root.resolve(), *root.resolve().parents):
        raise CliError(f"the runtime folder {root} is not under --owner-of {top}: set XDG_RUNTIME_DIR "
                       f"or HOME below it")
    try:
        compose_credentials(root, endpoint, top, insecure=insecure)
    except OSError as exc:
        raise CliError(f"credentials under {root}: {exc}") from None
