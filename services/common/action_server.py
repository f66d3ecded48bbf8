"""The server half of an action (:mod:`services.common.action` describes the wire): goals in
through a query inbox, accepted or rejected by the application, feedback and one result on the
goal's stream and on the action's topics; cancel, preemption and status answered here.
Generic over the action's Goal/Feedback/Result (an :class:`~services.common.action.ActionType`)."""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, Literal

import zenoh
from pydantic import BaseModel

from schemas import (
    CancelRequest,
    CancelResponse,
    DecodeError,
    GoalAccepted,
    StatusRequest,
    clip,
    decode,
    encode,
)
from services.common.action import SERVO, ActionType, F, G, R, new_goal_id
from services.common.bus import Node, RateLimitedLog, TypedPublisher, query_payload, reply_err

log = logging.getLogger("ibvs.protocol")

PENDING_MAX = 256  # goals waiting for the control loop's poll(); more are answered 'busy'
RESULTS_KEPT = 64  # results kept for StatusRequest(goal_id=...)


class GoalHandle(Generic[G, F, R]):
    """One goal on the server side. Thread-safe; every method after the end is a no-op."""

    def __init__(self, server: ActionServer[G, F, R], goal_id: str, goal: G, query: zenoh.Query) -> None:
        self.server = server
        self.goal_id = goal_id
        self.goal = goal
        self._query: zenoh.Query | None = query
        self._lock = threading.Lock()
        self.state: Literal["pending", "active", "done"] = "pending"
        self.result: R | None = None
        self.accepted_stamp = 0.0
        self._last_stream_feedback = -1e9
        self.last_feedback: F | None = None  # this goal's latest, for a CANCELED/PREEMPTED result
        self.frames = 0  # feedbacks sent: one per served frame

    @property
    def done(self) -> bool:
        return self.state == "done"

    @property
    def active(self) -> bool:
        return self.state == "active"

    def _reply(self, msg: BaseModel) -> None:
        if self._query is None:
            return
        try:
            self._query.reply(self._query.key_expr, encode(msg))
        except Exception as exc:  # the stream is gone (router restart): the goal goes on, published
            self.server._warn.warning("goal %s: reply on the stream failed (%r): the client follows "
                                      "servo/feedback and servo/result", self.goal_id, exc)

    def _close_query(self) -> None:
        if self._query is not None:
            self._query.drop()
            self._query = None

    def accept(self, stamp: float = 0.0) -> None:
        """Accept; preempts the goal that was active (its stream ends PREEMPTED)."""
        self.server._activate(self, stamp)

    def reject(self, reason: str) -> None:
        """Reject with ``reason``: one error reply, then the end. Also published as a REJECTED
        result on ``servo/result`` for observers. The reason is cut to the wire's bound."""
        reason = clip(reason)
        with self._lock:
            if self.state != "pending":
                return
            self.state = "done"
            try:
                if self._query is not None:
                    reply_err(self._query, reason)
            finally:
                self._close_query()
            self.result = self.server.action.result(goal_id=self.goal_id, status="REJECTED", message=reason)
        self.server._published_result(self.result)

    def feedback(self, fb: F) -> None:
        """Publish on ``<action>/feedback`` (every call) and reply on the stream (rate-limited)."""
        with self._lock:
            if self.state != "active":
                return
            self.last_feedback, self.frames = fb, self.frames + 1
            now = time.monotonic()
            if now - self._last_stream_feedback >= self.server.stream_feedback_period_s:
                self._last_stream_feedback = now
                self._reply(self.server.action.reply(type="feedback", feedback=fb))
        self.server._published_feedback(fb)

    def finish(self, result: R) -> bool:
        """End the goal with ``result`` (the last reply). False if it had already ended."""
        with self._lock:
            if self.state == "done":
                return False
            self.state = "done"
            self.result = result
            try:
                self._reply(self.server.action.reply(type="result", result=result))
            except Exception:
                log.exception("could not send the result of %s", self.goal_id)
            finally:
                self._close_query()
        self.server._finished(self, result)
        return True


@dataclass
class ActionServer(Generic[G, F, R]):
    """Server half of ``action`` (default: :data:`~services.common.action.SERVO`), declared on a
    :class:`Node`. ``poll()`` new goals from the control loop."""

    node: Node
    stream_feedback_period_s: float = 0.05
    stale_timeout_s: float = 0.0  # told to clients in GoalAccepted (they ride out outages this long)
    on_goal: Callable[[], None] | None = None  # called (intake thread) when a goal waits for poll()
    # builds the Result of a goal the protocol ends (CANCELED, PREEMPTED): (handle, status, message)
    end_result: Callable[[GoalHandle, str, str], R] | None = None
    malformed: int = 0
    _pending: queue.Queue = field(default_factory=queue.Queue)
    _lock: threading.RLock = field(default_factory=threading.RLock)
    active_handle: GoalHandle | None = None
    # Goal.hold: the SUCCEEDED goal the controller still servoes at (its stream has ended); a
    # cancel or a newer goal ends the hold, no second result is sent
    holding: GoalHandle | None = None
    last_result: R | None = None
    last_feedback: F | None = None
    busy: int = 0
    _results: collections.OrderedDict = field(default_factory=collections.OrderedDict)
    action: ActionType[G, F, R] = SERVO  # type: ignore[assignment]

    def __post_init__(self) -> None:
        a, k = self.action, self.node.keys
        self._warn = RateLimitedLog(self.node.log)
        # every frame's feedback, for views and recorders: not encoded nor sent while none listens
        # (the goal's own client gets it on its stream)
        self.feedback_pub: TypedPublisher[F] = self.node.publisher(a.key(k, "feedback"), a.feedback,
                                                                   if_matched=True)
        self.result_pub: TypedPublisher[R] = self.node.publisher(a.key(k, "result"), a.result)
        self._goals = self.node.query_inbox(a.key(k, "goal"))
        self._servers = [self.node.serve(a.key(k, "cancel"), CancelRequest, self._on_cancel),
                         self.node.serve(a.key(k, "status"), StatusRequest, self.status)]
        self.node.counters["goals_malformed"] = lambda: self.malformed
        self.node.counters["goals_busy"] = lambda: self.busy + self._goals.busy
        self._thread = threading.Thread(target=self._intake, name=f"{a.name}-goal-intake", daemon=True)
        self._thread.start()

    # intake: decode goals off zenoh's thread, answer malformed ones at once
    def _intake(self) -> None:
        while not self.node.stopped:
            q = self._goals.recv(timeout=0.2)
            if q is None:
                continue
            try:
                goal = decode(query_payload(q), self.action.goal)
            except DecodeError as exc:
                self.malformed += 1
                self._warn.warning("malformed goal: %s", clip(str(exc), 300))
                try:
                    reply_err(q, f"malformed goal: {exc}")
                finally:
                    q.drop()
                continue
            if self._pending.qsize() >= PENDING_MAX:  # the control loop is not polling: say so
                self.busy += 1
                self._warn.warning("goal refused: %d goals already wait for the control loop (busy #%d)",
                                   PENDING_MAX, self.busy)
                try:
                    reply_err(q, f"busy: {PENDING_MAX} goals already wait for the controller; retry later")
                finally:
                    q.drop()
                continue
            self._pending.put(GoalHandle(self, new_goal_id(), goal, q))
            if self.on_goal is not None:
                self.on_goal()

    def set_complete(self, complete: bool) -> None:
        """``goal``, ``cancel`` and ``status`` complete (the server a client reaches when several
        serve this robot) or not (reached only when no complete one is there): the controller that
        holds the robot's lease is complete, a refused one is not."""
        self._goals.set_complete(complete)
        for srv in self._servers:
            srv.set_complete(complete)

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

    def hold(self, handle: GoalHandle) -> None:
        """``handle`` (finished SUCCEEDED, ``Goal.hold``) keeps the robot at its goal: until a
        cancel or a newer goal, :attr:`holding_id` names it and :meth:`hold_feedback` publishes."""
        with self._lock:
            self.holding = handle if handle.done else None

    @property
    def holding_id(self) -> str | None:
        h = self.holding
        return h.goal_id if h is not None else None

    def end_hold(self, why: str) -> bool:
        with self._lock:
            h, self.holding = self.holding, None
        if h is not None:
            log.info("hold of goal %s ended: %s", h.goal_id, why)
        return h is not None

    def hold_feedback(self, fb: F) -> None:
        """A holding goal's feedback: on the feedback topic only (the stream has ended)."""
        if self.holding is not None and fb.goal_id == self.holding.goal_id:
            self._published_feedback(fb)

    def _activate(self, handle: GoalHandle, stamp: float) -> None:
        with self._lock:
            if self.holding is not None:
                self.end_hold(f"goal {handle.goal_id} accepted")
            old = self.active
            if old is not None and old is not handle:
                old.finish(self._end(old, "PREEMPTED", f"preempted by goal {handle.goal_id}"))
            with handle._lock:
                if handle.state != "pending":
                    return
                handle.state = "active"
                handle.accepted_stamp = stamp
                handle._reply(self.action.reply(type="accepted", accepted=GoalAccepted(
                    goal_id=handle.goal_id, stamp=stamp, stale_timeout_s=self.stale_timeout_s)))
            self.active_handle = handle

    def _end(self, h: GoalHandle, status: str, message: str) -> R:
        """The result of a goal ended by the protocol, with its real figures: the server's own
        (``end_result``), else the action's (``ActionType.end_result``: servo's from the goal's
        last feedback: duration, frames, errors)."""
        if self.end_result is not None:
            try:
                return self.end_result(h, status, message)
            except Exception:
                log.exception("end_result failed for goal %s: figures from its last feedback", h.goal_id)
        return self.action.end_result(h, status, message)

    def _finished(self, handle: GoalHandle, result: R) -> None:
        with self._lock:
            if self.active_handle is handle:
                self.active_handle = None
        self._published_result(result)

    def _published_result(self, result: R) -> None:
        with self._lock:
            self.last_result = result
            self._results[result.goal_id] = result
            while len(self._results) > RESULTS_KEPT:
                self._results.popitem(last=False)
        try:
            self.result_pub.put(result)
        except Exception:
            log.exception("could not publish result")

    def _published_feedback(self, fb: F) -> None:
        self.last_feedback = fb
        try:
            self.feedback_pub.put(fb)
        except Exception:
            log.exception("could not publish feedback")

    def _on_cancel(self, req: CancelRequest) -> CancelResponse:
        with self._lock:
            h = self.active
            held = self.holding
            if h is None and held is not None and req.goal_id in (None, held.goal_id):
                self.end_hold("canceled by request")
                return CancelResponse(ok=True, goal_id=held.goal_id,
                                      message="hold ended (the goal had SUCCEEDED: no new result)")
            if h is None:
                return CancelResponse(ok=False, message="no active goal")
            if req.goal_id is not None and req.goal_id != h.goal_id:
                return CancelResponse(ok=False, goal_id=h.goal_id,
                                      message=f"goal {req.goal_id} is not the active goal")
            h.finish(self._end(h, "CANCELED", "canceled by request"))
            return CancelResponse(ok=True, goal_id=h.goal_id, message="canceled")

    def result_of(self, goal_id: str) -> R | None:
        """The result of a recent goal (the last RESULTS_KEPT), or None."""
        with self._lock:
            return self._results.get(goal_id)

    def status(self, req: StatusRequest | None = None) -> BaseModel:
        """The ``<action>/status`` reply (servo: :class:`schemas.ServoStatus`)."""
        return self.action.status_of(self, req)
