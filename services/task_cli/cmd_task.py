"""``ibvs task send | cancel | status``: the thesis' action client (listing 5.4), on zenoh."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import click
import yaml
from pydantic import ValidationError

from schemas import (
    TAG_FAMILIES,
    Feedback,
    Goal,
    GoalReply,
    Pose,
    Quaternion,
    Result,
    Vector3,
)
from services.common.bus import BusSettings, CallError
from services.common.cli_errors import (
    EXIT_CODES_HELP,
    EXIT_NO_SERVER,
    EXIT_USAGE,
    STATUS_EXIT,
    CliError,
    NoServer,
    controller_call,
)
from services.common.cli_options import bus_options
from services.common.cli_session import cli_node
from services.common.operator import Operator, OperatorInputError
from services.common.operator import build_goal as operator_goal
from services.common.protocol import (
    MAX_WALL_TIMEOUT_S,
    GoalEvent,
    ServerUnavailable,
    check_wall_timeout,
)


class Bounded(click.ParamType):
    """A finite float in ``(lo, hi]`` (``lo_open``) or ``[lo, hi]``: every flag is checked before
    anything is sent (a usage error, exit 2; NaN, inf and values no clock can wait are refused)."""

    name = "float"

    def __init__(self, lo: float, hi: float, lo_open: bool = False, unit: str = "") -> None:
        self.lo, self.hi, self.lo_open, self.unit = lo, hi, lo_open, unit

    def convert(self, value: object, param: click.Parameter | None, ctx: click.Context | None) -> float:
        try:
            v = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number", param, ctx)
        low_ok = v > self.lo if self.lo_open else v >= self.lo
        if not math.isfinite(v) or not low_ok or v > self.hi:
            u = f" {self.unit}" if self.unit else ""
            self.fail(f"{value!r} is not within {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]{u}",
                      param, ctx)
        return v


def _vec(data: object, names: tuple[str, ...], where: str) -> dict[str, float]:
    if isinstance(data, list | tuple):
        if len(data) != len(names):
            raise CliError(f"{where}: expected {len(names)} numbers {list(names)}, got {len(data)}",
                           EXIT_USAGE)
        data = dict(zip(names, data, strict=True))
    if not isinstance(data, dict):
        raise CliError(f"{where}: expected a mapping with {list(names)} or a list", EXIT_USAGE)
    out = {}
    for n in names:
        if n not in data:
            raise CliError(f"{where}.{n}: missing", EXIT_USAGE)
        v = data[n]
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise CliError(f"{where}.{n}: expected a number, got {v!r}", EXIT_USAGE)
        out[n] = float(v)
    return out


def load_pose_file(path: Path) -> Pose:
    """YAML ``{position: {x, y, z}, orientation: {x, y, z, w}}`` (or lists): the desired pose of
    the tag frame in the camera optical frame (cdMo)."""
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise CliError(f"pose file {path}: {exc.strerror}", EXIT_USAGE) from None
    except yaml.YAMLError as exc:
        raise CliError(f"pose file {path}: not valid YAML ({exc})", EXIT_USAGE) from None
    if isinstance(data, dict) and "pose" in data:
        data = data["pose"]
    if not isinstance(data, dict):
        raise CliError(f"pose file {path}: expected a mapping with position and orientation", EXIT_USAGE)
    for k in ("position", "orientation"):
        if k not in data:
            raise CliError(f"pose file {path}: {k}: missing", EXIT_USAGE)
    p = _vec(data["position"], ("x", "y", "z"), f"pose file {path}: position")
    q = _vec(data["orientation"], ("x", "y", "z", "w"), f"pose file {path}: orientation")
    try:
        return Pose(position=Vector3(**p), orientation=Quaternion(**q))
    except ValidationError as exc:
        raise CliError(f"pose file {path}: {exc.errors()[0]['msg']}", EXIT_USAGE) from None


def build_goal(tag: int, family: str, depth: float, x: float, y: float, yaw_deg: float,
               pose_file: Path | None, tag_size: float | None, timeout: float | None,
               tol_t: float | None, tol_r: float | None, features: str = "moments",
               hold: bool = False) -> Goal:
    """The operator facade's goal from the flags (degrees), a usage error naming the flag."""
    try:
        return operator_goal(tag, depth=depth, x=x, y=y, yaw_deg=yaw_deg, family=family, features=features,
                             pose=load_pose_file(pose_file) if pose_file else None, tag_size=tag_size,
                             timeout_s=timeout, tolerance_translation=tol_t, tolerance_rotation=tol_r,
                             hold=hold)
    except OperatorInputError as exc:
        flag = {"family": "--family", "tag_id": f"--tag {tag}"}.get(exc.arg)
        raise CliError(f"{flag}: {exc.text}" if flag else str(exc), EXIT_USAGE) from None


def _fmt_row(name: str, unit: str, e: float) -> str:
    """One feature's error, by its unit (radians shown in degrees)."""
    if unit == "rad":
        return f"{name} {math.degrees(e):+6.1f} deg"
    return f"{name} {e:+.3f}"


def _fmt_fb(fb: Feedback) -> str:
    """Phase, the stop test's errors, then every feature's error by name (the goal's set)."""
    vis = "" if fb.tag_visible else " (tag not seen)"
    rows = fb.feature_rows()
    if len(rows) > 4:  # e.g. points: 8 rows; the largest error says more than a wrapped line
        name, unit, _s, _ss, e = max(rows, key=lambda r: abs(r[4]))
        feats = f"{len(rows)} {fb.feature_set} features, max |e| {_fmt_row(name, unit, e)}"
    else:
        feats = " ".join(_fmt_row(n, u, e) for n, u, _s, _ss, e in rows)
    return (f"{fb.phase:<10} |e| {fb.error_norm:.4f} m {math.degrees(fb.error_rotation):5.1f} deg  "
            f"{feats}{vis}")


def _json_line(reply: GoalReply) -> str:
    """``task send --json``: every line is one GoalReply, the wire model of the goal stream."""
    return reply.model_dump_json()


class _Progress:
    """Live error bar on stderr (a terminal), or one plain line per second (logs)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._live = None
        self._e0: float | None = None
        self._last = 0.0
        if enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self._live = Progress(TextColumn("[bold]{task.fields[phase]:<10}"), BarColumn(),
                                  TextColumn("{task.fields[detail]}"), TimeElapsedColumn(),
                                  console=Console(stderr=True))
            self._task = self._live.add_task("servo", total=1.0, phase="SENT", detail="")
            self._live.start()

    def update(self, fb: Feedback) -> None:
        if not self.enabled:
            return
        if self._e0 is None and fb.tag_visible and fb.error_norm > 0:
            self._e0 = fb.error_norm
        done = 0.0 if not self._e0 else max(0.0, min(1.0, 1.0 - fb.error_norm / self._e0))
        if self._live is not None:
            self._live.update(self._task, completed=done, phase=fb.phase, detail=_fmt_fb(fb)[11:])
        elif time.monotonic() - self._last >= 1.0:
            self._last = time.monotonic()
            click.echo(f"t={fb.stamp:7.2f}s {_fmt_fb(fb)}", err=True)

    def note(self, text: str) -> None:
        """A line above the live bar (or plain on stderr)."""
        if self._live is not None:
            self._live.console.print(text, highlight=False)
        else:
            click.echo(text, err=True)

    def close(self) -> None:
        if self._live is not None:
            self._live.stop()
            self._live = None


def run_goal(client: Operator, goal: Goal, *, as_json: bool, server_timeout: float,
             wall_timeout: float | None) -> int:
    """Send, follow and report; returns the exit code."""
    out = click.echo
    progress = _Progress(enabled=not as_json)
    ev: GoalEvent | None = None
    try:
        for ev in client.send(goal, server_timeout=server_timeout, wall_timeout=wall_timeout):
            if ev.kind == "accepted":
                assert ev.accepted is not None
                if as_json:
                    out(_json_line(GoalReply(type="accepted", accepted=ev.accepted)))
                else:
                    progress.note(f"goal {ev.accepted.goal_id} accepted (tag {goal.tag_id})")
            elif ev.kind == "feedback":
                assert ev.feedback is not None
                if as_json:
                    out(_json_line(GoalReply(type="feedback", feedback=ev.feedback)))
                progress.update(ev.feedback)
            elif ev.kind in ("outage", "reattached"):  # a bus outage ridden out
                if as_json:  # stdout carries GoalReply objects only: the note goes to stderr
                    click.echo(f"ibvs: {ev.text}", err=True)
                else:
                    progress.note(ev.text)
    except ServerUnavailable as exc:
        progress.close()
        raise NoServer(str(exc)) from None
    except KeyboardInterrupt:
        progress.close()
        try:
            resp = client.cancel(timeout=3)
            click.echo(f"interrupted: {resp.message}", err=True)
        except CallError as exc:
            click.echo(f"interrupted; cancel failed: {exc}", err=True)
        return STATUS_EXIT["CANCELED"]
    finally:
        progress.close()
    if ev is None:
        raise NoServer("no reply from the servo server")
    if ev.kind == "rejected":
        if as_json:  # the rejection as the REJECTED result the server publishes on servo/result
            out(_json_line(GoalReply(type="result", result=Result(goal_id="", status="REJECTED",
                                                                  message=ev.text))))
        else:
            click.echo(f"REJECTED: {ev.text}", err=True)
        return STATUS_EXIT["REJECTED"]
    if ev.kind in ("lost", "timeout"):
        # no result to print (stdout ends without a result line): the reason on stderr, exit 7
        click.echo(f"ibvs: error: {ev.text}", err=True)
        return EXIT_NO_SERVER
    res = ev.result
    assert res is not None
    if as_json:
        out(_json_line(GoalReply(type="result", result=res)))
    else:
        out(f"{res.status}: {res.message}" if res.message else res.status)
        out(f"  final error {res.final_error:.6f} m, {math.degrees(res.final_error_rotation):.3f} deg; "
            f"{res.duration_s:.2f} s sim, {res.iterations} iterations")
        if goal.hold and res.status == "SUCCEEDED":
            out("  holding at the goal (phase HOLD on servo/feedback) until `ibvs task cancel` "
                "or a new goal")
    return STATUS_EXIT[res.status]


@click.group("task", help="Send, cancel and watch visual-servoing goals.")
def command() -> None:
    pass


@command.command("send", epilog=EXIT_CODES_HELP)
@click.option("--tag", "tag", type=click.IntRange(0, None), required=True, help="AprilTag id to servo on.")
@click.option("--family", default="36h11", show_default=True,
              help=f"AprilTag family ({', '.join(TAG_FAMILIES)}).")
@click.option("--depth", type=Bounded(0.0, 100.0, True, "m"), default=1.0, show_default=True,
              help="Desired tag position along the optical axis (m): the height above the tag.")
@click.option("--x", "x", type=Bounded(-100.0, 100.0, unit="m"), default=0.0, show_default=True,
              help="Desired tag position along the image x axis (m, camera frame).")
@click.option("--y", "y", type=Bounded(-100.0, 100.0, unit="m"), default=0.0, show_default=True,
              help="Desired tag position along the image y axis (m, camera frame).")
@click.option("--yaw", "yaw_deg", type=Bounded(-360.0, 360.0, unit="deg"), default=0.0, show_default=True,
              help="Desired tag rotation about the optical axis (deg).")
@click.option("--pose-file", type=click.Path(path_type=Path),
              help="YAML with the full desired pose of the tag in the camera frame "
                   "(position x,y,z; orientation quaternion x,y,z,w); overrides the flags above.")
@click.option("--tag-size", type=Bounded(0.0, 10.0, True, "m"), default=None,
              help="Black-square size (m); default: server's.")
@click.option("--timeout", "timeout", type=Bounded(0.0, 1e6, True, "s"), default=None,
              help="Goal timeout (sim s).")
@click.option("--tol-translation", type=Bounded(0.0, 1.0, True, "m"), default=None,
              help="Translation tolerance (m).")
@click.option("--tol-rotation", type=Bounded(0.0, math.pi, True, "rad"), default=None,
              help="Rotation tolerance (rad).")
@click.option("--server-timeout", type=Bounded(0.0, 3600.0, True, "s"), default=10.0, show_default=True,
              help="How long to wait for the servo server (wall s).")
@click.option("--wall-timeout", type=Bounded(0.0, MAX_WALL_TIMEOUT_S, True, "s"), default=None,
              help="Give up after this many wall seconds (default from --timeout).")
@click.option("--features", default="moments", show_default=True,
              help="Visual features to servo on: 'moments' (the thesis' xn, yn, an, theta) or 'points' "
                   "(the four corners; needs a law that uses L, e.g. `ibvs controller --profile visp`).")
@click.option("--hold", is_flag=True,
              help="Station keeping: after SUCCEEDED (printed, exit 0) the controller keeps servoing at "
                   "the goal until `ibvs task cancel` or a new goal.")
@click.option("--json", "as_json", is_flag=True,
              help="One GoalReply per line on stdout (accepted, feedback..., result; see `ibvs schemas`).")
@bus_options
def send(tag: int, family: str, depth: float, x: float, y: float, yaw_deg: float, pose_file: Path | None,
         tag_size: float | None, timeout: float | None, tol_translation: float | None,
         tol_rotation: float | None, server_timeout: float, wall_timeout: float | None, features: str,
         hold: bool, as_json: bool, settings: BusSettings) -> None:
    """Send a goal, show its progress, print the result."""
    # every flag is checked before anything is sent (usage error, exit 2)
    goal = build_goal(tag, family, depth, x, y, yaw_deg, pose_file, tag_size, timeout, tol_translation,
                      tol_rotation, features, hold)
    try:
        wall_timeout = check_wall_timeout(wall_timeout, goal)
    except ValueError as exc:
        raise CliError(f"--wall-timeout: {exc}", EXIT_USAGE) from None
    with cli_node(settings) as node:
        assert node.session is not None
        code = run_goal(Operator(node.session, node.keys), goal, as_json=as_json,
                        server_timeout=server_timeout, wall_timeout=wall_timeout)
    sys.exit(code)


@command.command("cancel")
@click.option("--goal-id", default=None, help="Cancel only this goal (default: the active one).")
@click.option("--json", "as_json", is_flag=True, help="Print the CancelResponse (see `ibvs schemas`).")
@bus_options
def cancel(goal_id: str | None, as_json: bool, settings: BusSettings) -> None:
    """Cancel the active goal (it ends CANCELED, the robot stops), or end a --hold goal's hold."""
    with cli_node(settings) as node:
        assert node.session is not None
        with controller_call(node.keys.servo_cancel):
            resp = Operator(node.session, node.keys).cancel(goal_id)
    if as_json:
        click.echo(resp.model_dump_json())
    if not resp.ok:
        raise CliError(resp.message or "nothing canceled", 1)
    if not as_json:
        click.echo(f"canceled goal {resp.goal_id}" + (f" ({resp.message})" if resp.message.startswith("hold")
                                                       else ""))


@command.command("status")
@click.option("--json", "as_json", is_flag=True, help="Print the ServoStatus (see `ibvs schemas`).")
@click.option("--goal-id", default=None, help="Also show this goal's final result, after the fact.")
@bus_options
def status(as_json: bool, goal_id: str | None, settings: BusSettings) -> None:
    """The servo's current goal, phase and error; with --goal-id, that goal's result."""
    if goal_id is not None and not 0 < len(goal_id) <= 64:
        raise CliError("--goal-id: expected a goal id (1-64 characters)", EXIT_USAGE)
    with cli_node(settings) as node:
        assert node.session is not None
        with controller_call(node.keys.servo_status):
            st = Operator(node.session, node.keys).status(goal_id=goal_id)
    if as_json:
        click.echo(st.model_dump_json())
        return
    if st.phase == "HOLD":
        click.echo(f"goal {st.goal_id}: SUCCEEDED, holding at the goal (phase HOLD)")
        if st.last_feedback:
            click.echo("  " + _fmt_fb(st.last_feedback))
    elif not st.active:
        click.echo("idle")
    else:
        click.echo(f"goal {st.goal_id}: tag {st.goal.tag_id if st.goal else '?'}, phase {st.phase}")
        if st.last_feedback:
            click.echo("  " + _fmt_fb(st.last_feedback))
    if st.last_result:
        r = st.last_result
        click.echo(f"last result: {r.status} ({r.message}) goal {r.goal_id}: error {r.final_error:.6f} m, "
                   f"{math.degrees(r.final_error_rotation):.3f} deg; {r.duration_s:.2f} s sim, "
                   f"{r.iterations} iterations")
    if goal_id is not None:
        r = st.goal_result
        if r is None:
            active = st.active and st.goal_id == goal_id
            click.echo(f"goal {goal_id}: {'running' if active else 'no result known (not a recent goal)'}")
        else:
            click.echo(f"goal {goal_id}: {r.status} ({r.message}), error {r.final_error:.6f} m, "
                       f"{r.duration_s:.2f} s sim, {r.iterations} iterations")
