"""The client half of an action (:mod:`services.common.action` describes the wire): send a goal
and follow it to its end, riding out bus outages; cancel; status. Generic over the action's
Goal/Feedback/Result (an :class:`~services.common.action.ActionType`, default ``servo``)."""

from __future__ import annotations

import logging
import math
import queue
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Generic, Literal

import zenoh
from pydantic import BaseModel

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
from services.common.action import MAX_WALL_TIMEOUT_S, SERVER_SERVICE, SERVO, ActionType, F, G, R
from services.common.bus import CallError, call, error_reason, wait_for_liveliness

log = logging.getLogger("ibvs.protocol")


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


def check_wall_timeout(wall_timeout: float | None, goal: Goal | BaseModel) -> float:
    """The wall-clock limit of a goal (s): ``wall_timeout`` checked, or ``max(120, 4 * timeout_s + 30)``
    (``timeout_s``: the goal's own limit in sim s, for actions whose goal has one).
    ValueError for a value no clock can wait (not finite, <= 0, above MAX_WALL_TIMEOUT_S)."""
    if wall_timeout is None:
        t = getattr(goal, "timeout_s", None) or 0.0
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

    def __init__(self, client: ActionClient, goal: BaseModel, wall_timeout: float,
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
        self.topic_result: BaseModel | None = None  # <action>/result seen while the stream was alive
        self.server_gone_at: float | None = None  # the server's token went away (link up?)
        self.link_down = False
        self.outage = False  # our link dropped after acceptance: ride it out
        self.detach_reason = ""
        self.unknown = 0  # servo/status answers in a row that do not know the goal
        self.next_status = 0.0
        self._entities: list = []

    # -- step 1: subscriptions and the stream ---------------------------------------------------
    def open(self) -> None:
        c, k, q, a = self.client, self.client.keys, self.q, self.client.action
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
        self._entities.append(s.declare_subscriber(a.key(k, "feedback"), typed(a.feedback, "fb")))
        self._entities.append(s.declare_subscriber(a.key(k, "result"), typed(a.result, "res")))
        # the handler's drop callback runs when the stream ends (all replies delivered)
        handler = zenoh.handlers.Callback(lambda r: q.put(("reply", r)), lambda: q.put(("end", None)))
        s.get(a.key(k, "goal"), handler, payload=encode(self.goal),
              consolidation=zenoh.ConsolidationMode.NONE, timeout=self.wall_timeout,
              congestion_control=zenoh.CongestionControl.BLOCK, cancellation_token=self.cancel_token)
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
            fb: Feedback = item  # type: ignore[assignment]  (the action's feedback: has goal_id)
            if not self.attached and self.goal_id is not None and fb.goal_id == self.goal_id:
                yield GoalEvent("feedback", feedback=fb)
        elif tag == "res":
            res: Result = item  # type: ignore[assignment]  (the action's result: has goal_id)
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
            msg: GoalReply = decode(r.ok.payload.to_bytes(), self.client.action.reply)  # type: ignore[assignment]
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


class ActionClient(Generic[G, F, R]):
    """Client half of ``action`` (default: :data:`~services.common.action.SERVO`):
    ``for ev in client.send(goal): ...`` until a terminal event."""

    def __init__(self, session: zenoh.Session, keys: Keys, server: str = SERVER_SERVICE,
                 action: ActionType[G, F, R] = SERVO) -> None:  # type: ignore[assignment]
        self.session = session
        self.keys = keys
        self.server = server
        self.action = action

    def wait_for_server(self, timeout: float) -> bool:
        return wait_for_liveliness(self.session, self.keys.alive(self.server), timeout)

    def require_server(self, server_timeout: float) -> None:
        """:class:`ServerUnavailable` when no server's token appears within ``server_timeout`` s."""
        if not self.wait_for_server(server_timeout):
            raise ServerUnavailable(
                f"no {self.action.name} server on {self.action.key(self.keys, 'goal')} "
                f"(token {self.keys.alive(self.server)} "
                f"absent after {server_timeout:g} s): is the {self.server} running?")

    def send(self, goal: G, *, wall_timeout: float | None = None, server_timeout: float = 5.0,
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
        return call(self.session, self.action.key(self.keys, "cancel"), CancelRequest(goal_id=goal_id),
                    CancelResponse, timeout=timeout)

    def status(self, *, goal_id: str | None = None, timeout: float = 5.0) -> ServoStatus:
        """The server's status (the action's status type: servo's ServoStatus); with
        ``goal_id``, also that goal's result once it has ended."""
        return call(self.session, self.action.key(self.keys, "status"), StatusRequest(goal_id=goal_id),
                    self.action.status, timeout=timeout)  # type: ignore[return-value]
