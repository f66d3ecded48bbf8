"""The goal / feedback / result protocol: the thesis' ROS action (``AprilTagIBVS.action``) on zenoh.

Wire (keys relative to ``ibvs/<robot>``):

- ``servo/goal``: the client sends a :class:`Goal` as a ``get`` (consolidation NONE). The server
  replies, in order, with :class:`GoalReply` messages: ``accepted`` (or ONE error reply carrying
  :class:`ErrorReply` with the rejection reason, then the end), ``feedback`` replies while the goal
  runs (rate-limited), exactly one ``result`` as the last reply; then the query is finished.
- A stream that ends without a result means the server was lost. The client also watches the
  server's liveliness token (``alive/controller``) so that a killed server is reported at once.
- ``servo/cancel`` (:class:`CancelRequest` -> :class:`CancelResponse`) ends the active goal with
  CANCELED. A new goal accepted while one is active preempts it: the old stream ends PREEMPTED.
- Every Feedback and Result is also published on ``servo/feedback`` and ``servo/result``;
  ``servo/status`` (:class:`StatusRequest` -> :class:`ServoStatus`) answers the current status.

The server half (:class:`ActionServer`) does no control: the controller polls it for new goals
(:meth:`ActionServer.poll`), validates, then ``accept()``s or ``reject()``s, sends ``feedback()``
and ends with ``finish()``. Cancel and preemption are completed by the protocol itself (so they
work even when no camera frames arrive); the controller sees ``handle.done`` and stops the robot.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import zenoh

from schemas import (
    CancelRequest,
    CancelResponse,
    DecodeError,
    ErrorReply,
    Feedback,
    Goal,
    GoalAccepted,
    GoalReply,
    Keys,
    Result,
    ServoStatus,
    StatusRequest,
    decode,
    encode,
)
from services.common.bus import (
    CallError,
    Node,
    RateLimitedLog,
    TypedPublisher,
    call,
    error_reason,
    query_payload,
    reply_err,
    wait_for_liveliness,
)

log = logging.getLogger("ibvs.protocol")

SERVER_SERVICE = "controller"
TERMINAL = ("SUCCEEDED", "ABORTED", "PREEMPTED", "CANCELED", "REJECTED")


def new_goal_id() -> str:
    return uuid.uuid4().hex[:12]


# -- server ---------------------------------------------------------------------------------------


class GoalHandle:
    """One goal on the server side. Thread-safe; every method after the end is a no-op."""

    def __init__(self, server: ActionServer, goal_id: str, goal: Goal, query: zenoh.Query) -> None:
        self.server = server
        self.goal_id = goal_id
        self.goal = goal
        self._query: zenoh.Query | None = query
        self._lock = threading.Lock()
        self.state: Literal["pending", "active", "done"] = "pending"
        self.result: Result | None = None
        self.accepted_stamp = 0.0
        self._last_stream_feedback = -1e9
        self.last_feedback: Feedback | None = None  # this goal's latest, for a CANCELED/PREEMPTED result
        self.frames = 0  # feedbacks sent: one per served frame

    @property
    def done(self) -> bool:
        return self.state == "done"

    @property
    def active(self) -> bool:
        return self.state == "active"

    def _reply(self, msg: GoalReply) -> None:
        if self._query is not None:
            self._query.reply(self._query.key_expr, encode(msg))

    def _close_query(self) -> None:
        if self._query is not None:
            self._query.drop()
            self._query = None

    def accept(self, stamp: float = 0.0) -> None:
        """Accept; preempts the goal that was active (its stream ends PREEMPTED)."""
        self.server._activate(self, stamp)

    def reject(self, reason: str) -> None:
        """Reject with ``reason``: one error reply, then the end. Also published as a REJECTED
        result on ``servo/result`` for observers."""
        with self._lock:
            if self.state != "pending":
                return
            self.state = "done"
            try:
                if self._query is not None:
                    reply_err(self._query, reason)
            finally:
                self._close_query()
            self.result = Result(goal_id=self.goal_id, status="REJECTED", message=reason)
        self.server._published_result(self.result)

    def feedback(self, fb: Feedback) -> None:
        """Publish on ``servo/feedback`` (every call) and reply on the stream (rate-limited)."""
        with self._lock:
            if self.state != "active":
                return
            self.last_feedback, self.frames = fb, self.frames + 1
            now = time.monotonic()
            if now - self._last_stream_feedback >= self.server.stream_feedback_period_s:
                self._last_stream_feedback = now
                self._reply(GoalReply(type="feedback", feedback=fb))
        self.server._published_feedback(fb)

    def finish(self, result: Result) -> bool:
        """End the goal with ``result`` (the last reply). False if it had already ended."""
        with self._lock:
            if self.state == "done":
                return False
            self.state = "done"
            self.result = result
            try:
                self._reply(GoalReply(type="result", result=result))
            except Exception:
                log.exception("could not send the result of %s", self.goal_id)
            finally:
                self._close_query()
        self.server._finished(self, result)
        return True


@dataclass
class ActionServer:
    """Server half, declared on a :class:`Node`. ``poll()`` new goals from the control loop."""

    node: Node
    stream_feedback_period_s: float = 0.05
    on_goal: Callable[[], None] | None = None  # called (intake thread) when a goal waits for poll()
    # builds the Result of a goal the protocol ends (CANCELED, PREEMPTED): (handle, status, message)
    end_result: Callable[[GoalHandle, str, str], Result] | None = None
    malformed: int = 0
    _pending: queue.Queue = field(default_factory=queue.Queue)
    _lock: threading.RLock = field(default_factory=threading.RLock)
    active_handle: GoalHandle | None = None
    last_result: Result | None = None
    last_feedback: Feedback | None = None

    def __post_init__(self) -> None:
        k = self.node.keys
        self._warn = RateLimitedLog(self.node.log)
        self.feedback_pub: TypedPublisher[Feedback] = self.node.publisher(k.servo_feedback, Feedback)
        self.result_pub: TypedPublisher[Result] = self.node.publisher(k.servo_result, Result)
        self._goals = self.node.query_inbox(k.servo_goal)
        self.node.serve(k.servo_cancel, CancelRequest, self._on_cancel)
        self.node.serve(k.servo_status, StatusRequest, lambda _req: self.status())
        self.node.counters["goals_malformed"] = lambda: self.malformed
        self._thread = threading.Thread(target=self._intake, name="servo-goal-intake", daemon=True)
        self._thread.start()

    # intake: decode goals off zenoh's thread, answer malformed ones at once
    def _intake(self) -> None:
        while not self.node.stopped:
            q = self._goals.recv(timeout=0.2)
            if q is None:
                continue
            try:
                goal = decode(query_payload(q), Goal)
            except DecodeError as exc:
                self.malformed += 1
                self._warn.warning("malformed goal: %s", exc)
                try:
                    reply_err(q, f"malformed goal: {exc}")
                finally:
                    q.drop()
                continue
            self._pending.put(GoalHandle(self, new_goal_id(), goal, q))
            if self.on_goal is not None:
                self.on_goal()

    def poll(self, timeout: float = 0.0) -> GoalHandle | None:
        """The next goal waiting for accept/reject, or None."""
        try:
            return self._pending.get(timeout=timeout) if timeout > 0 else self._pending.get_nowait()
        except queue.Empty:
            return None

    @property
    def active(self) -> GoalHandle | None:
        h = self.active_handle
        return h if h is not None and h.active else None

    def _activate(self, handle: GoalHandle, stamp: float) -> None:
        with self._lock:
            old = self.active
            if old is not None and old is not handle:
                old.finish(self._end(old, "PREEMPTED", f"preempted by goal {handle.goal_id}"))
            with handle._lock:
                if handle.state != "pending":
                    return
                handle.state = "active"
                handle.accepted_stamp = stamp
                handle._reply(GoalReply(type="accepted",
                                        accepted=GoalAccepted(goal_id=handle.goal_id, stamp=stamp)))
            self.active_handle = handle

    def _end(self, h: GoalHandle, status: str, message: str) -> Result:
        """The Result of a goal ended by the protocol, with its real figures: the server's own
        (``end_result``), else those of the goal's last feedback (duration, frames, errors)."""
        if self.end_result is not None:
            try:
                return self.end_result(h, status, message)
            except Exception:
                log.exception("end_result failed for goal %s: figures from its last feedback", h.goal_id)
        fb = h.last_feedback
        if fb is None:
            return Result(goal_id=h.goal_id, status=status, message=message)  # type: ignore[arg-type]
        rot = next((abs(e) for _n, unit, _s, _ss, e in fb.feature_rows() if unit == "rad"), 0.0)
        return Result(goal_id=h.goal_id, status=status, message=message,  # type: ignore[arg-type]
                      final_error=fb.error_norm, final_error_rotation=rot,
                      duration_s=max(0.0, fb.stamp - h.accepted_stamp), iterations=h.frames)

    def _finished(self, handle: GoalHandle, result: Result) -> None:
        with self._lock:
            if self.active_handle is handle:
                self.active_handle = None
        self._published_result(result)

    def _published_result(self, result: Result) -> None:
        self.last_result = result
        try:
            self.result_pub.put(result)
        except Exception:
            log.exception("could not publish result")

    def _published_feedback(self, fb: Feedback) -> None:
        self.last_feedback = fb
        try:
            self.feedback_pub.put(fb)
        except Exception:
            log.exception("could not publish feedback")

    def _on_cancel(self, req: CancelRequest) -> CancelResponse:
        with self._lock:
            h = self.active
            if h is None:
                return CancelResponse(ok=False, message="no active goal")
            if req.goal_id is not None and req.goal_id != h.goal_id:
                return CancelResponse(ok=False, goal_id=h.goal_id,
                                      message=f"goal {req.goal_id} is not the active goal")
            h.finish(self._end(h, "CANCELED", "canceled by request"))
            return CancelResponse(ok=True, goal_id=h.goal_id, message="canceled")

    def status(self) -> ServoStatus:
        h = self.active
        fb = self.last_feedback
        if h is not None:
            mine = fb if fb is not None and fb.goal_id == h.goal_id else None
            return ServoStatus(active=True, goal_id=h.goal_id, goal=h.goal,
                               phase=mine.phase if mine else "ACQUIRING", last_feedback=mine,
                               last_result=self.last_result)
        return ServoStatus(active=False, phase="IDLE", last_feedback=fb, last_result=self.last_result)


# -- client ---------------------------------------------------------------------------------------

EventKind = Literal["accepted", "rejected", "feedback", "result", "lost", "timeout"]


@dataclass(frozen=True)
class GoalEvent:
    """What the client sees. ``accepted``/``feedback``/``result`` carry the message; ``rejected``
    carries the reason in ``text``; ``lost`` (server gone, stream ended without a result) and
    ``timeout`` (no result in the wall-clock limit) are terminal and carry an explanation."""

    kind: EventKind
    accepted: GoalAccepted | None = None
    feedback: Feedback | None = None
    result: Result | None = None
    text: str = ""

    @property
    def terminal(self) -> bool:
        return self.kind in ("rejected", "result", "lost", "timeout")


class ServerUnavailable(RuntimeError):
    """No action server answered (its liveliness token is absent)."""


_END = object()


class ActionClient:
    """Client half: ``for ev in client.send(goal): ...`` until a terminal event."""

    def __init__(self, session: zenoh.Session, keys: Keys, server: str = SERVER_SERVICE) -> None:
        self.session = session
        self.keys = keys
        self.server = server

    def wait_for_server(self, timeout: float) -> bool:
        return wait_for_liveliness(self.session, self.keys.alive(self.server), timeout)

    def send(self, goal: Goal, *, wall_timeout: float | None = None,
             server_timeout: float = 5.0) -> Iterator[GoalEvent]:
        """Send ``goal``; yield events until a terminal one. Raises :class:`ServerUnavailable`
        when no server appears within ``server_timeout`` s. ``wall_timeout`` (s) defaults to
        ``max(120, 4 * goal.timeout_s + 30)``."""
        if not self.wait_for_server(server_timeout):
            raise ServerUnavailable(
                f"no servo server on {self.keys.servo_goal} (token {self.keys.alive(self.server)} "
                f"absent after {server_timeout:g} s): is the controller running?")
        if wall_timeout is None:
            wall_timeout = max(120.0, 4.0 * (goal.timeout_s or 0.0) + 30.0)
        events: queue.Queue = queue.Queue()
        cancel = zenoh.CancellationToken()

        def on_reply(r: zenoh.Reply) -> None:
            events.put(r)

        def on_alive(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                events.put("lost")

        alive_sub = self.session.liveliness().declare_subscriber(self.keys.alive(self.server), on_alive)
        # The handler's drop callback runs when the stream ends (all replies delivered).
        handler = zenoh.handlers.Callback(on_reply, lambda: events.put(_END))
        self.session.get(self.keys.servo_goal, handler, payload=encode(goal),
                         consolidation=zenoh.ConsolidationMode.NONE, timeout=wall_timeout,
                         congestion_control=zenoh.CongestionControl.BLOCK, cancellation_token=cancel)
        deadline = time.monotonic() + wall_timeout + 2.0
        accepted = False
        try:
            while True:
                left = deadline - time.monotonic()
                try:
                    item = events.get(timeout=max(0.01, left))
                except queue.Empty:
                    yield GoalEvent("timeout", text=f"no result within {wall_timeout:g} s (wall)")
                    return
                if item is _END:
                    yield GoalEvent("lost", text="server lost: the goal stream ended without a result")
                    return
                if item == "lost":
                    yield GoalEvent("lost", text=f"server lost: {self.keys.alive(self.server)} went away")
                    return
                r: zenoh.Reply = item
                if r.err is not None:
                    data = r.err.payload.to_bytes()
                    try:
                        reason = decode(data, ErrorReply).reason
                    except DecodeError:
                        reason = error_reason(r.err)
                        if reason.strip().lower() == "timeout":
                            yield GoalEvent("timeout", text=f"no result within {wall_timeout:g} s (wall)")
                        else:
                            yield GoalEvent("lost", text=f"transport error: {reason}")
                        return
                    if accepted:  # an error after acceptance is not a rejection
                        yield GoalEvent("lost", text=f"server error: {reason}")
                    else:
                        yield GoalEvent("rejected", text=reason)
                    return
                try:
                    msg = decode(r.ok.payload.to_bytes(), GoalReply)
                except DecodeError as exc:
                    log.warning("ignoring a malformed reply on the goal stream: %s", exc)
                    continue
                if msg.type == "accepted":
                    accepted = True
                    yield GoalEvent("accepted", accepted=msg.accepted)
                elif msg.type == "feedback":
                    yield GoalEvent("feedback", feedback=msg.feedback)
                else:
                    yield GoalEvent("result", result=msg.result)
                    return
        finally:
            cancel.cancel()
            try:
                alive_sub.undeclare()
            except Exception:
                pass

    def cancel(self, goal_id: str | None = None, *, timeout: float = 5.0) -> CancelResponse:
        return call(self.session, self.keys.servo_cancel, CancelRequest(goal_id=goal_id),
                    CancelResponse, timeout=timeout)

    def status(self, *, timeout: float = 5.0) -> ServoStatus:
        return call(self.session, self.keys.servo_status, StatusRequest(), ServoStatus, timeout=timeout)


__all__ = ["ActionServer", "ActionClient", "GoalHandle", "GoalEvent", "ServerUnavailable", "CallError",
           "TERMINAL"]
