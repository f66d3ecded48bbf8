"""The goal / feedback / result protocol: the thesis' ROS action (``AprilTagIBVS.action``) on zenoh.

Wire (keys relative to ``ibvs/<robot>``):

- ``servo/goal``: the client sends a :class:`Goal` as a ``get`` (consolidation NONE). The server
  replies, in order, with :class:`GoalReply` messages: ``accepted`` (or ONE error reply carrying
  :class:`ErrorReply` with the rejection reason, then the end), ``feedback`` replies while the goal
  runs (rate-limited), exactly one ``result`` as the last reply; then the query is finished.
- A stream that ends without a result, or the server's liveliness token (``alive/controller``)
  going away while the client's own link to the router is up, means the server was lost: reported
  at once. A BUS OUTAGE (the client's link to the router dropped: router restart) is ridden out
  for the goal's stale timeout (``GoalAccepted.stale_timeout_s``, the time the server itself keeps
  the goal without input): the client follows the goal on ``servo/feedback`` / ``servo/result``,
  re-attaches to it by id through ``servo/status`` once the bus is back, and reports the server
  lost only when the outage outlasts that timeout.
- ``servo/cancel`` (:class:`CancelRequest` -> :class:`CancelResponse`) ends the active goal with
  CANCELED. A new goal accepted while one is active preempts it: the old stream ends PREEMPTED.
- Every Feedback and Result is also published on ``servo/feedback`` and ``servo/result``;
  ``servo/status`` (:class:`StatusRequest` -> :class:`ServoStatus`) answers the current status,
  and with ``StatusRequest.goal_id`` the result of that goal after the fact (recent ones kept).
- Every query is answered: a full inbox answers ``busy`` at once (counted in diagnostics).

The server half (:class:`ActionServer`) does no control: the controller polls it for new goals
(:meth:`ActionServer.poll`), validates, then ``accept()``s or ``reject()``s, sends ``feedback()``
and ends with ``finish()``. Cancel and preemption are completed by the protocol itself (so they
work even when no camera frames arrive); the controller sees ``handle.done`` and stops the robot.
"""

from __future__ import annotations

import collections
import logging
import math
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
    clip,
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
PENDING_MAX = 256  # goals waiting for the control loop's poll(); more are answered 'busy'
RESULTS_KEPT = 64  # results kept for StatusRequest(goal_id=...)
MAX_WALL_TIMEOUT_S = 1e6  # s (11.6 days): the longest wait a client accepts (zenoh/threading limits)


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
    stale_timeout_s: float = 0.0  # told to clients in GoalAccepted (they ride out outages this long)
    on_goal: Callable[[], None] | None = None  # called (intake thread) when a goal waits for poll()
    # builds the Result of a goal the protocol ends (CANCELED, PREEMPTED): (handle, status, message)
    end_result: Callable[[GoalHandle, str, str], Result] | None = None
    malformed: int = 0
    _pending: queue.Queue = field(default_factory=queue.Queue)
    _lock: threading.RLock = field(default_factory=threading.RLock)
    active_handle: GoalHandle | None = None
    last_result: Result | None = None
    last_feedback: Feedback | None = None
    busy: int = 0
    _results: collections.OrderedDict = field(default_factory=collections.OrderedDict)

    def __post_init__(self) -> None:
        k = self.node.keys
        self._warn = RateLimitedLog(self.node.log)
        self.feedback_pub: TypedPublisher[Feedback] = self.node.publisher(k.servo_feedback, Feedback)
        self.result_pub: TypedPublisher[Result] = self.node.publisher(k.servo_result, Result)
        self._goals = self.node.query_inbox(k.servo_goal)
        self._servers = [self.node.serve(k.servo_cancel, CancelRequest, self._on_cancel),
                         self.node.serve(k.servo_status, StatusRequest, self.status)]
        self.node.counters["goals_malformed"] = lambda: self.malformed
        self.node.counters["goals_busy"] = lambda: self.busy + self._goals.busy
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
        """``servo/goal``, ``servo/cancel`` and ``servo/status`` complete (the server a client
        reaches when several serve this robot) or not (reached only when no complete one is there):
        the controller that holds the robot's lease is complete, a refused one is not."""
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
                handle._reply(GoalReply(type="accepted", accepted=GoalAccepted(
                    goal_id=handle.goal_id, stamp=stamp, stale_timeout_s=self.stale_timeout_s)))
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
        with self._lock:
            self.last_result = result
            self._results[result.goal_id] = result
            while len(self._results) > RESULTS_KEPT:
                self._results.popitem(last=False)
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

    def result_of(self, goal_id: str) -> Result | None:
        """The result of a recent goal (the last RESULTS_KEPT), or None."""
        with self._lock:
            return self._results.get(goal_id)

    def status(self, req: StatusRequest | None = None) -> ServoStatus:
        h = self.active
        fb = self.last_feedback
        asked = self.result_of(req.goal_id) if req is not None and req.goal_id else None
        if h is not None:
            mine = fb if fb is not None and fb.goal_id == h.goal_id else None
            return ServoStatus(active=True, goal_id=h.goal_id, goal=h.goal,
                               phase=mine.phase if mine else "ACQUIRING", last_feedback=mine,
                               last_result=self.last_result, goal_result=asked)
        return ServoStatus(active=False, phase="IDLE", last_feedback=fb, last_result=self.last_result,
                           goal_result=asked)


# -- client ---------------------------------------------------------------------------------------

EventKind = Literal["accepted", "rejected", "feedback", "result", "lost", "timeout", "outage", "reattached"]


@dataclass(frozen=True)
class GoalEvent:
    """What the client sees. ``accepted``/``feedback``/``result`` carry the message; ``rejected``
    carries the reason in ``text``; ``lost`` (server gone, stream ended without a result) and
    ``timeout`` (no result in the wall-clock limit) are terminal and carry an explanation.
    ``outage`` (the bus went away: riding it out) and ``reattached`` (the goal found again by id
    after an outage) are notes in ``text``, not terminal."""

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
DEFAULT_OUTAGE_S = 5.0  # the controller's default stale_timeout: used when the server did not say
LINK_GRACE_S = 0.3  # after the server's token goes away: time for our own link loss to show


def check_wall_timeout(wall_timeout: float | None, goal: Goal) -> float:
    """The wall-clock limit of a goal (s): ``wall_timeout`` checked, or ``max(120, 4 * timeout_s + 30)``.
    ValueError for a value no clock can wait (not finite, <= 0, above MAX_WALL_TIMEOUT_S)."""
    if wall_timeout is None:
        t = goal.timeout_s or 0.0
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"goal timeout_s {t!r} is not a finite positive number")
        return min(MAX_WALL_TIMEOUT_S, max(120.0, 4.0 * t + 30.0))
    if not math.isfinite(wall_timeout) or not 0 < wall_timeout <= MAX_WALL_TIMEOUT_S:
        raise ValueError(f"wall timeout {wall_timeout!r} s is not in (0, {MAX_WALL_TIMEOUT_S:g}] s")
    return float(wall_timeout)


class _GoalFollower:
    """One goal on the client side, in named steps: :meth:`open` (subscriptions, then the goal
    stream), :meth:`events` (the loop), :meth:`close`. Everything zenoh calls back with goes into
    one queue; the loop alone decides.

    Attached: the goal stream delivers accepted / feedback / result. Detached (the stream ended
    or the bus dropped after acceptance): feedback and the result come from ``servo/feedback`` /
    ``servo/result`` filtered by the goal id, and ``servo/status`` is asked for the goal by id,
    until the outage deadline (the goal's stale timeout)."""

    def __init__(self, client: ActionClient, goal: Goal, wall_timeout: float,
                 outage_timeout: float | None) -> None:
        self.client = client
        self.goal = goal
        self.wall_timeout = wall_timeout
        self.outage_timeout = outage_timeout
        self.q: queue.Queue = queue.Queue()
        self.cancel_token = zenoh.CancellationToken()
        self.goal_id: str | None = None
        self.stale_timeout = 0.0
        self.attached = False  # the goal stream is alive
        self.detached_until: float | None = None  # outage deadline (monotonic) while detached
        self.topic_result: Result | None = None  # servo/result seen while the stream was alive
        self.server_gone_at: float | None = None  # the server's token went away (link up?)
        self.link_down = False
        self.outage = False  # our link dropped after acceptance: ride it out
        self.detach_reason = ""
        self.unknown = 0  # servo/status answers in a row that do not know the goal
        self.next_status = 0.0
        self._entities: list = []

    # -- step 1: subscriptions and the stream ---------------------------------------------------
    def open(self) -> None:
        c, k, q = self.client, self.client.keys, self.q
        alive_key = k.alive(c.server)

        def on_alive(sample: zenoh.Sample) -> None:
            q.put(("alive", sample.kind == zenoh.SampleKind.PUT))

        def on_transport(ev: object) -> None:
            t = getattr(ev, "transport", None)
            if t is not None and "router" in str(getattr(t, "whatami", "")).lower():
                q.put(("link", "put" in str(getattr(ev, "kind", "")).lower()))

        def typed(model: type, tag: str) -> Callable[[zenoh.Sample], None]:
            def cb(sample: zenoh.Sample) -> None:
                try:
                    q.put((tag, decode(sample.payload.to_bytes(), model)))
                except DecodeError:
                    pass
            return cb

        s = c.session
        self._entities.append(s.liveliness().declare_subscriber(alive_key, on_alive))
        try:
            self._entities.append(s.info.declare_transport_events_listener(on_transport, history=False))
        except Exception:  # older zenoh: an outage then looks like a lost server
            log.debug("no transport events: bus outages cannot be told from a lost server")
        self._entities.append(s.declare_subscriber(k.servo_feedback, typed(Feedback, "fb")))
        self._entities.append(s.declare_subscriber(k.servo_result, typed(Result, "res")))
        # the handler's drop callback runs when the stream ends (all replies delivered)
        handler = zenoh.handlers.Callback(lambda r: q.put(("reply", r)), lambda: q.put(("end", None)))
        s.get(k.servo_goal, handler, payload=encode(self.goal), consolidation=zenoh.ConsolidationMode.NONE,
              timeout=self.wall_timeout, congestion_control=zenoh.CongestionControl.BLOCK,
              cancellation_token=self.cancel_token)
        self.attached = True

    def close(self) -> None:
        self.cancel_token.cancel()
        for ent in reversed(self._entities):
            try:
                ent.undeclare()
            except Exception:
                pass
        self._entities.clear()

    # -- step 2: the loop -------------------------------------------------------------------------
    def events(self) -> Iterator[GoalEvent]:
        deadline = time.monotonic() + self.wall_timeout + 2.0
        while True:
            now = time.monotonic()
            if now >= deadline:
                yield GoalEvent("timeout", text=f"no result within {self.wall_timeout:g} s (wall)")
                return
            wait = deadline - now
            if self.detached_until is not None or self.server_gone_at is not None:
                wait = min(wait, 0.05)
            try:
                tag, item = self.q.get(timeout=max(0.01, wait))
            except queue.Empty:
                tag, item = "tick", None
            for ev in self._handle(tag, item):
                yield ev
                if ev.terminal:
                    return

    def _handle(self, tag: str, item: object) -> Iterator[GoalEvent]:
        if tag == "reply":
            yield from self._on_reply(item)  # type: ignore[arg-type]
        elif tag == "end":
            yield from self._on_stream_end()
        elif tag == "alive":
            if not item and self.server_gone_at is None:
                self.server_gone_at = time.monotonic()
            elif item:
                self.server_gone_at = None
        elif tag == "link":
            yield from self._on_link(bool(item))
        elif tag == "fb":
            fb: Feedback = item  # type: ignore[assignment]
            if not self.attached and self.goal_id is not None and fb.goal_id == self.goal_id:
                yield GoalEvent("feedback", feedback=fb)
        elif tag == "res":
            res: Result = item  # type: ignore[assignment]
            if self.goal_id is not None and res.goal_id == self.goal_id:
                if self.attached:  # the stream's own result follows its last feedback: wait for it
                    self.topic_result = res
                else:
                    yield GoalEvent("result", result=res)
        yield from self._check_server_gone()
        yield from self._check_detached()

    def _on_reply(self, r: zenoh.Reply) -> Iterator[GoalEvent]:
        if r.err is not None:
            data = r.err.payload.to_bytes()
            try:
                reason = decode(data, ErrorReply).reason
            except DecodeError:  # zenoh's own error: e.g. 'Timeout'
                reason = error_reason(r.err)
                if reason.strip().lower() == "timeout":
                    yield GoalEvent("timeout", text=f"no result within {self.wall_timeout:g} s (wall)")
                elif self.goal_id is None:
                    yield GoalEvent("lost", text=f"transport error: {clip(reason, 300)}")
                else:
                    self._detach(f"transport error: {clip(reason, 300)}")
                return
            if self.goal_id is not None:  # an error after acceptance is not a rejection
                yield GoalEvent("lost", text=f"server error: {reason}")
            else:
                yield GoalEvent("rejected", text=reason)
            return
        try:
            msg = decode(r.ok.payload.to_bytes(), GoalReply)
        except DecodeError as exc:
            log.warning("ignoring a malformed reply on the goal stream: %s", clip(str(exc), 300))
            return
        if msg.type == "accepted" and msg.accepted is not None:
            self.goal_id = msg.accepted.goal_id
            self.stale_timeout = msg.accepted.stale_timeout_s
            yield GoalEvent("accepted", accepted=msg.accepted)
        elif msg.type == "feedback":
            yield GoalEvent("feedback", feedback=msg.feedback)
        else:
            yield GoalEvent("result", result=msg.result)

    def _on_stream_end(self) -> Iterator[GoalEvent]:
        self.attached = False
        if self.goal_id is None:
            if self.server_gone_at is None and self.client.wait_for_server(0.5):
                # The server's token is still there but the goal got no answer at all: what a
                # router's access list does to a session that may not send goals.
                yield GoalEvent("lost", text=(
                    f"no answer to the goal although {self.client.keys.alive(self.client.server)} is "
                    "alive: the router may deny this session goals (access list: an observer's "
                    "credentials?), or the reply was lost"))
            else:
                yield GoalEvent("lost", text="server lost: the goal stream ended without a reply")
        elif self.topic_result is not None:  # the stream lost its last reply; servo/result had it
            yield GoalEvent("result", result=self.topic_result)
        else:
            # the server ended it without a result (killed: its token goes too, see
            # _check_server_gone), or the bus dropped it (our link goes down): follow by id
            self._detach("the goal stream ended without a result")

    def _on_link(self, up: bool) -> Iterator[GoalEvent]:
        self.link_down = not up
        if up:
            self.next_status = 0.0  # ask for the goal at once
            return
        if self.goal_id is not None and not self.outage:
            self.outage = True
            self.detached_until = None  # the outage's own deadline, from now
            self._detach("the link to the router dropped")
            yield GoalEvent("outage", text=(
                f"bus outage: riding it out for up to {self._outage_s():g} s (the goal's stale timeout)"))

    # -- detached: follow by id until the outage deadline ------------------------------------------
    def _outage_s(self) -> float:
        if self.outage_timeout is not None:
            return self.outage_timeout
        return self.stale_timeout if self.stale_timeout > 0 else DEFAULT_OUTAGE_S

    def _detach(self, why: str) -> None:
        self.attached = False
        if self.detached_until is None:
            self.detached_until = time.monotonic() + self._outage_s()
            self.detach_reason = why
            self.next_status = time.monotonic() + 0.05

    def _check_server_gone(self) -> Iterator[GoalEvent]:
        """The server's token went away while our own link stayed up (no outage): lost at once."""
        t = self.server_gone_at
        if t is None or self.link_down or self.outage:
            return
        if time.monotonic() - t >= LINK_GRACE_S:
            key = self.client.keys.alive(self.client.server)
            yield GoalEvent("lost", text=f"server lost: {key} went away")

    def _check_detached(self) -> Iterator[GoalEvent]:
        until = self.detached_until
        if until is None:
            return
        now = time.monotonic()
        if not self.link_down and now >= self.next_status:
            self.next_status = now + 0.25
            ev = self._ask_status()
            if ev is not None:
                yield ev
                return
        if now >= until:
            yield GoalEvent("lost", text=(
                f"server lost: {self.detach_reason}, and goal {self.goal_id} was not found again "
                f"within {self._outage_s():g} s"))

    def _ask_status(self) -> GoalEvent | None:
        """Look the goal up by id: its result (terminal), a re-attach note, a lost server that
        does not know it (twice in a row: a result may be on its way), or None (no answer)."""
        try:
            st = self.client.status(goal_id=self.goal_id, timeout=0.5)
        except CallError:
            return None
        if st.goal_result is not None:
            return GoalEvent("result", result=st.goal_result)
        if st.active and st.goal_id == self.goal_id:
            was_outage = self.outage
            self.detached_until = None
            self.server_gone_at = None
            self.outage = False
            self.unknown = 0
            return GoalEvent("reattached", text=(
                f"bus back: following goal {self.goal_id} again" if was_outage else
                f"goal stream lost: following goal {self.goal_id} by id"))
        self.unknown += 1
        if self.unknown >= 2:
            return GoalEvent("lost", text=f"server lost: it does not know goal {self.goal_id} any more")
        return None


class ActionClient:
    """Client half: ``for ev in client.send(goal): ...`` until a terminal event."""

    def __init__(self, session: zenoh.Session, keys: Keys, server: str = SERVER_SERVICE) -> None:
        self.session = session
        self.keys = keys
        self.server = server

    def wait_for_server(self, timeout: float) -> bool:
        return wait_for_liveliness(self.session, self.keys.alive(self.server), timeout)

    def require_server(self, server_timeout: float) -> None:
        """:class:`ServerUnavailable` when no server's token appears within ``server_timeout`` s."""
        if not self.wait_for_server(server_timeout):
            raise ServerUnavailable(
                f"no servo server on {self.keys.servo_goal} (token {self.keys.alive(self.server)} "
                f"absent after {server_timeout:g} s): is the controller running?")

    def send(self, goal: Goal, *, wall_timeout: float | None = None, server_timeout: float = 5.0,
             outage_timeout: float | None = None) -> Iterator[GoalEvent]:
        """Send ``goal``; yield events until a terminal one. Raises :class:`ServerUnavailable`
        when no server appears within ``server_timeout`` s, ValueError for a wall timeout no
        clock can wait. ``wall_timeout`` (s) defaults to ``max(120, 4 * goal.timeout_s + 30)``;
        ``outage_timeout`` (s) to the goal's stale timeout told by the server."""
        wall = check_wall_timeout(wall_timeout, goal)
        self.require_server(server_timeout)
        follower = _GoalFollower(self, goal, wall, outage_timeout)
        try:
            follower.open()
            yield from follower.events()
        finally:
            follower.close()

    def cancel(self, goal_id: str | None = None, *, timeout: float = 5.0) -> CancelResponse:
        return call(self.session, self.keys.servo_cancel, CancelRequest(goal_id=goal_id),
                    CancelResponse, timeout=timeout)

    def status(self, *, goal_id: str | None = None, timeout: float = 5.0) -> ServoStatus:
        """The server's status; with ``goal_id``, also that goal's result once it has ended."""
        return call(self.session, self.keys.servo_status, StatusRequest(goal_id=goal_id), ServoStatus,
                    timeout=timeout)


__all__ = ["ActionServer", "ActionClient", "GoalHandle", "GoalEvent", "ServerUnavailable", "CallError",
           "TERMINAL"]
