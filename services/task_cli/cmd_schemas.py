"""``ibvs schemas --out DIR``: JSON Schema of every wire message, for clients in other languages."""

from __future__ import annotations

import json
from pathlib import Path

import click

from schemas import ALL_MESSAGES
from schemas.tools import TOOL_REPORTS


def write_schemas(out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    # the wire messages, plus the two `ibvs` reports that are not one (keys, hz)
    for model in (*ALL_MESSAGES, *TOOL_REPORTS):
        p = out / f"{model.__name__}.schema.json"
        schema = model.model_json_schema()
        if model in TOOL_REPORTS:
            schema["description"] = (schema.get("description") or "").strip() + (
                "\n\nNot on the bus: printed by the ibvs command with --json.")
        else:
            schema["description"] = (schema.get("description") or "").strip() + (
                "\n\nEncoding on the wire: msgpack map of these fields (bytes as msgpack bin).")
        p.write_text(json.dumps(schema, indent=2) + "\n")
        paths.append(p)
    return paths


@click.command("schemas")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Directory to write <Message>.schema.json files into.")
def command(out: Path) -> None:
    """Write the JSON Schema of every message."""
    paths = write_schemas(out)
    click.echo(f"wrote {len(paths)} schemas to {out}")
