"""``ibvs foxglove``: a Foxglove WebSocket server on the bus (Foxglove's SDK server).

- Channels: the recording's (:func:`services.foxglove.convert.channel_specs`), converted by the
  same :class:`~services.foxglove.convert.Converter`; log time = sim time. No ``Capability.Time``
  broadcasts: they travel on the SDK's control-plane queue, which disconnects a client that
  stalls long enough to fill it (measured: a 2 s stall at 10 Hz broadcasts); Foxglove's clock
  follows the messages' log times instead.
- No load when nobody watches: a zenoh subscriber exists only for the keys that a subscribed
  channel is made from (``ChannelSpec.deps``); with no client there is none, and a camera frame
  costs this process nothing. Queried keys (``sim/world``, ``servo/status``, ``diag/*``) are
  polled only while subscribed.
- Slow clients: camera frames wait in a latest-only slot (a newer frame replaces an unsent one)
  and the SDK's per-client queue holds ``backlog`` messages, dropping the oldest: a slow client
  gets the newest frame, not a growing delay.
- Services (json): ``<ns>/servo/goal`` (tag id, depth, x, y, yaw deg, feature set -> accepted +
  goal id, or the rejection reason; progress and result then arrive on the feedback/result
  channels); ``<ns>/servo/cancel``; ``<ns>/sim/reset`` (x, y, z m, yaw deg). All through the
  operator facade (:mod:`services.common.operator`): the same goals, units (degrees here,
  radians on the wire) and checks as ``ibvs task send`` and ``ibvs view``.
- Parameters: the controller's ``servo/params`` in Foxglove's parameter panel; a set goes
  through the controller's validation (a rejected set keeps the old values and shows the reason
  as a server status).
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import foxglove
import zenoh
from foxglove.websocket import Capability, ChannelView, Client, ServiceRequest
from pydantic import BaseModel, Field, ValidationError

from schemas import (
    SERVICES,
    CameraInfo,
    CameraInfoRequest,
    CancelResponse,
    Diagnostics,
    DiagnosticsRequest,
    Goal,
    ParamsRequest,
    ParamsResponse,
    ResetResponse,
    ServoStatus,
    StatusRequest,
    WorldInfo,
    WorldRequest,
    decode,
)
from schemas.codec import DecodeError
from services.common.bus import CallError, Node
from services.common.cli_options import requester_name
from services.common.operator import DEFAULT_FEATURES, Operator, OperatorInputError, build_goal, reset_request
from services.common.protocol import GoalEvent, ServerUnavailable
from services.foxglove.convert import ACCEPTED_SUFFIX, IMAGE_SUFFIX, Converter, wire_models

log = logging.getLogger("ibvs.foxglove")

# keys that are queried, not streamed: suffix -> (request, reply model, poll period s)
POLLED: dict[str, tuple[BaseModel, type[BaseModel], float]] = {
    "sim/world": (WorldRequest(), WorldInfo, 5.0),
    "servo/status": (StatusRequest(), ServoStatus, 1.0),
    "camera/info": (CameraInfoRequest(), CameraInfo, 1e9),  # once: it is also streamed
    **{f"diag/{s}": (DiagnosticsRequest(), Diagnostics, 2.0) for s in SERVICES},
}
QUEUE_MAX = 2000  # non-image samples waiting for conversion (oldest dropped beyond)


# -- service bodies (Foxglove's side of the wire: json) ------------------------------------------


class GoalCall(BaseModel):
    """``servo/goal`` request: the tag's desired pose in the camera frame, as ``ibvs task send``."""

    tag_id: int = Field(description="AprilTag id")
    depth: float = Field(default=1.0, description="camera height above the tag, m (tag z in the camera)")
    x: float = Field(default=0.0, description="tag x in the camera frame, m (image right)")
    y: float = Field(default=0.0, description="tag y in the camera frame, m (image down)")
    yaw: float = Field(default=0.0, description="tag yaw about the optical axis, deg")
    tag_family: str = Field(default="36h11")
    timeout_s: float | None = Field(default=None, description="abort after this many sim s")
    features: str = Field(default=DEFAULT_FEATURES, description=(
        "feature set: 'moments' (the thesis'), 'points' (needs the visp law) or a plug-in's"))

    def goal(self) -> Goal:
        """OperatorInputError names a bad argument."""
        return build_goal(self.tag_id, depth=self.depth, x=self.x, y=self.y, yaw_deg=self.yaw,
                          family=self.tag_family, features=self.features, timeout_s=self.timeout_s)


class ResetCall(BaseModel):
    """``sim/reset`` request: the body pose in the world, yaw in DEGREES as the goal's and the
    view's (the facade turns it into the wire's radians)."""

    x: float = Field(description="m, world")
    y: float = Field(description="m, world")
    z: float = Field(description="m, world (above ground)")
    yaw: float = Field(default=0.0, description="deg, about world z")


class GoalAnswer(BaseModel):
    accepted: bool
    goal_id: str = ""
    reason: str = Field(default="", description="why not, when not accepted")


class CancelCall(BaseModel):
    goal_id: str | None = Field(default=None, description="goal to cancel; empty = the active one")


def _schema(model: type[BaseModel]) -> foxglove.MessageSchema:
    return foxglove.MessageSchema(encoding="json", schema=foxglove.Schema(
        name=model.__name__, encoding="jsonschema", data=json.dumps(model.model_json_schema()).encode()))


def _bad_request(exc: ValidationError) -> str:
    e = exc.errors(include_url=False)[0]
    return f"bad request: {'.'.join(map(str, e['loc']))}: {e['msg']}"


# -- the bridge -----------------------------------------------------------------------------------


@dataclass
class BridgeStats:
    received: int = 0  # zenoh samples taken in
    images_replaced: int = 0  # unsent camera frames replaced by a newer one (latest-only)
    queue_dropped: int = 0
    malformed: int = 0
    goals: int = 0
    subscribed_keys: set[str] = field(default_factory=set)


class FoxgloveBridge:
    """The bus as a Foxglove WebSocket server. ``start()`` binds, ``close()`` stops."""

    def __init__(self, node: Node, host: str = "127.0.0.1", port: int = 8765, *, backlog: int = 32,
                 goal_answer_timeout: float = 10.0) -> None:
        self.node = node
        self.keys = node.keys
        self.host, self.port, self.backlog = host, port, backlog
        self.goal_answer_timeout = goal_answer_timeout
        self.stats = BridgeStats()
        self._models = wire_models()
        self._conv = Converter(self.keys.ns)
        self._ctx = foxglove.Context()
        self._channels: dict[str, foxglove.Channel] = {}
        self._by_id: dict[int, str] = {}
        for suffix, spec in self._conv.specs.items():
            ch = foxglove.Channel(spec.topic, message_encoding=spec.message_encoding, context=self._ctx,
                                  schema=foxglove.Schema(name=spec.schema_name, encoding=spec.schema_encoding,
                                                         data=spec.schema_data))
            self._channels[suffix] = ch
            self._by_id[ch.id()] = suffix
        self._lock = threading.Condition()
        self._watch: dict[str, set[int]] = collections.defaultdict(set)  # channel suffix -> clients
        self._zsubs: dict[str, Any] = {}
        self._image: tuple[str, bytes] | None = None
        self._q: collections.deque[tuple[str, bytes]] = collections.deque()
        self._polled_at: dict[str, float] = {}
        self._stop = threading.Event()
        self._dirty = True
        self._params_cache: dict[str, Any] = {}
        self._emit_lock = threading.Lock()  # the converter's state: worker and goal threads
        self.server: Any = None
        self._worker = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)

    # -- lifecycle -------------------------------------------------------------------------------
    def start(self) -> FoxgloveBridge:
        ns = self.keys.ns
        services = [
            foxglove.Service(f"{ns}/servo/goal", handler=self._svc_goal, schema=foxglove.ServiceSchema(
                "ibvs.GoalCall", request=_schema(GoalCall), response=_schema(GoalAnswer))),
            foxglove.Service(f"{ns}/servo/cancel", handler=self._svc_cancel, schema=foxglove.ServiceSchema(
                "ibvs.CancelCall", request=_schema(CancelCall), response=_schema(CancelResponse))),
            foxglove.Service(f"{ns}/sim/reset", handler=self._svc_reset, schema=foxglove.ServiceSchema(
                "ibvs.ResetCall", request=_schema(ResetCall), response=_schema(ResetResponse))),
        ]
        self.server = foxglove.start_server(
            name=f"aerial-ibvs {self.keys.robot}", host=self.host, port=self.port, context=self._ctx,
            capabilities=[Capability.Services, Capability.Parameters],
            supported_encodings=["json"], services=services, server_listener=self,
            message_backlog_size=self.backlog)
        self.port = self.server.port
        c = self.node.counters
        c["received"] = lambda: self.stats.received
        c["images_replaced"] = lambda: self.stats.images_replaced
        c["queue_dropped"] = lambda: self.stats.queue_dropped
        c["malformed"] = lambda: self.stats.malformed
        c["subscribed_keys"] = lambda: len(self.stats.subscribed_keys)
        c["goals"] = lambda: self.stats.goals
        self._worker.start()
        log.info("foxglove server on ws://%s:%d for %s", self.host, self.port, self.keys.all)
        return self

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            self._lock.notify_all()
        if self._worker.is_alive():
            self._worker.join(5.0)
        for key in list(self._zsubs):
            self._unsubscribe_key(key)
        if self.server is not None:
            self.server.stop()
            self.server = None

    # -- ServerListener: subscriptions decide which keys are listened to -------------------------
    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        suffix = self._by_id.get(channel.id)
        if suffix is not None:
            with self._lock:
                self._watch[suffix].add(client.id)
                if suffix in POLLED or any(d in POLLED for d in self._conv.specs[suffix].deps):
                    for d in (suffix, *self._conv.specs[suffix].deps):
                        self._polled_at.pop(d, None)  # at once for the new watcher
                self._dirty = True
                self._lock.notify_all()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        suffix = self._by_id.get(channel.id)
        if suffix is not None:
            with self._lock:
                self._watch[suffix].discard(client.id)
                if not self._watch[suffix]:
                    del self._watch[suffix]
                self._dirty = True
                self._lock.notify_all()

    def _watched(self, suffix: str) -> bool:
        return suffix in self._watch

    def _needed(self) -> set[str]:
        """Wire key suffixes some watched channel is made from."""
        return {d for s in self._watch for d in self._conv.specs[s].deps}

    # -- zenoh input -----------------------------------------------------------------------------
    def _subscribe_key(self, suffix: str) -> None:
        key = f"{self.keys.ns}/{suffix}"
        self._zsubs[suffix] = self.node.session.declare_subscriber(  # type: ignore[union-attr]
            key, lambda s, sfx=suffix: self._on_sample(sfx, s))
        self.stats.subscribed_keys.add(suffix)

    def _unsubscribe_key(self, suffix: str) -> None:
        sub = self._zsubs.pop(suffix, None)
        self.stats.subscribed_keys.discard(suffix)
        if sub is not None:
            try:
                sub.undeclare()
            except Exception:  # session closing
                pass

    def _on_sample(self, suffix: str, sample: zenoh.Sample) -> None:
        """Zenoh's thread: copy, queue, wake the worker; camera frames latest-only."""
        try:
            data = sample.payload.to_bytes()
            with self._lock:
                self.stats.received += 1
                if suffix == IMAGE_SUFFIX:
                    if self._image is not None:
                        self.stats.images_replaced += 1
                    self._image = (suffix, data)
                else:
                    if len(self._q) >= QUEUE_MAX:
                        self._q.popleft()
                        self.stats.queue_dropped += 1
                    self._q.append((suffix, data))
                self._lock.notify_all()
        except Exception:  # never raise into zenoh
            log.exception("foxglove: sample callback failed")

    # -- worker ----------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                if not self._q and self._image is None and not self._dirty:
                    self._lock.wait(0.2)
                dirty, self._dirty = self._dirty, False
                needed = self._needed()
                batch = list(self._q)
                self._q.clear()
                image, self._image = self._image, None
            try:
                if dirty:
                    self._sync_subscriptions(needed)
                for suffix, data in batch:
                    self._handle(suffix, data)
                if image is not None:  # the newest frame, after the messages that came before it
                    self._handle(*image)
                self._poll(needed)
            except Exception:
                log.exception("foxglove: bridge step failed")

    def _sync_subscriptions(self, needed: set[str]) -> None:
        streamed = {s for s in needed if s not in POLLED or s == "camera/info"}
        for s in set(self._zsubs) - streamed:
            self._unsubscribe_key(s)
        for s in streamed - set(self._zsubs):
            if s in self._models and s != ACCEPTED_SUFFIX:
                self._subscribe_key(s)

    def _poll(self, needed: set[str]) -> None:
        now = time.monotonic()
        for suffix in needed & set(POLLED):
            req, model, period = POLLED[suffix]
            if now - self._polled_at.get(suffix, -1e18) < period:
                continue
            self._polled_at[suffix] = now
            try:
                msg = self.node.call(f"{self.keys.ns}/{suffix}", req, model, timeout=1.0)
            except (CallError, Exception) as exc:  # absent service: nothing to show
                log.debug("foxglove: %s query: %r", suffix, exc)
                continue
            self._emit(suffix, msg)

    def _handle(self, suffix: str, data: bytes) -> None:
        model = self._models.get(suffix)
        if model is None:
            return
        try:
            msg = decode(data, model)
        except DecodeError as exc:
            self.stats.malformed += 1
            log.debug("foxglove: malformed %s: %s", suffix, exc)
            return
        self._emit(suffix, msg)

    def _emit(self, suffix: str, msg: BaseModel) -> None:
        with self._emit_lock:
            outs = self._conv.convert(suffix, msg, wanted=self._watched)
        for out in outs:
            self._channels[out.channel.suffix].log(out.data, log_time=out.log_time_ns)

    # -- services (the SDK calls these on its own threads, not zenoh's) --------------------------
    def _svc_goal(self, req: ServiceRequest) -> bytes:
        try:
            call = GoalCall.model_validate_json(req.payload)
            goal = call.goal()
        except ValidationError as exc:
            return GoalAnswer(accepted=False, reason=_bad_request(exc)).model_dump_json().encode()
        except OperatorInputError as exc:
            return GoalAnswer(accepted=False, reason=f"bad request: {exc}").model_dump_json().encode()
        answer: dict[str, GoalEvent] = {}
        got = threading.Event()
        op = self._operator()

        def run() -> None:
            try:
                for ev in op.send(goal, server_timeout=3.0):
                    if ev.kind == "accepted" and ev.accepted is not None:
                        self._emit(ACCEPTED_SUFFIX, ev.accepted)
                    if not got.is_set() and (ev.kind == "accepted" or ev.terminal):  # not notes
                        answer["ev"] = ev
                        got.set()
            except ServerUnavailable as exc:
                answer["ev"] = GoalEvent("lost", text=str(exc))
                got.set()
            except Exception as exc:
                answer["ev"] = GoalEvent("lost", text=f"{type(exc).__name__}: {exc}")
                got.set()

        # The stream is read to its end on this thread: feedback and result reach Foxglove on the
        # servo/feedback and servo/result channels.
        threading.Thread(target=run, name="foxglove-goal", daemon=True).start()
        self.stats.goals += 1
        if not got.wait(self.goal_answer_timeout):
            no = GoalAnswer(accepted=False, reason=f"no answer in {self.goal_answer_timeout:g} s")
            return no.model_dump_json().encode()
        ev = answer["ev"]
        if ev.kind == "accepted" and ev.accepted is not None:
            return GoalAnswer(accepted=True, goal_id=ev.accepted.goal_id).model_dump_json().encode()
        reason = ev.text or (ev.result.message if ev.result else ev.kind)
        return GoalAnswer(accepted=False, reason=reason).model_dump_json().encode()

    def _svc_cancel(self, req: ServiceRequest) -> bytes:
        try:
            call = CancelCall.model_validate_json(req.payload or b"{}")
        except ValidationError as exc:
            return CancelResponse(ok=False, message=_bad_request(exc)).model_dump_json().encode()
        try:
            resp = self._operator().cancel(call.goal_id or None, timeout=5.0)
        except CallError as exc:
            resp = CancelResponse(ok=False, message=exc.reason)
        return resp.model_dump_json().encode()

    def _svc_reset(self, req: ServiceRequest) -> bytes:
        try:
            call = ResetCall.model_validate_json(req.payload)
            request = reset_request(call.x, call.y, call.z, call.yaw)
        except ValidationError as exc:
            return ResetResponse(ok=False, message=_bad_request(exc)).model_dump_json().encode()
        except OperatorInputError as exc:
            return ResetResponse(ok=False, message=f"bad request: {exc}").model_dump_json().encode()
        try:
            resp = self._operator().reset(request, timeout=15.0)
        except CallError as exc:
            resp = ResetResponse(ok=False, message=exc.reason)
        return resp.model_dump_json().encode()

    # -- parameters: servo/params ----------------------------------------------------------------
    def _operator(self) -> Operator:
        return Operator(self.node.session, self.keys, requester_name("ibvs foxglove"))  # type: ignore[arg-type]

    def _params(self, request: ParamsRequest) -> ParamsResponse:
        resp = self._operator().request_params(request, timeout=5.0)
        if resp.params:
            self._params_cache = dict(resp.params)
        return resp

    @staticmethod
    def _as_parameters(values: dict[str, Any], names: list[str] | None = None) -> list[foxglove.Parameter]:
        return [foxglove.Parameter(k, value=v) for k, v in sorted(values.items()) if not names or k in names]

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        try:
            return self._as_parameters(self._params(ParamsRequest()).params, param_names)
        except CallError as exc:
            self._status(f"parameters: {exc.reason}")
            return []

    def on_set_parameters(self, client: Client, parameters: list[foxglove.Parameter],
                          request_id: str | None = None) -> list[foxglove.Parameter]:
        try:
            current = self._params_cache or self._params(ParamsRequest()).params
            new = {p.name: _like(p.get_value(), current.get(p.name)) for p in parameters}
            resp = self._params(ParamsRequest(set=new, requester=self._operator().requester))
        except (CallError, ValidationError) as exc:
            reason = exc.reason if isinstance(exc, CallError) else _bad_request(exc)
            self._status(f"parameters not set: {reason}")
            return self._as_parameters(self._params_cache, [p.name for p in parameters])
        if not resp.ok:
            self._status(f"parameters not set: {resp.message}")
        return self._as_parameters(resp.params)

    def _status(self, text: str) -> None:
        log.warning("foxglove: %s", text)
        if self.server is not None:
            self.server.publish_status(text, foxglove.StatusLevel.Warning)


def _like(value: Any, current: Any) -> Any:
    """JSON has one number type: an integral number for an int parameter is an int, any number
    for a float parameter a float (the controller's validation then judges the value itself)."""
    if isinstance(current, bool) or isinstance(value, bool):
        return value
    if isinstance(current, int) and isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(current, float) and isinstance(value, int):
        return float(value)
    return value
