"""The thesis' Figure 6.1/6.2 from a recording (matplotlib, headless).

Panels, all against sim time (the ``Header`` stamps), t = 0 at goal acceptance when known:

- (a) ``feature_errors``: e = s - s* per feature, from ``servo/feedback``, named and unit-labelled
  by the goal's feature set (``Feedback.feature_names``/``feature_units``);
- (b) ``error_norm``: the stop test's |e_t| and |e_theta| (moment error, whatever the set), log scale;
- (c) ``commanded_velocity``: ``cmd_vel`` (body FLU), vx, vy, vz, wz;
- (d) ``position``: ground-truth camera position in the world vs the desired one (dashed), the
  desired pose from ``sim/world`` + the goal's cdMo in ``servo/status``;
- (e) ``achieved_velocity``: ground truth ``state``, linear velocity rotated into the body frame so
  that it compares with (c), and the body yaw rate;
- (f) ``attitude``: roll, pitch, yaw of the body (deg).

Which goal: the one of the last result in the recording, else of the last feedback. Its t = 0:
``servo/accepted`` when recorded (``ibvs demo`` writes it), else the result's end minus its
duration, else the goal's first feedback.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from schemas.messages import Feedback, Goal, Result, TagInfo
from services.common import frames
from services.task_cli.record import ACCEPTED_SUFFIX, Recording

log = logging.getLogger(__name__)

PANELS = ("feature_errors", "error_norm", "commanded_velocity", "position", "achieved_velocity",
          "attitude")
LOG_FLOOR = 1e-8  # lowest value shown on the error-norm axis
# One colour per axis, the same in every panel (x/vx/roll, y/vy/pitch, z/vz, yaw/wz/theta).
COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red")
_FEATURE_LABELS = {"xn": r"$e_{x_n}$ [m]", "yn": r"$e_{y_n}$ [m]", "an": r"$e_{a_n}$ [m]",
                   "theta": r"$e_\theta$ [rad]"}


@dataclass(frozen=True)
class GoalRun:
    """The goal a figure is about, and what the recording says of it."""

    goal_id: str | None
    goal: Goal | None
    result: Result | None
    t0: float
    t0_known: bool  # False: t = 0 is the first stamp of the recording
    t_end: float | None
    tag: TagInfo | None

    @property
    def desired(self) -> tuple[np.ndarray, np.ndarray] | None:
        if self.goal is None or self.tag is None:
            return None
        return frames.desired_camera_pose_world(self.tag, self.goal.pose)


def _first_stamp(rec: Recording) -> float:
    stamps = [m.header.stamp for s in ("state", "imu", "cmd_vel", "tags") for m in rec.messages(s)]
    stamps += [f.stamp for f in rec.messages("servo/feedback")]
    return min(stamps) if stamps else 0.0


def goal_run(rec: Recording) -> GoalRun:
    """Find the goal to plot and its time origin (see the module doc)."""
    feedback: list[Feedback] = rec.messages("servo/feedback")
    results: list[Result] = rec.messages("servo/result")
    gid: str | None = None
    if results:
        gid = results[-1].goal_id
    elif feedback:
        gid = feedback[-1].goal_id
    else:
        for st in reversed(rec.messages("servo/status")):
            if st.goal_id:
                gid = st.goal_id
                break
    result = next((r for r in reversed(results) if r.goal_id == gid), None)
    goal = next((st.goal for st in reversed(rec.messages("servo/status"))
                 if st.goal is not None and st.goal_id == gid), None)
    mine = [f for f in feedback if f.goal_id == gid]
    t_end = mine[-1].stamp if mine else None
    t0: float | None = None
    for acc in rec.messages(ACCEPTED_SUFFIX):
        if acc.goal_id == gid:
            t0 = acc.stamp
    if t0 is None and result is not None and t_end is not None:
        # the controller's duration runs from acceptance to its last frame
        t0 = max(0.0, t_end - result.duration_s)
    if t0 is None and mine:
        t0 = mine[0].stamp
    tag = None
    worlds = rec.messages("sim/world")
    if goal is not None and worlds:
        tag = next((t for t in worlds[-1].tags if t.id == goal.tag_id and t.family == goal.tag_family),
                   None) or next((t for t in worlds[-1].tags if t.id == goal.tag_id), None)
    known = t0 is not None
    return GoalRun(gid, goal, result, t0 if known else _first_stamp(rec), known, t_end, tag)


# Not time series: kept whole when a recording is cut to one episode.
_CONTEXT = ("sim/world", "servo/status", "camera/info", ACCEPTED_SUFFIX)


def episode(rec: Recording) -> Recording:
    """The part of ``rec`` between two sim clock jumps back (sim resets) that holds the goal to
    plot (the last one when there is no goal): several flights in one file would otherwise be
    drawn over each other. Returns ``rec`` itself when the clock never jumps back."""
    clock = rec.get("state") or rec.get("imu") or rec.get("tags")
    jumps = [clock[i].log_time_ns for i in range(1, len(clock))
             if clock[i].msg.header.stamp < clock[i - 1].msg.header.stamp - 1e-6]
    if not jumps:
        return rec
    results, fb = rec.get("servo/result"), rec.get("servo/feedback")
    gid = results[-1].msg.goal_id if results else fb[-1].msg.goal_id if fb else None
    ref = next((e.log_time_ns for e in fb if e.msg.goal_id == gid), None)
    if ref is None:
        ref = next((e.log_time_ns for e in results if e.msg.goal_id == gid), jumps[-1])
    lo = max((j for j in jumps if j <= ref), default=-1)
    hi = min((j for j in jumps if j > ref), default=2**63)
    out = Recording(rec.path, rec.namespace, schemas=rec.schemas, metadata=rec.metadata,
                    undecodable=rec.undecodable, truncated=rec.truncated)
    for topic, entries in rec.topics.items():
        keep_all = rec.suffix(topic) in _CONTEXT
        out.topics[topic] = entries if keep_all else [e for e in entries if lo <= e.log_time_ns < hi]
    log.info("%s: sim clock jumps back %d times; plotting the episode of goal %s", rec.path,
             len(jumps), gid)
    return out


def _title(rec: Recording, run: GoalRun, title: str | None) -> str:
    head = title or rec.path.stem
    parts = []
    if run.goal is not None:
        g = run.goal
        _, _, yaw = frames.rpy_deg(g.pose.orientation)
        p = g.pose.position
        parts.append(f"goal: tag {g.tag_id} at ({p.x:.2f}, {p.y:.2f}, {p.z:.2f}) m, yaw {yaw:.0f}°")
    elif run.goal_id:
        parts.append(f"goal {run.goal_id}")
    if run.result is not None:
        r = run.result
        parts.append(f"result: {r.status} after {r.duration_s:.1f} s, |e_t| = {r.final_error:.2e} m, "
                     f"|e_θ| = {math.degrees(r.final_error_rotation):.2f}°")
    elif run.goal_id:
        parts.append("no result recorded")
    return head + ("\n" + "  ·  ".join(parts) if parts else "")


def _gapped(t: np.ndarray, y: np.ndarray, keep: np.ndarray,
            max_gap_s: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """The kept samples, with a NaN (a break in the line) where more than ``max_gap_s`` is missing."""
    t, y = t[keep], y[keep]
    if len(t) < 2:
        return t, y
    breaks = np.nonzero(np.diff(t) > max_gap_s)[0] + 1
    return np.insert(t, breaks, np.nan), np.insert(y.astype(float), breaks, np.nan)


def _no_data(ax: Any, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} recorded", transform=ax.transAxes, ha="center", va="center",
            color="0.5")


def _decorate(ax: Any, run: GoalRun, letter: str, title: str, ylabel: str) -> None:
    ax.set_title(f"({letter}) {title}", loc="left", fontsize=10)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    if run.t0_known:
        ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
    if run.t_end is not None and run.result is not None:
        ax.axvline(run.t_end - run.t0, color="0.6", lw=0.8, ls=":")


def _feature_label(name: str, unit: str) -> str:
    if name in _FEATURE_LABELS:
        return _FEATURE_LABELS[name]
    base, _, sub = name.partition("_")
    sym = f"{base}_{{{sub}}}" if sub else base
    return f"$e_{{{sym}}}$ [{unit}]"


def _feature_colors(n: int) -> list[str]:
    """The moment set keeps its four colours; larger sets cycle matplotlib's tab10."""
    return list(COLORS) if n <= len(COLORS) else [f"C{i % 10}" for i in range(n)]


def _plot_feature_errors(ax: Any, fb: list[Feedback], run: GoalRun) -> list[str]:
    """(a) e = s - s* per feature, names and units from the feedback's feature set."""
    if not fb:
        _no_data(ax, "feedback")
        return []
    rows = fb[-1].feature_rows()  # the plotted goal's set; other goals' sets are left out
    names = [r[0] for r in rows]
    units = [r[1] for r in rows]
    mine = [f for f in fb if f.feature_names == names]
    t = np.array([f.stamp for f in mine]) - run.t0
    # frames without the tag carry no error: left out (a gap when the tag is lost for long)
    seen = np.array([f.tag_visible for f in mine])
    errors = np.array([[f.error[n] for n in names] for f in mine])
    for i, (name, unit, c) in enumerate(zip(names, units, _feature_colors(len(names)), strict=True)):
        ax.plot(*_gapped(t, errors[:, i], seen), color=c, lw=1.2, label=_feature_label(name, unit))
    ax.axhline(0.0, color="k", lw=0.6)
    ax.legend(loc="upper right", fontsize=8, ncol=2 if len(names) <= 4 else 4)
    return ["feature_errors"]


def _plot_error_norm(ax: Any, fb: list[Feedback], run: GoalRun) -> list[str]:
    """(b) the stop test's |e_t| and |e_theta| (moment error, any feature set), log scale."""
    if not fb:
        _no_data(ax, "feedback")
        return []
    t = np.array([f.stamp for f in fb]) - run.t0
    seen = np.array([f.tag_visible for f in fb])
    en = np.array([f.error_norm for f in fb])
    eth = np.array([f.error_rotation for f in fb])
    # log scale: an exact zero has no place on it (and would stretch the axis): leave a gap
    ax.semilogy(*_gapped(t, en, seen & (en > 0)), color="k", lw=1.2, label=r"$\|e_t\|$ [m]")
    ax.semilogy(*_gapped(t, eth, seen & (eth > 0)), color=COLORS[3], lw=1.0, label=r"$|e_\theta|$ [rad]")
    if run.goal is not None and run.goal.tolerance_translation:
        ax.axhline(run.goal.tolerance_translation, color="k", lw=0.8, ls="--", label="tolerance (t)")
    if run.goal is not None and run.goal.tolerance_rotation:
        ax.axhline(run.goal.tolerance_rotation, color=COLORS[3], lw=0.8, ls="--",
                   label=r"tolerance ($\theta$)")
    pos = np.concatenate([en[en > 0], eth[eth > 0]])
    if pos.size:
        # a converged yaw error sits at ~1e-14 (float noise): do not let it squash the axis
        ax.set_ylim(bottom=max(float(pos.min()) / 2, LOG_FLOOR))
    ax.legend(loc="upper right", fontsize=8)
    return ["error_norm"]


def _plot_commands(ax: Any, cmds: list[Any], run: GoalRun) -> list[str]:
    """(c) the commanded velocities (cmd_vel, or the feedback's copy)."""
    if not cmds:
        _no_data(ax, "cmd_vel")
        return []
    t = np.array([c.header.stamp for c in cmds]) - run.t0
    for lab, vals, c in (("$v_x$", [m.linear.x for m in cmds], COLORS[0]),
                         ("$v_y$", [m.linear.y for m in cmds], COLORS[1]),
                         ("$v_z$", [m.linear.z for m in cmds], COLORS[2])):
        ax.plot(t, vals, color=c, lw=1.2, label=lab + " [m/s]")
    ax.plot(t, [m.angular.z for m in cmds], color=COLORS[3], lw=1.2, label=r"$\omega_z$ [rad/s]")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    return ["commanded_velocity"]


def _plot_position(ax: Any, states: list[Any], run: GoalRun) -> list[str]:
    """(d) ground-truth camera position vs the desired one (dashed)."""
    if not states:
        _no_data(ax, "ground-truth state")
        return []
    desired = run.desired
    t = np.array([s.header.stamp for s in states]) - run.t0
    pos = np.array([s.camera.position.as_list() for s in states])
    for i, (lab, c) in enumerate(zip("xyz", COLORS[:3], strict=True)):
        ax.plot(t, pos[:, i], color=c, lw=1.2, label=f"${lab}$")
        if desired is not None:
            ax.axhline(float(desired[0][i]), color=c, lw=1.0, ls="--", label=f"${lab}_d$")
    if desired is None:
        ax.text(0.01, 0.97, "desired pose unknown (no sim/world or goal recorded)",
                transform=ax.transAxes, fontsize=8, color="0.4", va="top")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    return ["position"]


def _plot_achieved_velocity(ax: Any, states: list[Any], run: GoalRun) -> list[str]:
    """(e) ground-truth velocity rotated into the body frame (compares with (c)), yaw rate."""
    if not states:
        _no_data(ax, "ground-truth state")
        return []
    t = np.array([s.header.stamp for s in states]) - run.t0
    vb = np.array([frames.quat_to_R(s.body.orientation).T @ np.array(s.linear_velocity.as_list())
                   for s in states])
    for i, (lab, c) in enumerate(zip(("$v_x$", "$v_y$", "$v_z$"), COLORS[:3], strict=True)):
        ax.plot(t, vb[:, i], color=c, lw=1.2, label=lab + " [m/s]")
    ax.plot(t, [s.angular_velocity.z for s in states], color=COLORS[3], lw=1.2,
            label=r"$\omega_z$ [rad/s]")
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    return ["achieved_velocity"]


def _plot_attitude(ax: Any, rec: Recording, states: list[Any], run: GoalRun) -> list[str]:
    """(f) roll, pitch, yaw of the body: ground truth, else the IMU."""
    att = ([(s.header.stamp, s.body.orientation) for s in states] if states
           else [(m.header.stamp, m.orientation) for m in rec.messages("imu")])
    if not att:
        _no_data(ax, "attitude")
        return []
    t = np.array([a[0] for a in att]) - run.t0
    rpy = np.array([frames.rpy_deg(a[1]) for a in att])
    rpy[:, 2] = np.degrees(np.unwrap(np.radians(rpy[:, 2])))  # no ±180° jumps
    for i, (lab, c) in enumerate(zip((r"roll $\phi$", r"pitch $\theta$", r"yaw $\psi$"),
                                     (COLORS[0], COLORS[1], COLORS[3]), strict=True)):
        ax.plot(t, rpy[:, i], color=c, lw=1.2, label=lab)
    desired = run.desired
    if desired is not None and states:
        ax.axhline(_desired_yaw_deg(desired[1], states[0]), color=COLORS[3], lw=1.0, ls="--",
                   label=r"$\psi_d$")
    ax.legend(loc="upper right", fontsize=8)
    return ["attitude"]


_PANEL_TITLES = (("a", "feature errors e = s − s*", "error"), ("b", "error norm", "norm (log)"),
                 ("c", "commanded velocities (body FLU)", "m/s, rad/s"),
                 ("d", "camera position (world, ground truth) vs desired", "m"),
                 ("e", "achieved velocities (ground truth, body FLU)", "m/s, rad/s"),
                 ("f", "roll / pitch / yaw (body)", "deg"))


def _save(fig: Any, axes: Any, rec: Recording, run: GoalRun, title: str | None, out_png: str | Path) -> Path:
    """Decorate every panel, label, title and write the figure."""
    import matplotlib.pyplot as plt

    for ax, (letter, name, ylabel) in zip(axes.flat, _PANEL_TITLES, strict=True):
        _decorate(ax, run, letter, name, ylabel)
    xlabel = "sim time since goal acceptance [s]" if run.t0_known else "sim time [s]"
    for ax in axes[-1]:
        ax.set_xlabel(xlabel)
    fig.suptitle(_title(rec, run, title), fontsize=11)
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_recording(rec: Recording, out_png: str | Path, title: str | None = None) -> list[str]:
    """Draw the six panels to ``out_png``; returns the names (:data:`PANELS`) of those that had
    data (the others show "no ... recorded")."""
    import matplotlib

    matplotlib.use("Agg")  # headless, whatever the environment says
    import matplotlib.pyplot as plt

    rec = episode(rec)
    run = goal_run(rec)
    fig, axes = plt.subplots(3, 2, figsize=(13, 10.5), sharex=True, constrained_layout=True)
    ax_a, ax_b, ax_c, ax_d, ax_e, ax_f = axes.flat
    fb: list[Feedback] = rec.messages("servo/feedback")  # every goal's in the file
    states = rec.messages("state")
    drawn = [*_plot_feature_errors(ax_a, fb, run), *_plot_error_norm(ax_b, fb, run),
             *_plot_commands(ax_c, rec.messages("cmd_vel") or [f.command for f in fb], run),
             *_plot_position(ax_d, states, run), *_plot_achieved_velocity(ax_e, states, run),
             *_plot_attitude(ax_f, rec, states, run)]
    out = _save(fig, axes, rec, run, title, out_png)
    log.info("wrote %s (%s)", out, ", ".join(drawn))
    return drawn


def _desired_yaw_deg(R_world_cam_des: np.ndarray, state: Any) -> float:
    """Desired body yaw (deg) from the desired camera orientation, through the camera mount seen
    in the ground truth (body -> camera is fixed)."""
    R_wb = frames.quat_to_R(state.body.orientation)
    R_bc = R_wb.T @ frames.quat_to_R(state.camera.orientation)
    R_wb_des = R_world_cam_des @ R_bc.T
    return math.degrees(math.atan2(R_wb_des[1, 0], R_wb_des[0, 0]))
