"""Recorded footage through the loop: a recording's camera (and IMU) played back on the bus, and
today's detector and features compared with what the recording holds.

:func:`playlist` orders a recording's ``camera/image``, ``camera/info`` and ``imu`` by their
recorded reception (wall) time; :func:`play` publishes them as the robot's camera (node
``camera``, ``alive/camera``; never ``alive/vehicle``: a replay obeys no ``cmd_vel``) at the
recorded pace divided by ``speed``, the messages as recorded (their stamps and seqs unchanged).

:func:`compare` runs the project's detector in-process (the service's own
:func:`services.detector.main.process_frame` through a :class:`TagTracker`, as ``ibvs detector``
runs by default, with the recorded camera's lens) on the recorded frames and measures it against
the recorded ``tags`` (detection counts, corner differences, px) and, on frames with goal
feedback, the goal's features computed from today's corners exactly as the controller does
(:func:`services.controller.servo.measure`, attitude compensation from the recorded IMU at the
frame's stamp) against the recorded feedback.
"""

from __future__ import annotations

import bisect
import logging
import math
import statistics
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from schemas import CameraInfo, Imu, TagDetection, TagDetections
from services.common.bus import Node
from services.robot.contract import CameraContract

if TYPE_CHECKING:  # the reader is the CLI's (ibvs replay reads the file)
    from services.task_cli.mcap_reader import Recording

log = logging.getLogger("ibvs.camera")

PLAYED = ("camera/image", "camera/info", "imu")


@dataclass(frozen=True)
class Item:
    t_s: float  # recorded reception time since the first played message, wall s
    suffix: str  # key suffix: camera/image, camera/info or imu
    msg: Any


def playlist(rec: Recording) -> list[Item]:
    """The played messages in recorded order; :class:`ValueError` when there are no frames."""
    entries = [(e.log_time_ns, i, s, e.msg) for s in PLAYED for i, e in enumerate(rec.get(s))]
    if not rec.get("camera/image"):
        raise ValueError(f"{rec.path}: no camera/image in this recording (recorded with --images none?)")
    entries.sort(key=lambda x: (x[0], PLAYED.index(x[2]), x[1]))
    t0 = entries[0][0]
    return [Item((ns - t0) * 1e-9, s, m) for ns, _i, s, m in entries]


def recorded_info(rec: Recording) -> CameraInfo | None:
    infos = rec.messages("camera/info")
    return infos[0] if infos else None


@dataclass
class PlayStats:
    images: int = 0
    imu: int = 0
    infos: int = 0


def play(node: Node, items: list[Item], info: CameraInfo, *, speed: float = 1.0,
         clock: Callable[[], float] = time.monotonic) -> PlayStats:
    """Publish ``items`` at their recorded pace / ``speed`` until done or the node stops.
    ``info`` is served from the start; a recorded ``camera/info`` that differs replaces it."""
    camera = CameraContract(node, info)
    pub_imu = node.publisher(node.keys.imu, Imu, express=False)
    stats = PlayStats()
    for name in ("images", "imu", "infos"):
        node.counters[f"replayed_{name}"] = (lambda n=name: getattr(stats, n))
    camera.periodic()
    node.ready()
    t0 = clock()
    for it in items:
        wait = t0 + it.t_s / speed - clock()
        if wait > 0 and node.wait(wait):
            break
        if node.stopped:
            break
        if it.suffix == "camera/image":
            camera.publish(it.msg)
            stats.images += 1
        elif it.suffix == "imu":
            pub_imu.put(it.msg)
            stats.imu += 1
        elif _intrinsics(it.msg) != _intrinsics(camera.info):
            camera.set_info(it.msg)
            stats.infos += 1
        camera.periodic()
    return stats


def _intrinsics(info: CameraInfo) -> dict:
    return info.model_dump(exclude={"header"})


# -- compare ----------------------------------------------------------------------------------------


@dataclass
class Comparison:
    frames: int = 0  # recorded frames detected on today
    frames_with_tags: int = 0  # ... that have the recorded tags of the same seq
    same_count: int = 0  # frames where today finds as many tags as the recording
    recorded_detections: int = 0
    today_detections: int = 0
    only_recorded: int = 0  # tags (id, family) the recording has and today misses
    only_today: int = 0
    corner_px: list[float] = field(default_factory=list)  # per matched tag: its worst corner, px
    feedback_frames: int = 0  # frames with recorded goal feedback whose goal is known
    feedback_missed: int = 0  # ... where today does not see the goal's tag the feedback saw
    feature_diff: dict[str, list[float]] = field(default_factory=dict)  # name -> |today - recorded|
    feature_units: dict[str, str] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        def stats(xs: list[float]) -> dict[str, float] | None:
            if not xs:
                return None
            s = sorted(xs)
            return {"median": statistics.median(s), "p95": s[min(len(s) - 1, int(0.95 * len(s)))],
                    "max": s[-1], "n": len(s)}

        return {
            "frames": self.frames, "frames_with_tags": self.frames_with_tags, "same_count": self.same_count,
            "recorded_detections": self.recorded_detections, "today_detections": self.today_detections,
            "only_recorded": self.only_recorded, "only_today": self.only_today,
            "corner_px": stats(self.corner_px),
            "feedback_frames": self.feedback_frames, "feedback_missed": self.feedback_missed,
            "features": {k: {**(stats(v) or {}), "unit": self.feature_units.get(k, "")}
                         for k, v in self.feature_diff.items()},
        }


def corner_error_px(a: TagDetection, b: TagDetection) -> float:
    """The worst of the four corners' distances, px (same corner order on both sides)."""
    return max(math.hypot(p.u - q.u, p.v - q.v) for p, q in zip(a.corners, b.corners, strict=True))


def _by_tag(dets: Iterable[TagDetection]) -> dict[tuple[str, int], TagDetection]:
    out: dict[tuple[str, int], TagDetection] = {}
    for d in dets:
        out.setdefault((d.family, d.id), d)
    return out


class _Imus:
    """The recorded imu, looked up by stamp (the sim publishes one at each frame's exact stamp)."""

    def __init__(self, imus: list[Imu]) -> None:
        self.items = sorted(imus, key=lambda m: m.header.stamp)
        self.stamps = [m.header.stamp for m in self.items]

    def at(self, stamp: float, tol_s: float = 0.05) -> Imu | None:
        if not self.items:
            return None
        i = bisect.bisect_left(self.stamps, stamp)
        best = min((j for j in (i - 1, i) if 0 <= j < len(self.items)),
                   key=lambda j: abs(self.stamps[j] - stamp))
        return self.items[best] if abs(self.stamps[best] - stamp) <= tol_s else None


def goal_features(det: TagDetection, task, camera, imu: Imu | None, params) -> dict[str, float]:
    """The goal's features of one detection as the controller computes them (servo.step's
    measure: normalized, levelled by the imu attitude when attitude compensation is on)."""
    from services.controller.attitude import NO_TILT, leveling_rotation
    from services.controller.features import MOMENTS
    from services.controller.featureset import current_view
    from services.controller.servo import measure

    leveling = NO_TILT
    if params["attitude_compensation"] and imu is not None:
        q = imu.orientation
        n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
        if abs(n - 1.0) < 0.01:
            leveling = leveling_rotation((q.x / n, q.y / n, q.z / n, q.w / n), camera.R_body_cam)
    s, _m, pts = measure(det, camera, leveling, task.desired.a_star, task.desired.z_star)
    if task.features is MOMENTS:
        values = s.as_tuple()
    else:
        values = task.features.value(current_view(pts, task.ref), task.ref)
    return dict(zip(task.features.names, values, strict=True))


def compare(rec: Recording, *, info: CameraInfo | None = None, family: str = "36h11",
            track: bool = True) -> Comparison:
    """Today's detector and features on every recorded frame against the recording (see the module)."""
    from services.controller.camera import ControllerCamera
    from services.controller.params import Params
    from services.controller.servo import select_detection
    from services.controller.validation import GoalInvalid, validate_goal
    from services.detector.detect import Detector
    from services.detector.main import BadFrame, lens_of, process_frame
    from services.detector.tracking import TagTracker

    info = info or recorded_info(rec)
    detector = Detector(family=family)
    if info is not None:
        detector.set_lens(lens_of(info))  # as the service does: a lens' sides are fitted undistorted
    tracker = TagTracker(detector) if track else detector
    recorded = {t.header.seq: t for t in rec.messages("tags")}
    feedback = {f.seq: f for f in rec.messages("servo/feedback")}
    goals = {st.goal_id: st.goal for st in rec.messages("servo/status") if st.goal is not None}
    imus = _Imus(rec.messages("imu"))
    params = Params.load(profile="default")
    camera = ControllerCamera.from_info(info) if info is not None else None
    tasks: dict[str, Any] = {}
    c = Comparison()
    for img in rec.messages("camera/image"):
        try:
            today = process_frame(tracker, img)  # type: ignore[arg-type]
        except BadFrame as exc:
            log.warning("frame %d: %s", img.header.seq, exc)
            continue
        c.frames += 1
        rec_tags: TagDetections | None = recorded.get(img.header.seq)
        if rec_tags is None:
            continue
        c.frames_with_tags += 1
        c.recorded_detections += len(rec_tags.detections)
        c.today_detections += len(today.detections)
        c.same_count += len(rec_tags.detections) == len(today.detections)
        a, b = _by_tag(rec_tags.detections), _by_tag(today.detections)
        c.only_recorded += len(a.keys() - b.keys())
        c.only_today += len(b.keys() - a.keys())
        c.corner_px += [corner_error_px(a[k], b[k]) for k in a.keys() & b.keys()]
        fb = feedback.get(img.header.seq)
        goal = goals.get(fb.goal_id) if fb is not None else None
        if fb is None or goal is None or camera is None or not fb.tag_visible or not fb.s:
            continue
        if fb.goal_id not in tasks:
            try:
                tasks[fb.goal_id] = validate_goal(goal, params, camera)
            except GoalInvalid as exc:
                log.warning("goal %s: %s", fb.goal_id, exc)
                tasks[fb.goal_id] = None
        task = tasks[fb.goal_id]
        if task is None:
            continue
        c.feedback_frames += 1
        det = select_detection(today.detections, task.tag_id, task.tag_family)
        if det is None:
            c.feedback_missed += 1
            continue
        try:
            s = goal_features(det, task, camera, imus.at(img.header.stamp), params)
        except ValueError:
            c.feedback_missed += 1
            continue
        for name, v in s.items():
            if name in fb.s:
                c.feature_diff.setdefault(name, []).append(abs(v - fb.s[name]))
                c.feature_units[name] = fb.feature_units.get(name, "")
    return c


def format_comparison(summary: dict[str, Any]) -> list[str]:
    """The comparison as lines for a terminal."""
    s = summary
    lines = [f"frames: {s['frames']} detected on, {s['frames_with_tags']} with recorded tags; same tag "
             f"count on {s['same_count']}",
             f"detections: recorded {s['recorded_detections']}, today {s['today_detections']} (only "
             f"recorded: {s['only_recorded']}, only today: {s['only_today']})"]
    cp = s["corner_px"]
    lines.append("corner difference: no tag in both" if cp is None else
                 f"corner difference, px (worst corner per tag, {cp['n']} tags): median {cp['median']:.4f}, "
                 f"p95 {cp['p95']:.4f}, max {cp['max']:.4f}")
    lines.append(f"goal feedback frames: {s['feedback_frames']} (today misses the goal's tag on "
                 f"{s['feedback_missed']})")
    for name, f in s["features"].items():
        if f.get("n"):
            lines.append(f"  |{name} today - recorded| ({f['unit']}): median {f['median']:.3g}, "
                         f"p95 {f['p95']:.3g}, max {f['max']:.3g}")
    return lines
