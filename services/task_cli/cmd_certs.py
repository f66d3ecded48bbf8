"""``ibvs certs``: the TLS certificates and passwords of a split deployment (docs/deploy.md)."""

from __future__ import annotations

from pathlib import Path

import click

from services.common.cli_errors import CliError


@click.command("certs")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), required=True,
              help="Folder to write: OUT/onboard and OUT/ground go to the two hosts, OUT/ca.key to neither.")
@click.option("--host", "hosts", multiple=True, metavar="ADDRESS",
              help="Address or DNS name the ground dials to reach the onboard link (repeatable; "
                   "default 127.0.0.1 and localhost). The onboard certificate names each.")
@click.option("--days", type=int, default=365, show_default=True, help="Certificate validity.")
@click.option("--force", is_flag=True, help="Replace the secrets already in OUT.")
def command(out: Path, hosts: tuple[str, ...], days: int, force: bool) -> None:
    """Make a CA, the onboard link's TLS certificate and a password per user."""
    from services.common.certs import DEFAULT_HOSTS, make_secrets

    try:
        make_secrets(out, hosts or DEFAULT_HOSTS, days=days, force=force)
    except (FileExistsError, ValueError) as exc:
        raise CliError(str(exc)) from None
    click.echo(f"secrets in {out}: copy {out / 'onboard'} to the onboard host and {out / 'ground'} "
               f"to the ground station; keep {out / 'ca.key'} off both. Certificate names: "
               f"{', '.join(hosts or DEFAULT_HOSTS)}.")
