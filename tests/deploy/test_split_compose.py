"""deploy/compose.onboard.yml and deploy/compose.ground.yml (the compose equivalent of
`ibvs up --role onboard|ground`), checked without a Docker engine: against the Compose
specification's schema; every command, after interpolation, parses with the `ibvs` CLI's own
parser down to the sub-command; the files named under /secrets are in the folder `ibvs certs`
makes for that host; the ground's router and the onboard services are published on nothing but
what the recipe says (loopback by default)."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path
from typing import Any

import click
import pytest
import yaml
from ibvs_testing import REPO, shared_path

from services.common.certs import make_secrets
from services.common.security import HostSecrets
from services.task_cli import cli

FILES = {"onboard": REPO / "deploy" / "compose.onboard.yml", "ground": REPO / "deploy" / "compose.ground.yml"}
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::([-?])([^}]*))?\}")


def interpolate(node: Any, env: dict[str, str]) -> Any:
    """Compose's ${VAR}, ${VAR:-default}, ${VAR:?error} (the only forms these files use)."""
    if isinstance(node, dict):
        return {k: interpolate(v, env) for k, v in node.items()}
    if isinstance(node, list):
        return [interpolate(v, env) for v in node]
    if not isinstance(node, str):
        return node

    def one(m: re.Match) -> str:
        name, op, arg = m.groups()
        if env.get(name):
            return env[name]
        if op == "-":
            return arg
        raise ValueError(f"required variable {name}: {arg}")

    return _VAR.sub(one, node)


def parse(args: list[str]) -> list[str]:
    """`ibvs ARGS` through the CLI's click parser, sub-command by sub-command (values converted)."""
    ctx = cli.main.make_context("ibvs", list(args), resilient_parsing=False)
    path, cmd = ["ibvs"], ctx.command
    while isinstance(cmd, click.Group):
        prot = ctx._protected_args if hasattr(ctx, "_protected_args") else ctx.protected_args
        rest = [*prot, *ctx.args]
        sub = cmd.get_command(ctx, rest[0])
        assert sub is not None, rest
        path.append(rest[0])
        ctx = sub.make_context(rest[0], rest[1:], parent=ctx, resilient_parsing=False)
        cmd = sub
    return path


@pytest.fixture(scope="module")
def secrets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_secrets(tmp_path_factory.mktemp("secrets"), ("10.0.0.1",))


def load(host: str, secrets: Path) -> dict[str, Any]:
    env = {"IBVS_SECRETS": str(secrets / host), "IBVS_ONBOARD_ADDR": "10.0.0.1"}
    return interpolate(yaml.safe_load(FILES[host].read_text()), env)


@pytest.mark.parametrize("host", ["onboard", "ground"])
def test_validates_against_the_compose_spec(host: str) -> None:
    import jsonschema

    schema = json.loads(shared_path("compose-spec", "compose-spec.json").read_text())
    errors = list(jsonschema.Draft7Validator(schema).iter_errors(yaml.safe_load(FILES[host].read_text())))
    assert not errors, [e.message for e in errors]


@pytest.mark.parametrize("host", ["onboard", "ground"])
def test_secrets_are_required(host: str) -> None:
    with pytest.raises(ValueError, match="IBVS_SECRETS"):
        interpolate(yaml.safe_load(FILES[host].read_text()), {"IBVS_ONBOARD_ADDR": "10.0.0.1"})


@pytest.mark.parametrize("host", ["onboard", "ground"])
def test_commands_parse_and_name_existing_secrets(host: str, secrets: Path) -> None:
    doc = load(host, secrets)
    for name, svc in doc["services"].items():
        mounts = {v.split(":")[1]: v.split(":")[0] for v in svc.get("volumes", [])}
        assert mounts.get("/secrets") == str(secrets / host), name
        args = [a.replace("/secrets", str(secrets / host)) for a in shlex.split(svc["command"])]
        path = parse(args)
        assert path[1] in ("router", "sim", "detector", "controller", "task"), path
        if path[1] == "router":
            i = args.index("--role")
            assert args[i + 1] == host
            HostSecrets.load(host, args[args.index("--secrets") + 1])  # every file it reads is there
            assert args[args.index("--link") + 1].startswith("tls/")
        env = svc.get("environment", {})
        if "ZENOH_CONFIG" in env:
            assert Path(env["ZENOH_CONFIG"].replace("/secrets", str(secrets / host))).is_file(), name
            assert env["IBVS_ENDPOINT"] == "tcp/router:7447"


def test_published_ports() -> None:
    raw = {h: yaml.safe_load(p.read_text()) for h, p in FILES.items()}
    env = {"IBVS_SECRETS": "/s", "IBVS_ONBOARD_ADDR": "10.0.0.1"}
    onboard, ground = (interpolate(raw[h], env) for h in ("onboard", "ground"))
    # onboard: the TLS link only (loopback unless IBVS_LINK_ADDR names the radio address)
    assert [p for s in onboard["services"].values() for p in s.get("ports", [])] == ["127.0.0.1:7448:7448"]
    # ground: the router for this host's tools, on loopback
    assert [p for s in ground["services"].values() for p in s.get("ports", [])] == ["127.0.0.1:7447:7447"]
