"""Recording helpers that need no bus: episodes across sim resets, goal timing, CSV rows."""

from __future__ import annotations

from pathlib import Path

from schemas import (
    Features,
    Feedback,
    GoalAccepted,
    Header,
    Point2,
    Pose,
    Result,
    State,
    TagDetection,
    TagDetections,
    Twist,
    Vector3,
)
from services.task_cli.plot import episode, goal_run, plot_recording
from services.task_cli.record import Entry, Recording, flatten, rows_of

NS = "ibvs/uav"


def _state(t: float, seq: int) -> State:
    return State(header=Header(stamp=t, seq=seq), body=Pose(), linear_velocity=Vector3(),
                 angular_velocity=Vector3(), camera=Pose(position=Vector3(z=1.0 + t)))


def _fb(gid: str, t: float) -> Feedback:
    return Feedback(goal_id=gid, stamp=t, phase="SERVOING", tag_visible=True, error=Features(xn=0.1),
                    error_norm=0.1, s=Features(), s_star=Features(),
                    command=Twist(header=Header(stamp=t, seq=0)))


def two_flights() -> Recording:
    """Flight g1 (sim 0..2 s), a sim reset, flight g2 (sim 0..3 s, accepted at 0.5 s)."""
    rec = Recording(Path("two.mcap"), NS)
    ns_per_s = 10**9
    states, fbs, results, acc = [], [], [], []
    wall = 0
    for gid, dur, t_acc in (("g1", 2.0, 0.0), ("g2", 3.0, 0.5)):
        for i in range(int(dur * 10) + 1):
            t = i / 10
            wall += ns_per_s // 10
            states.append(Entry(wall, _state(t, i)))
            if t >= t_acc:
                fbs.append(Entry(wall, _fb(gid, t)))
        results.append(Entry(wall + 1, Result(goal_id=gid, status="SUCCEEDED", duration_s=dur - t_acc)))
        acc.append(Entry(wall, GoalAccepted(goal_id=gid, stamp=t_acc)))
    rec.topics = {f"{NS}/state": states, f"{NS}/servo/feedback": fbs, f"{NS}/servo/result": results}
    return rec


def test_episode_keeps_the_last_goals_flight() -> None:
    rec = two_flights()
    ep = episode(rec)
    st = ep.messages("state")
    assert st[0].header.stamp == 0.0 and st[-1].header.stamp == 3.0 and len(st) == 31
    assert {f.goal_id for f in ep.messages("servo/feedback")} == {"g2"}
    run = goal_run(ep)
    assert run.goal_id == "g2" and run.t0_known
    assert abs(run.t0 - 0.5) < 1e-9  # last feedback 3.0 - duration 2.5
    one = Recording(Path("x"), NS, topics={f"{NS}/state": ep.get("state")})
    assert episode(one) is one  # no clock jump: untouched


def test_goal_run_prefers_the_recorded_acceptance(tmp_path: Path) -> None:
    rec = two_flights()
    rec.topics[f"{NS}/servo/accepted"] = [Entry(0, GoalAccepted(goal_id="g2", stamp=0.4))]
    assert goal_run(episode(rec)).t0 == 0.4
    panels = plot_recording(rec, tmp_path / "two.png", title="two flights")
    assert panels == ["feature_errors", "error_norm", "commanded_velocity", "position",
                      "achieved_velocity", "attitude"]
    assert (tmp_path / "two.png").stat().st_size > 20_000


def test_rows_of_detections_and_flatten() -> None:
    c = Point2(u=1.0, v=2.0)
    det = TagDetection(id=3, corners=[c, c, c, c], center=c)
    rows = rows_of(Entry(7, TagDetections(header=Header(stamp=1.5, seq=9), detections=[det, det])))
    assert len(rows) == 2 and all(r["header.seq"] == 9 and r["n_detections"] == 2 for r in rows)
    assert rows[0]["detection.corners.3.v"] == 2.0 and rows[0]["log_time_ns"] == 7
    empty = rows_of(Entry(8, TagDetections(header=Header(stamp=1.6, seq=10))))
    assert empty == [{"log_time_ns": 8, "header.stamp": 1.6, "header.seq": 10, "header.frame_id": "",
                      "processing_time_ms": 0.0, "image_width": 0, "image_height": 0, "skipped_frames": 0,
                      "n_detections": 0}]
    assert flatten({"a": {"b": [1, None]}, "c": []}) == {"a.b.0": 1, "a.b.1": "", "c": ""}
