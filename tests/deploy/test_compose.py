"""docker-compose.yml, Dockerfile, .dockerignore and the image entrypoint, checked without a Docker engine.

- the compose file validates against the Compose specification's JSON schema (../shared/compose-spec);
- every service command, after compose's variable interpolation (defaults, and again with every
  optional setting given), parses with the `ibvs` CLI's own click parser, down to the sub-command,
  values converted (a bad option or value fails); files named on /config resolve through the
  service's bind mount;
- every `environment:` key is one the project's code (or, for MUJOCO_GL, MuJoCo) reads;
- the router runs the zenoh the project pins (no eclipse/zenoh image of another version);
- the Dockerfile installs the rendering packages from deploy/apt-packages.txt, the list the
  Makefile (hence .ci/run) installs; what it COPYs is in the build context (.dockerignore);
- the entrypoint script drops a leading `ibvs` (`docker compose run --rm task ibvs task send ...`);
- `ibvs health`, the services' health check, against a local router.

The live stack (build, up, flights, faults, down) is tests/deploy/test_compose_live.py.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import re
import shlex
import shutil
import socket
import stat
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import click
import pytest
import yaml
from compose_testing import COMPOSE, STACK, defaults_env
from ibvs_testing import REPO, shared_path

from services.task_cli import cli

DOCKERFILE = REPO / "Dockerfile"
DOCKERIGNORE = REPO / ".dockerignore"
ENTRYPOINT = REPO / "deploy" / "docker-entrypoint.sh"
APT_LIST = REPO / "deploy" / "apt-packages.txt"
DOCS = REPO / "docs" / "docker.md"
INIT = "credentials"  # the one-shot service that makes the run's credentials

# Environment variables read by a dependency rather than by our code: name -> (package, file in it).
# ("", the module itself): HOME, for Path.home() in runtime_root() (the credentials service).
THIRD_PARTY_ENV = {"MUJOCO_GL": ("mujoco", "rendering/classic/gl_context.py"), "HOME": ("posixpath", "")}

# Every optional setting given (values a user could really set); the files are created in a
# temporary IBVS_CONFIG_DIR so that `click.Path(exists=True)` options see real files.
FULL_SETTINGS = {
    "IBVS_ROBOT": "uav2",
    "IBVS_LOG_LEVEL": "DEBUG",
    "IBVS_SIM_MODE": "lockstep",
    "IBVS_WORLD": "world.yaml",
    "IBVS_START": "-0.9,-0.5,2.0,18",
    "IBVS_PARAMS": "params.yaml",
    "IBVS_PROFILE": "thesis",
    "IBVS_TAG_FAMILY": "36h11",
    "IBVS_ROUTER_PORT": "17447",
    "IBVS_SIM_ARGS": "--noise 0.1 --wind 0.5,0 --hide-tag 0:5:6",
    "IBVS_MUJOCO_GL": "egl",
    "IBVS_IMAGE": "registry.example.org/aerial-ibvs:0.1.0",
    "IBVS_BASE_IMAGE": "aerial-ibvs-base:bookworm-standin",
}


# -- compose interpolation (https://docs.docker.com/reference/compose-file/interpolation/) -------

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class Interpolation:
    """Compose's `${VAR}`, `$VAR`, `${VAR:-d}`, `${VAR-d}`, `${VAR:+r}`, `${VAR+r}`, `${VAR:?e}`,
    `${VAR?e}` (nested) and `$$`. `unset` collects variables used without a default (compose warns
    and substitutes ""): the file must have none."""

    def __init__(self, env: Mapping[str, str]) -> None:
        self.env = dict(env)
        self.unset: set[str] = set()
        self.used: set[str] = set()

    def __call__(self, s: str) -> str:
        out, i = [], 0
        while i < len(s):
            if s.startswith("$$", i):
                out.append("$")
                i += 2
            elif s.startswith("${", i):
                depth, j = 1, i + 2
                while depth:
                    if j >= len(s):
                        raise ValueError(f"unclosed ${{ in {s!r}")
                    if s.startswith("${", j):
                        depth, j = depth + 1, j + 2
                        continue
                    if s[j] == "}":
                        depth -= 1
                    j += 1
                out.append(self._braced(s[i + 2:j - 1]))
                i = j
            elif s[i] == "$" and (m := _NAME.match(s, i + 1)):
                out.append(self._value(m.group(), None))
                i = m.end()
            else:
                out.append(s[i])
                i += 1
        return "".join(out)

    def _value(self, name: str, default: str | None) -> str:
        self.used.add(name)
        if name not in self.env and default is None:
            self.unset.add(name)
        return self.env.get(name, "")

    def _braced(self, body: str) -> str:
        m = _NAME.match(body)
        if not m:
            raise ValueError(f"bad variable ${{{body}}}")
        name, rest = m.group(), body[m.end():]
        self.used.add(name)
        val = self.env.get(name)
        if rest == "":
            return self._value(name, None)
        for op in (":-", "-", ":+", "+", ":?", "?"):
            if rest.startswith(op):
                arg = rest[len(op):]
                break
        else:
            raise ValueError(f"unsupported interpolation ${{{body}}}")
        present = val is not None and (val != "" or ":" not in op)
        if op in (":-", "-"):
            return val if present else self(arg)  # type: ignore[return-value]
        if op in (":+", "+"):
            return self(arg) if present else ""
        if not present:
            raise ValueError(f"required variable {name}: {self(arg)}")
        return val  # type: ignore[return-value]

    def walk(self, node: Any) -> Any:
        """Interpolate every string value (not keys), as compose does."""
        if isinstance(node, dict):
            return {k: self.walk(v) for k, v in node.items()}
        if isinstance(node, list):
            return [self.walk(v) for v in node]
        if isinstance(node, str):
            return self(node)
        return node


def raw_compose() -> dict[str, Any]:
    return yaml.safe_load(COMPOSE.read_text())


# Variables of the host user's shell that the file reads and the user does not set: HOME (always
# there; the default of XDG_RUNTIME_DIR) and XDG_RUNTIME_DIR (set on systemd hosts), where the
# credentials go.
HOST_ENV = ("HOME", "XDG_RUNTIME_DIR")


def compose(env: Mapping[str, str] | None = None) -> tuple[dict[str, Any], Interpolation]:
    interp = Interpolation({"HOME": str(Path.home()), **(env or {})})
    return interp.walk(raw_compose()), interp


def env_of(service: dict[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) if "=" in item else (item, "") for item in env)
    return {str(k): "" if v is None else str(v) for k, v in env.items()}


def command_args(service: dict[str, Any]) -> list[str]:
    cmd = service.get("command")
    assert cmd is not None, "every service states its command"
    return shlex.split(cmd) if isinstance(cmd, str) else [str(a) for a in cmd]


# -- the image's entrypoint and the `ibvs` parser -----------------------------------------------

def entrypoint_args(args: list[str]) -> list[str]:
    """What deploy/docker-entrypoint.sh passes to `ibvs` (the script itself is tested below)."""
    if args and args[0] == "ibvs":
        args = args[1:]
    return args or ["--help"]


def bind_mounts(service: dict[str, Any], base: Path) -> dict[str, Path]:
    """container path -> host path of the service's bind mounts (short syntax)."""
    out = {}
    for v in service.get("volumes") or []:
        assert isinstance(v, str), "volumes use the short syntax"
        parts = v.split(":")
        src, dst = parts[0], parts[1]
        assert src.startswith((".", "/")), f"{v}: only bind mounts, no named volumes"
        out[dst.rstrip("/")] = (base / src).resolve() if not src.startswith("/") else Path(src)
    return out


def to_host(args: list[str], mounts: dict[str, Path]) -> list[str]:
    """Container paths under a bind mount -> the host file (so exists=True options can check it),
    also as the value of `--opt=PATH`."""
    out = []
    for a in args:
        opt, eq, val = a.partition("=") if a.startswith("--") else ("", "", a)
        for dst, src in mounts.items():
            if val == dst or val.startswith(dst + "/"):
                val = str(src) + val[len(dst):]
        out.append(f"{opt}{eq}{val}")
    return out


def parse(args: list[str]) -> list[str]:
    """Parse `ibvs ARGS` with the CLI's click parser, sub-command by sub-command, converting every
    value (click.UsageError / BadParameter on anything wrong). Returns the command path.
    A sub-command of cli.COMMANDS whose module is not written yet -> xfail naming it."""
    ctx = cli.main.make_context("ibvs", list(args), resilient_parsing=False)
    path = ["ibvs"]
    cmd: click.Command = ctx.command
    while isinstance(cmd, click.Group):
        # click >= 8.2 keeps the sub-command's name in _protected_args (protected_args is deprecated)
        prot = ctx._protected_args if hasattr(ctx, "_protected_args") else ctx.protected_args
        rest = [*prot, *ctx.args]
        if not rest:
            raise click.UsageError(f"{' '.join(path)}: missing sub-command", ctx)
        name = rest[0]
        sub = cmd.get_command(ctx, name)
        if sub is None:
            if len(path) == 1 and name in cli.COMMANDS:
                pytest.xfail(f"`ibvs {name}` is not written yet ({cli.COMMANDS[name].split(':')[0]} "
                             "is missing): its compose command cannot be parsed")
            raise click.UsageError(f"no such command {' '.join([*path, name])!r}", ctx)
        path.append(name)
        ctx = sub.make_context(name, rest[1:], parent=ctx, resilient_parsing=False)
        cmd = sub
    return path


# -- compose file -----------------------------------------------------------------------------

def test_compose_validates_against_the_compose_spec() -> None:
    import jsonschema

    schema = json.loads(shared_path("compose-spec", "compose-spec.json").read_text())
    validator = jsonschema.Draft7Validator(schema)  # the schema is draft-07 (its README)
    for doc in (raw_compose(), compose()[0], compose(FULL_SETTINGS)[0]):  # as written and interpolated
        errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validator.iter_errors(doc)]
        assert not errors, errors


def test_schema_check_is_not_vacuous() -> None:
    import jsonschema

    schema = json.loads(shared_path("compose-spec", "compose-spec.json").read_text())
    doc, _ = compose()
    doc["services"]["sim"]["restart"] = ["unless-stopped"]
    doc["services"]["sim"]["helthcheck"] = {}
    errors = list(jsonschema.Draft7Validator(schema).iter_errors(doc))
    assert len(errors) == 2, [e.message for e in errors]


def test_every_variable_has_a_default_and_is_documented() -> None:
    _, interp = compose()
    assert not interp.unset, f"variables without a default (compose would warn): {sorted(interp.unset)}"
    docs = DOCS.read_text()
    missing = sorted(v for v in interp.used if f"`{v}`" not in docs)
    assert not missing, f"settings not in docs/docker.md's table: {missing}"


def test_no_nested_interpolation() -> None:
    """`${VAR:+... ${VAR}}`: compose interpolates the inner ${VAR} even where VAR is unset and warns
    (`The "VAR" variable is not set`), so `docker compose up` printed four warnings by default."""
    for i, line in enumerate(COMPOSE.read_text().splitlines(), 1):
        if line.lstrip().startswith("#"):
            continue
        assert not re.search(r"\$\{[^}]*\$\{", line), f"docker-compose.yml:{i}: nested interpolation: {line}"


def test_services_and_policies() -> None:
    doc, _ = compose()
    services = doc["services"]
    assert set(STACK) <= set(services)
    for name in STACK:
        s = services[name]
        # the router is never taken down by a service; a service is restarted on failure, 5 times
        assert s.get("restart") == ("unless-stopped" if name == "router" else "on-failure:5"), name
        assert "profiles" not in s, f"{name} must start with a plain `docker compose up`"
    for name, s in services.items():
        assert s.get("init") is True, f"{name}: init (tini) forwards SIGTERM and reaps children"
        if name not in ("router", INIT):
            assert s["depends_on"]["router"]["condition"] == "service_healthy", name
    # the credentials first, once: the router starts when they are made
    assert services["router"]["depends_on"] == {INIT: {"condition": "service_completed_successfully"}}
    assert services[INIT]["restart"] == "no" and "profiles" not in services[INIT]
    for name in STACK:  # each from its own liveliness token / diag reply (the router: its admin space)
        test = services[name]["healthcheck"]["test"]
        token = {"sim": "robot"}.get(name, name)  # the sim's token names its role (docs/robot.md)
        assert test[:4] == ["CMD", "ibvs", "health", token], (name, test)
        assert parse(test[2:])[1] == "health"
    # the one image, built once, used by every service
    images = {s["image"] for s in services.values()}
    assert len(images) == 1, images
    built = [n for n, s in services.items() if "build" in s]
    assert built == ["router"], built


def test_task_service_is_a_tool() -> None:
    doc, _ = compose()
    task = doc["services"]["task"]
    assert task["profiles"] == ["tools"], "not started by `docker compose up`"
    assert task.get("restart", "no") == "no"


def test_each_service_reaches_the_router_by_its_compose_hostname() -> None:
    doc, _ = compose()
    services = doc["services"]
    for name, s in services.items():
        if name in ("router", INIT):  # INIT has no network at all
            continue
        env = env_of(s)
        assert env.get("IBVS_ENDPOINT") == "tcp/router:7447", name
        assert "IBVS_ROBOT" in env, name
    # the router listens on every interface inside its container, on the port the others use
    args = command_args(services["router"])
    assert args[:1] == ["router"] and args[args.index("--endpoint") + 1] == "tcp/0.0.0.0:7447"


def test_router_port_published_on_host_loopback_only() -> None:
    doc, _ = compose()
    assert doc["services"]["router"]["ports"] == ["127.0.0.1:7447:7447"]
    for name, s in doc["services"].items():
        if name != "router":
            assert not s.get("ports"), f"{name} publishes nothing"
    doc, _ = compose({"IBVS_ROUTER_PORT": "17447"})
    assert doc["services"]["router"]["ports"] == ["127.0.0.1:17447:7447"]


def test_down_leaves_nothing_behind() -> None:
    doc, _ = compose()
    assert not doc.get("volumes"), "no named volumes (they would outlive `docker compose down`)"
    for name, net in (doc.get("networks") or {}).items():
        assert not (net or {}).get("external"), f"network {name} is external"
    for name, s in doc["services"].items():
        mounts = bind_mounts(s, REPO)  # asserts: short-syntax bind mounts only
        for v in s.get("volumes") or []:
            # but the credentials service's: it writes the run's folder into the host user's
            if name == INIT:
                assert mounts == {"/host": Path.home()}, mounts
                continue
            assert v.endswith(":ro"), f"{name}: {v} is mounted read-only"


# -- commands ---------------------------------------------------------------------------------

@pytest.mark.parametrize("service", ["credentials", "router", "sim", "detector", "controller", "task"])
def test_service_command_parses_with_defaults(service: str) -> None:
    doc, _ = compose()
    s = doc["services"][service]
    args = entrypoint_args(command_args(s))
    assert parse(to_host(args, bind_mounts(s, REPO)))[1] == args[0]


@pytest.mark.parametrize("service", ["sim", "detector", "controller"])
def test_service_command_parses_with_every_setting(service: str, tmp_path: Path) -> None:
    (tmp_path / "world.yaml").write_text((REPO / "services" / "sim" / "default_world.yaml").read_text())
    (tmp_path / "params.yaml").write_text("k/p: 0.8\n")
    doc, interp = compose({**FULL_SETTINGS, "IBVS_CONFIG_DIR": str(tmp_path)})
    s = doc["services"][service]
    args = entrypoint_args(command_args(s))
    parse(to_host(args, bind_mounts(s, REPO)))
    # every setting of this service's command line arrived on it
    raw_cmd = raw_compose()["services"][service]["command"]
    joined = " ".join(args)
    for var in re.findall(r"\$\{([A-Za-z_][A-Za-z0-9_]*)", raw_cmd):
        assert FULL_SETTINGS[var] in joined, f"{var} not on {args}"


def test_setting_values_are_ones_the_services_accept(tmp_path: Path) -> None:
    """What click's parser leaves to the command body: profile name, start pose, world and params."""
    from services.controller.params import Params, profile_path
    from services.sim.cli import parse_start
    from services.sim.world import load_world

    profile_path(FULL_SETTINGS["IBVS_PROFILE"])
    parse_start(FULL_SETTINGS["IBVS_START"])
    (tmp_path / "params.yaml").write_text("k/p: 0.8\n")
    Params.load(tmp_path / "params.yaml", profile=FULL_SETTINGS["IBVS_PROFILE"], environ={})
    load_world(REPO / "services" / "sim" / "default_world.yaml")


@pytest.mark.parametrize("line", [
    "ibvs task send --tag 0 --depth 1",  # docs/docker.md: docker compose run --rm task ibvs task send ...
    "task send --tag 0 --depth 1",
    "ibvs task send --tag 18 --depth 1.5 --yaw 10 --json",
    "ibvs task cancel",
    "ibvs task status --json",
])
def test_task_run_command_lines_parse(line: str) -> None:
    parse(entrypoint_args(shlex.split(line)))


@pytest.mark.parametrize("args", [
    ["detector", "--no-such-option"],
    ["detector", "--family", "not-a-family"],
    ["router", "--endpoint"],
    ["no-such-command"],
    ["task", "send", "--tag", "zero"],
    ["task", "send"],  # --tag is required
    ["task"],
])
def test_parser_rejects_bad_command_lines(args: list[str]) -> None:
    with pytest.raises(click.UsageError):
        parse(args)


def test_a_command_not_written_yet_is_an_xfail_naming_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(cli.main.lazy, "sim", "services.sim.not_written_yet:command")
    monkeypatch.setitem(cli.COMMANDS, "sim", "services.sim.not_written_yet:command")
    with pytest.raises(pytest.xfail.Exception, match=r"`ibvs sim` is not written yet"):
        parse(["sim", "--mode", "realtime"])


def doc_command_lines() -> list[str]:
    """`ibvs ...` command lines of docs/docker.md's shell blocks, from the host or after
    `docker compose run --rm [options] task`."""
    text = DOCS.read_text()
    lines = []
    for block in re.findall(r"```sh\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split("  #", 1)[0].strip()
            m = re.search(r"docker compose run --rm(?: -\S+ \S+| --\S+ \S+)* task\b(.*)$", line)
            if m:
                lines.append(m.group(1).strip() or "task status")
            elif line.startswith("ibvs "):
                lines.append(line)
    return lines


def test_docs_show_up_send_from_host_and_container_and_down() -> None:
    text = DOCS.read_text()
    for needle in ("docker compose up", "ibvs task send --tag 0 --depth 1",
                   "docker compose run --rm task ibvs task send --tag 0 --depth 1",
                   "IBVS_ENDPOINT=tcp/127.0.0.1:7447", "docker compose down"):
        assert needle in text, needle
    assert len(doc_command_lines()) >= 8


@pytest.mark.parametrize("line", doc_command_lines())
def test_docs_command_lines_parse(line: str) -> None:
    parse(entrypoint_args(shlex.split(line)))


# -- environment ------------------------------------------------------------------------------

_ENV_READ = re.compile(
    r"""(?:os\.environ\.get|os\.getenv|environ\.get|os\.environ\.setdefault)\(\s*["']([A-Z][A-Z0-9_]*)["']"""
    r"""|os\.environ\[\s*["']([A-Z][A-Z0-9_]*)["']\s*\]"""
    r"""|envvar\s*=\s*["']([A-Z][A-Z0-9_]*)["']"""
    r"""|^\s*ENV_[A-Z0-9_]*\s*=\s*["']([A-Z][A-Z0-9_]*)["']""",
    re.MULTILINE,
)


def env_vars_read_by_project() -> dict[str, str]:
    """name -> where it is read: click options' envvar over the whole `ibvs` tree, plus every
    os.environ read in services/ and schemas/, plus controller parameters (IBVS_CTRL_<KEY>)."""
    found: dict[str, str] = {}

    def walk(cmd: click.Command, path: str, ctx: click.Context) -> None:
        for p in cmd.params:
            envs = p.envvar if isinstance(p.envvar, list | tuple) else [p.envvar] if p.envvar else []
            for e in envs:
                found.setdefault(e, f"`{path}` option {p.name}")
        if isinstance(cmd, click.Group):
            for name in cmd.list_commands(ctx):
                try:
                    sub = cmd.get_command(ctx, name)
                except Exception:  # a command being written elsewhere that does not import today:
                    continue       # its env vars are then missing, and the check below says so
                if sub is not None:
                    walk(sub, f"{path} {name}", click.Context(sub, parent=ctx, info_name=name))

    walk(cli.main, "ibvs", click.Context(cli.main, info_name="ibvs"))
    for root in ("services", "schemas"):
        for f in sorted((REPO / root).rglob("*.py")):
            for m in _ENV_READ.finditer(f.read_text()):
                name = next(g for g in m.groups() if g)
                found.setdefault(name, str(f.relative_to(REPO)))
    if importlib.util.find_spec("services.controller.params") is not None:
        from services.controller import params

        for key in params.SPECS:
            found.setdefault(params.env_name(key), "services/controller/params.py")
    return found


def third_party_reads(name: str) -> bool:
    pkg, rel = THIRD_PARTY_ENV[name]
    spec = importlib.util.find_spec(pkg)
    assert spec is not None, pkg
    if rel:
        assert spec.submodule_search_locations, pkg
        src = Path(next(iter(spec.submodule_search_locations))) / rel
    else:  # a stdlib module: its __file__ (find_spec says "frozen" for posixpath)
        src = Path(importlib.import_module(pkg).__file__ or "")
    return bool(re.search(rf"""environ(?:\.get\(|\[)\s*['"]{name}['"]""", src.read_text()))


def unread_environment(doc: dict[str, Any], read: dict[str, str]) -> list[str]:
    """`service: KEY` for every environment key no code reads."""
    bad = []
    for name, s in doc["services"].items():
        for key in env_of(s):
            if key in THIRD_PARTY_ENV:
                if not third_party_reads(key):
                    bad.append(f"{name}: {key} (no longer read by {THIRD_PARTY_ENV[key][0]})")
            elif key not in read:
                bad.append(f"{name}: {key}")
    return bad


def test_environment_sets_only_variables_the_services_read() -> None:
    read = env_vars_read_by_project()
    for core in ("IBVS_ENDPOINT", "IBVS_ROBOT", "IBVS_LOG_LEVEL", "ZENOH_CONFIG"):
        assert core in read, f"the scan misses {core}: fix the test"
    doc, _ = compose(FULL_SETTINGS)
    bad = unread_environment(doc, read)
    assert not bad, (f"environment keys no service reads: {bad}; pass such settings as command-line "
                     "options (with ${VAR:-default} interpolation) instead")


def test_env_check_is_not_vacuous() -> None:
    read = env_vars_read_by_project()
    doc, _ = compose()
    doc["services"]["sim"]["environment"]["IBVS_WORLD_FILE_TYPO"] = "x.yaml"
    assert unread_environment(doc, read) == ["sim: IBVS_WORLD_FILE_TYPO"]


# -- zenoh version ----------------------------------------------------------------------------

def test_router_runs_the_pinned_zenoh() -> None:
    installed = importlib.metadata.version("eclipse-zenoh")
    doc, _ = compose()
    for name, s in doc["services"].items():
        image = s["image"]
        if image.split("/")[-1].split(":")[0] == "zenoh":
            assert image.rsplit(":", 1)[-1] == installed, f"{name}: {image} != eclipse-zenoh {installed}"
    # Our choice: `ibvs router` from our image, whose zenoh is pyproject's pin: the installed one.
    router = doc["services"]["router"]
    assert command_args(router)[0] == "router" and "build" in router
    deps = importlib.metadata.requires("aerial-ibvs") or []
    pin = next(d for d in deps if re.match(r"eclipse-zenoh\s*==", d))
    assert pin.split("==")[1].strip() == installed
    pyproject = (REPO / "pyproject.toml").read_text()
    assert f'"eclipse-zenoh=={installed}"' in pyproject


# -- Dockerfile -------------------------------------------------------------------------------

def dockerfile_instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    out: list[tuple[str, str]] = []
    buf = ""
    for line in DOCKERFILE.read_text().splitlines():
        if line.lstrip().startswith("#") or not line.strip():
            continue
        buf += line.rstrip()
        if buf.endswith("\\"):
            buf = buf[:-1] + " "
            continue
        word, _, rest = buf.strip().partition(" ")
        out.append((word.upper(), rest.strip()))
        buf = ""
    return out


def test_dockerfile_base_user_gl_entrypoint() -> None:
    ins = dockerfile_instructions()
    froms = [a for i, a in ins if i == "FROM"]
    assert froms == ["${BASE_IMAGE}"], froms
    args = dict(a.split("=", 1) for i, a in ins if i == "ARG")
    assert re.fullmatch(r"python:3\.11-slim-bookworm", args["BASE_IMAGE"]), args
    # compose passes the same default (IBVS_BASE_IMAGE): a plain `docker compose build` = `docker build`
    doc, _ = compose()
    assert doc["services"]["router"]["build"]["args"]["BASE_IMAGE"] == args["BASE_IMAGE"]
    assert not DOCKERFILE.read_text().startswith("# syntax="), "BuildKit would pull a frontend image"
    users = [a for i, a in ins if i == "USER"]
    assert users and users[-1] not in ("root", "0"), "runs as a non-root user"
    env = " ".join(a for i, a in ins if i == "ENV")
    assert re.search(r"\bMUJOCO_GL=(egl|osmesa)\b", env), env
    entry = json.loads(next(a for i, a in ins if i == "ENTRYPOINT"))
    assert entry == ["ibvs-entrypoint"]
    assert any(i == "COPY" and a.split()[0] == "deploy/docker-entrypoint.sh" for i, a in ins)
    runs = " ".join(a for i, a in ins if i == "RUN")
    assert re.search(r"pip install (--no-deps )?\.", runs), "the project is installed"


def test_dockerfile_installs_the_one_list_of_rendering_packages() -> None:
    ins = dockerfile_instructions()
    copies = [a.split() for i, a in ins if i == "COPY"]
    dest = next(c[-1] for c in copies if c[0] == "deploy/apt-packages.txt")
    runs = [a for i, a in ins if i == "RUN"]
    assert any(re.search(rf"xargs .*-a {re.escape(dest)} .*apt-get install", r) for r in runs), runs
    text = DOCKERFILE.read_text()
    packages = APT_LIST.read_text().split()
    assert packages
    for p in packages:  # named only in the list, never again here
        assert not re.search(rf"(?<![\w.-]){re.escape(p)}(?![\w.-])", text), f"{p} hard-coded in Dockerfile"
    makefile = (REPO / "Makefile").read_text()
    assert re.search(r"\$\(shell cat deploy/apt-packages\.txt", makefile), "Makefile reads the same list"
    assert "make test" in (REPO / ".ci" / "run").read_text()


def _ignored(path: str, patterns: list[str]) -> bool:
    """.dockerignore semantics for the patterns used here: later patterns win, `!` re-includes,
    `**/` any depth, a folder's pattern covers what is in it."""
    import fnmatch

    ignored = False
    for pat in patterns:
        neg = pat.startswith("!")
        pat = pat[1:] if neg else pat
        pat = pat.rstrip("/")
        parts = path.split("/")
        prefixes = ["/".join(parts[:n]) for n in range(1, len(parts) + 1)]
        if pat.startswith("**/"):
            hit = any(fnmatch.fnmatchcase(p, pat[3:]) for p in parts)
        else:
            hit = any(fnmatch.fnmatchcase(p, pat) for p in prefixes)
        if hit:
            ignored = not neg
    return ignored


def test_build_context_holds_what_the_dockerfile_copies() -> None:
    patterns = [ln.strip() for ln in DOCKERIGNORE.read_text().splitlines()
                if ln.strip() and not ln.lstrip().startswith("#")]
    for i, args in dockerfile_instructions():
        if i != "COPY":
            continue
        srcs = [a for a in args.split() if not a.startswith("--")][:-1]
        for src in srcs:
            assert (REPO / src).exists(), f"COPY {src}: missing"
            assert not _ignored(src, patterns), f"COPY {src}: excluded by .dockerignore"
    for path in (".venv/bin/python", ".git/HEAD", "tests/conftest.py", "demo.png",
                 "services/__pycache__/x.pyc", "run.mcap", ".env"):
        assert _ignored(path, patterns), f"{path} would be sent to the docker daemon"
    assert not _ignored("services/task_cli/cli.py", patterns)
    assert not _ignored("services/sim/default_world.yaml", patterns)


# -- entrypoint script ------------------------------------------------------------------------

@pytest.fixture
def fake_ibvs(tmp_path: Path) -> Path:
    """A PATH folder whose `ibvs` prints its arguments one per line."""
    exe = tmp_path / "ibvs"
    exe.write_text('#!/bin/sh\nfor a in "$@"; do printf "%s\\n" "$a"; done\n')
    exe.chmod(0o755)
    return tmp_path


@pytest.mark.parametrize(("argv", "expected"), [
    (["ibvs", "task", "send", "--tag", "0", "--depth", "1"], ["task", "send", "--tag", "0", "--depth", "1"]),
    (["task", "send", "--tag", "0"], ["task", "send", "--tag", "0"]),
    (["router", "--endpoint", "tcp/0.0.0.0:7447"], ["router", "--endpoint", "tcp/0.0.0.0:7447"]),
    ([], ["--help"]),
    (["ibvs"], ["--help"]),
    (["sim", "--world", "/config/my world.yaml"], ["sim", "--world", "/config/my world.yaml"]),
    (["task", "ibvs"], ["task", "ibvs"]),  # only a LEADING ibvs is dropped
])
def test_entrypoint_script(argv: list[str], expected: list[str], fake_ibvs: Path) -> None:
    sh = shutil.which("sh")
    assert sh
    env = {**os.environ, "PATH": f"{fake_ibvs}{os.pathsep}{os.environ.get('PATH', '')}"}
    r = subprocess.run([sh, str(ENTRYPOINT), *argv], env=env, capture_output=True, text=True, timeout=10)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == expected
    assert entrypoint_args(argv) == expected  # the model the command tests use agrees with the script


def test_entrypoint_script_runs_the_real_ibvs() -> None:
    bindir = Path(sys.executable).parent
    if not (bindir / "ibvs").exists():
        pytest.skip("the ibvs console script is not installed next to this python")
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}"}
    r = subprocess.run(["sh", str(ENTRYPOINT), "ibvs", "--version"], env=env, capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 0, r.stderr
    assert "version" in r.stdout.lower()
    mode = ENTRYPOINT.stat().st_mode
    assert mode & stat.S_IXUSR, "executable in git too (the Dockerfile chmods it anyway)"


# -- a real compose, where one is installed ---------------------------------------------------

def test_docker_compose_config_when_available() -> None:
    docker = shutil.which("docker")
    if not docker or subprocess.run([docker, "compose", "version"], capture_output=True,
                                    timeout=20).returncode != 0:
        pytest.skip("no `docker compose` plugin here: validated against the schema instead")
    r = subprocess.run([docker, "compose", "-f", str(COMPOSE), "--profile", "tools", "config", "-q"],
                       capture_output=True, text=True, timeout=60, cwd=REPO, env=defaults_env())
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == "", f"`docker compose config` warns with the defaults: {r.stderr}"


# -- `ibvs health`, the services' health check ------------------------------------------------

def health(settings, *args: str, timeout: float = 2.0) -> subprocess.CompletedProcess:
    from ibvs_testing import ibvs_cmd

    env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
    return subprocess.run(ibvs_cmd("health", *args, "--timeout", str(timeout)), capture_output=True,
                          text=True, timeout=60, cwd=REPO, env=env)


def test_health_of_a_running_service_and_of_one_gone(settings, spawn, node) -> None:
    r = health(settings, "detector", timeout=1.0)
    assert r.returncode == 1 and "unhealthy: no liveliness token" in r.stderr, r
    proc = spawn("detector")
    spawn.wait_alive(node, "detector")
    r = health(settings, "detector")
    assert r.returncode == 0 and r.stdout.startswith("healthy: detector: alive"), r
    r = health(settings, "robot", timeout=1.0)  # another service's token does not count
    assert r.returncode == 1, r
    proc.terminate()
    proc.wait(10)
    r = health(settings, "detector", timeout=1.0)
    assert r.returncode == 1 and "unhealthy" in r.stderr, r


def test_health_of_the_router(settings) -> None:
    r = health(settings, "router")
    assert r.returncode == 0 and r.stdout.startswith("healthy: router: "), r
    assert settings.endpoint.rsplit(":", 1)[1] in r.stdout  # its locator, from its admin space
    import dataclasses

    with socket.socket() as sock:  # a port nobody listens on
        sock.bind(("127.0.0.1", 0))
        dead = dataclasses.replace(settings, endpoint=f"tcp/127.0.0.1:{sock.getsockname()[1]}")
    r = health(dead, "router", timeout=1.0)
    assert r.returncode == 1 and "unhealthy: no zenoh router" in r.stderr, r


# -- closed by default: the run's credentials, one file per container ----------------------------

# compose service -> the user whose file it reads (the router: users.txt, the dictionary)
CONTAINER_FILES = {"router": "router", "sim": "robot", "detector": "detector", "controller": "controller",
                   "task": "tools"}


@pytest.mark.parametrize("xdg", [None, "/run/user/1234"], ids=["HOME", "XDG_RUNTIME_DIR"])
def test_every_container_mounts_the_folder_the_credentials_service_makes(
        xdg: str | None, monkeypatch: pytest.MonkeyPatch) -> None:
    """The credentials container's runtime_root() (its XDG_RUNTIME_DIR / HOME, seen through /host)
    is the host user's, and every service mounts the folder it makes for the router's host port."""
    from services.common.compose_credentials import folder_name
    from services.common.credentials import runtime_root

    doc, _ = compose({"IBVS_ROUTER_PORT": "17447", **({"XDG_RUNTIME_DIR": xdg} if xdg else {})})
    init = doc["services"][INIT]
    if xdg:
        monkeypatch.setenv("XDG_RUNTIME_DIR", xdg)
    else:
        monkeypatch.delenv("XDG_RUNTIME_DIR", raising=False)
    host_root = runtime_root()
    inside = env_of(init)
    monkeypatch.setenv("XDG_RUNTIME_DIR", inside["XDG_RUNTIME_DIR"])
    monkeypatch.setenv("HOME", inside["HOME"])
    init_root = runtime_root()
    top = bind_mounts(init, REPO)["/host"]
    assert top / init_root.relative_to("/host") == host_root, (top, init_root, host_root)
    args = command_args(init)
    assert args[args.index("--owner-of") + 1] == "/host"
    endpoint = args[args.index("--publish") + 1]
    assert endpoint == "tcp/127.0.0.1:17447"  # what the host's tools connect to: IBVS_ROUTER_PORT
    for name in CONTAINER_FILES:
        assert bind_mounts(doc["services"][name], REPO)["/secrets"] == host_root / folder_name(endpoint), name


def test_each_container_runs_as_its_own_uid_and_reads_its_own_file() -> None:
    from services.common.compose_credentials import COMPOSE_UIDS
    from services.common.security import SERVICE_USERS

    doc, _ = compose()
    services = doc["services"]
    for name, user in CONTAINER_FILES.items():
        s = services[name]
        uid = COMPOSE_UIDS[user]
        assert s["user"] == f"{uid}:{uid}", name
        if name != "router":
            assert user in SERVICE_USERS and env_of(s)["ZENOH_CONFIG"] == f"/secrets/{user}.json5", name
    assert len({services[n]["user"] for n in CONTAINER_FILES}) == len(CONTAINER_FILES)
    # the router checks every session against the dictionary; its health check logs in as tools
    router = services["router"]
    args = command_args(router)
    assert args[args.index("--users") + 1] == "/secrets/users.txt"
    test = router["healthcheck"]["test"]
    assert test[test.index("--zenoh-config") + 1] == "/secrets/tools.json5"
    assert router["group_add"] == [str(COMPOSE_UIDS["tools"])]  # tools.json5: 0640, that group
    # the one-shot maker: root for chown only, no network
    init = services[INIT]
    assert init["user"] == "0:0" and init["cap_drop"] == ["ALL"], init
    assert set(init["cap_add"]) == {"CHOWN", "DAC_OVERRIDE", "FOWNER"} and init["network_mode"] == "none"
    # IBVS_INSECURE reaches both the maker and the router (click flags: "0" is off)
    insecure = compose({"IBVS_INSECURE": "1"})[0]["services"]
    for name in (INIT, "router"):
        assert env_of(services[name])["IBVS_INSECURE"] == "0", name
        assert env_of(insecure[name])["IBVS_INSECURE"] == "1", name
    # ... and changes every other container's config, so that a switch recreates them all (one
    # left running would keep a session of the other kind, which the new router refuses)
    for name in CONTAINER_FILES.keys() - {"router"}:
        label = "org.aerial-ibvs.insecure"
        assert (services[name]["labels"][label], insecure[name]["labels"][label]) == ("0", "1"), name


def _owner(path: Path) -> tuple[int, int, int]:
    st = path.lstat()
    return st.st_uid, st.st_gid, stat.S_IMODE(st.st_mode)


def test_compose_credentials_layout_kept_remade_and_insecure(tmp_path: Path) -> None:
    """The credentials service's work on a real folder: owners and modes (as root, with the real
    uids; else this user's), the host tools' link, kept on a second run, remade when incomplete,
    none when insecure, and a folder Docker made root-owned given back to the host user."""
    from services.common.compose_credentials import COMPOSE_UIDS, ROUTER, compose_credentials, folder_name
    from services.common.credentials import find_client_file

    as_root = os.geteuid() == 0
    uids = COMPOSE_UIDS if as_root else dict.fromkeys(COMPOSE_UIDS, os.getuid())
    top = tmp_path / "home"
    root = top / ".config" / "ibvs"
    endpoint = "tcp/127.0.0.1:17447"
    top.mkdir()
    if as_root:
        os.chown(top, 1234, 1235)  # the host user, not root
        (root / folder_name(endpoint)).mkdir(parents=True)  # what Docker makes for a missing bind source
    host_uid, host_gid, _ = _owner(top)
    folder = compose_credentials(root, endpoint, top, uids=uids)
    assert folder == root / folder_name(endpoint)
    assert _owner(top / ".config")[:2] == (host_uid, host_gid)
    assert _owner(root) == (host_uid, host_gid, 0o700)
    assert _owner(folder) == (host_uid, host_gid, 0o711)
    expect = {"users.txt": (uids[ROUTER], uids[ROUTER], 0o400),
              **{f"{u}.json5": (uids[u], uids[u], 0o400) for u in ("robot", "detector", "controller")},
              "tools.json5": (host_uid, uids["tools"], 0o640),
              **{f"{u}.json5": (host_uid, host_gid, 0o600) for u in ("camera", "vehicle", "supervisor")}}
    assert {p.name: _owner(p) for p in folder.iterdir()} == expect
    link = root / "tcp-127.0.0.1-17447"
    assert _owner(link)[:2] == (host_uid, host_gid)
    assert find_client_file(endpoint, root=root) == folder / "tools.json5"

    users = (folder / "users.txt").read_text()
    compose_credentials(root, endpoint, top, uids=uids)  # `compose run`, a second `up`: kept
    assert (folder / "users.txt").read_text() == users
    (folder / "detector.json5").unlink()
    compose_credentials(root, endpoint, top, uids=uids)  # incomplete: made anew
    assert (folder / "users.txt").read_text() != users and (folder / "detector.json5").is_file()

    compose_credentials(root, endpoint, top, uids=uids, insecure=True)
    assert not link.is_symlink() and not (folder / "users.txt").exists()
    assert {p.read_text() for p in folder.iterdir()} == {"{}\n"}
    assert find_client_file(endpoint, root=root) is None
    compose_credentials(root, endpoint, top, uids=uids)  # closed again: new credentials
    assert find_client_file(endpoint, root=root) == folder / "tools.json5"


@pytest.mark.parametrize("insecure", ["0", "1"])
def test_router_insecure_opens_the_bus_with_a_warning(tmp_path: Path, insecure: str) -> None:
    """docker-compose.yml's router: `--users` always, IBVS_INSECURE=1 ignores it and says so."""
    import zenoh
    from ibvs_testing import ibvs_cmd, session_config, stop_proc

    from services.common.credentials import RunCredentials

    run = RunCredentials.make(tmp_path / "ibvs")
    env = {**os.environ, "IBVS_INSECURE": insecure}
    proc = subprocess.Popen(ibvs_cmd("router", "--endpoint", "tcp/127.0.0.1:0", "--users", str(run.users)),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO, env=env)
    try:
        lines: list[str] = []
        assert proc.stdout is not None
        while not (lines and lines[-1].startswith("listening on ")):
            line = proc.stdout.readline()
            assert line, "".join(lines)
            lines.append(line)
        endpoint = lines[-1].split("listening on ", 1)[1].strip()
        warned = [ln for ln in lines if "WARNING" in ln and "open to every local user" in ln]
        if insecure == "1":
            assert warned, lines
            zenoh.open(session_config(endpoint)).close()  # no credentials: let in
        else:
            assert not warned, lines
            with pytest.raises(zenoh.ZError):
                zenoh.open(session_config(endpoint))
    finally:
        stop_proc(proc)
