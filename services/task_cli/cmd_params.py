"""``ibvs params [list] | get NAME... | set NAME=VALUE...``: the controller's parameters through
``servo/params``, like ``ros2 param``."""

from __future__ import annotations

import difflib

import click
import yaml

from schemas import ParamDescriptor, ParamsRequest, ParamsResponse
from services.common.bus import BusSettings
from services.common.cli_errors import EXIT_REJECTED, EXIT_USAGE, CliError, controller_call
from services.common.cli_options import bus_options, requester_name
from services.common.cli_session import cli_node
from services.common.operator import Operator
from services.task_cli.introspect import to_json


def _range(d: ParamDescriptor) -> str:
    """``[0, 100]``, ``(0, 1]``, ``>= 0``, ``one of a|b``; empty when unbounded."""
    if d.choices:
        return "one of " + "|".join(d.choices)
    lo = None if d.min is None else f"{'(' if d.min_open else '['}{d.min:g}"
    if lo is not None and d.max is not None:
        return f"{lo}, {d.max:g}]"
    if lo is not None:
        return f"{'>' if d.min_open else '>='} {d.min:g}"
    return "" if d.max is None else f"<= {d.max:g}"


def parse_assignments(items: tuple[str, ...]) -> dict[str, object]:
    """``k/p=0.8 use_adapt_lambda=false`` -> {"k/p": 0.8, "use_adapt_lambda": False}; values are
    YAML scalars or flow lists/maps (the controller validates type and range)."""
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise CliError(f"expected NAME=VALUE, got {item!r}", EXIT_USAGE)
        try:
            value = yaml.safe_load(text) if text.strip() else ""
        except yaml.YAMLError as exc:
            raise CliError(f"{name}: value {text!r} is not valid YAML ({exc})", EXIT_USAGE) from None
        out[name.strip()] = value
    return out


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _request(settings: BusSettings, req: ParamsRequest, timeout: float) -> ParamsResponse:
    # an error reply is the controller's reason; nothing was changed (a set is validated whole)
    with cli_node(settings) as node, controller_call(node.keys.servo_params, EXIT_REJECTED):
        return Operator(node.session, node.keys).request_params(req, timeout=timeout)  # type: ignore[arg-type]


@click.command("params", epilog="Exit codes: 0 done, 2 usage error, 3 the controller rejected the set "
                                "(nothing changed), 7 no controller.")
@click.argument("action", type=click.Choice(["list", "get", "set"]), required=False, default="list")
@click.argument("items", nargs=-1, metavar="[NAME | NAME=VALUE]...")
@click.option("--json", "as_json", is_flag=True,
              help="Print the controller's ParamsResponse (see `ibvs schemas`).")
@click.option("--timeout", type=click.FloatRange(min=0.1), default=5.0, show_default=True, help="Wall s.")
@bus_options
def command(action: str, items: tuple[str, ...], as_json: bool, timeout: float,
            settings: BusSettings) -> None:
    """List (with descriptions and units), get or set the controller's parameters.

    \b
      ibvs params                          every parameter, value and description
      ibvs params get k/p lambda/zero
      ibvs params set k/p=0.8 v_max=0.5    validated whole, applied from the next frame
    """
    if action == "list" and items:
        raise CliError("`params list` takes no names (use `params get NAME...`)", EXIT_USAGE)
    if action in ("get", "set") and not items:
        raise CliError(f"`params {action}` needs at least one {'NAME' if action == 'get' else 'NAME=VALUE'}",
                       EXIT_USAGE)
    if action == "set":
        changes = parse_assignments(items)
        try:
            req = ParamsRequest(set=changes, requester=requester_name("ibvs params"))  # type: ignore[arg-type]
        except ValueError as exc:
            raise CliError(f"not a parameter value: {exc}", EXIT_USAGE) from None
        before = _request(settings, ParamsRequest(), timeout).params
        resp = _request(settings, req, timeout)
        if not resp.ok:
            raise CliError(f"{settings.keys.servo_params}: {resp.message}", EXIT_REJECTED)
        if as_json:
            click.echo(to_json(resp))
            return
        for k in changes:
            click.echo(f"{k}: {_fmt(before.get(k))} -> {_fmt(resp.params.get(k))}")
        click.echo(resp.message)
        return
    # the descriptors come from the controller itself (its version, its robot's limits)
    resp = _request(settings, ParamsRequest(describe=True), timeout)
    params = resp.params
    if action == "get":
        unknown = [n for n in items if n not in params]
        if unknown:
            hints = {n: difflib.get_close_matches(n, params, 3) for n in unknown}
            text = "; ".join(f"{n!r}" + (f" (did you mean {', '.join(h)}?)" if h else "")
                             for n, h in hints.items())
            raise CliError(f"unknown parameter {text}; `ibvs params` lists them", EXIT_USAGE)
        params = {n: params[n] for n in items}
    if as_json:
        click.echo(to_json(ParamsResponse(ok=resp.ok, params=params, message=resp.message,
                                          descriptors={n: d for n, d in resp.descriptors.items()
                                                       if n in params})))
        return
    width = max((len(k) for k in params), default=4)
    for k, v in params.items():
        d = resp.descriptors.get(k)
        note = "" if d is None else "  # " + "; ".join(x for x in (d.description, _range(d)) if x)
        click.echo(f"{k:<{width}}  {_fmt(v):<10}{note}")
