"""The one way every service and command talks to zenoh.

- :func:`make_config` / :func:`open_session`: client mode, endpoint from ``--endpoint`` or
  ``IBVS_ENDPOINT`` (default ``tcp/127.0.0.1:7447``) or a zenoh config file (``--zenoh-config`` /
  ``ZENOH_CONFIG``), waiting for the router with retry, multicast scouting off, scouting delay 0,
  shared memory off unless asked for. Why each (measured, eclipse-zenoh 1.10.2): zenoh's default
  scouting delay makes every ``open()`` sleep 500 ms; multicast and gossip scouting are useless
  with explicit endpoints (and Docker networks carry no multicast); with the ``connect/retry``
  below (inserted as one object: 100 ms doubling to 1 s) a client reconnects by itself within
  ~0.2 s of a router restart, its subscribers re-declared; shared memory (``IBVS_SHM=1``; off by
  default) carries only the buffers that :mod:`services.common.shm` allocates
  (camera frames: ``Node.publisher(..., shm=True)``): zenoh's implicit promotion of every payload
  >= 3 KB is off, the path of the silent drops reported upstream (see that module). With no config
  file, the credentials of a closed bus this user's ``ibvs up`` made for that endpoint are used
  (:mod:`services.common.credentials`).
- :class:`Node`: a session, the service's liveliness token ``alive/<service>``, typed publishers,
  subscribers and queryables, and SIGINT/SIGTERM ending in a clean close.

Zenoh callbacks run on zenoh's threads: ours only decode and append to a bounded deque (never block,
never call zenoh). A malformed payload is counted and logged (rate-limited), never raised.
"""

from __future__ import annotations

import collections
import gc
import json
import logging
import os
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, TypeVar

import zenoh
from pydantic import BaseModel

from schemas import (
    ChannelStats,
    DecodeError,
    Diagnostics,
    DiagnosticsRequest,
    ErrorReply,
    Keys,
    clip,
    decode,
    encode,
)
from schemas.codec import encode_parts
from services.common.shm import MIN_BYTES as SHM_MIN_BYTES
from services.common.shm import ShmWriter
from services.common.signals import StopOnSignals

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
ENV_ENDPOINT = "IBVS_ENDPOINT"
ENV_ROBOT = "IBVS_ROBOT"
ENV_ZENOH_CONFIG = "ZENOH_CONFIG"
ENV_SHM = "IBVS_SHM"

M = TypeVar("M", bound=BaseModel)


class BusError(RuntimeError):
    """The bus could not be reached (router down, bad endpoint, bad config file)."""


@dataclass(frozen=True)
class BusSettings:
    """Where and as whom to connect. Build with :meth:`from_env` to honour the environment."""

    robot: str = "uav"
    endpoint: str = DEFAULT_ENDPOINT
    config_file: Path | None = None
    shm: bool = False

    @classmethod
    def from_env(cls, robot: str | None = None, endpoint: str | None = None,
                 config_file: str | Path | None = None, shm: bool | None = None) -> BusSettings:
        cfg = config_file or os.environ.get(ENV_ZENOH_CONFIG) or None
        return cls(
            robot=robot or os.environ.get(ENV_ROBOT) or "uav",
            endpoint=endpoint or os.environ.get(ENV_ENDPOINT) or DEFAULT_ENDPOINT,
            config_file=Path(cfg) if cfg else None,
            shm=bool(shm) if shm is not None else os.environ.get(ENV_SHM, "0") in ("1", "true", "yes"),
        )

    @property
    def keys(self) -> Keys:
        return Keys(self.robot)


def _insert(cfg: zenoh.Config, key: str, value: object) -> None:
    cfg.insert_json5(key, json.dumps(value))


def make_config(settings: BusSettings | None = None, *, mode: str = "client",
                listen: list[str] | None = None, connect_timeout_ms: int = 1000) -> zenoh.Config:
    """A zenoh config for this project. A config file, when given, is the base; our settings for
    scouting, retry and shared memory are applied on top unless the file sets the endpoints."""
    s = settings or BusSettings.from_env()
    config_file = s.config_file
    if config_file is None and mode == "client":
        # a closed bus made by this user's `ibvs up` on that endpoint: log in as `tools`
        from services.common.credentials import find_client_file

        config_file = find_client_file(s.endpoint)
    if config_file is not None:
        try:
            cfg = zenoh.Config.from_file(str(config_file))
        except Exception as exc:
            raise BusError(f"cannot read zenoh config file {config_file}: {exc}") from None
        try:
            has_endpoints = bool(json.loads(cfg.get_json("connect/endpoints")))
        except Exception:
            has_endpoints = False
    else:
        cfg = zenoh.Config()
        has_endpoints = False
    _insert(cfg, "mode", mode)
    _insert(cfg, "scouting/multicast/enabled", False)
    _insert(cfg, "scouting/gossip/enabled", False)
    _insert(cfg, "scouting/delay", 0)
    _insert(cfg, "transport/shared_memory/enabled", bool(s.shm))
    if s.shm:  # only our own buffers (services/common/shm.py), never zenoh's implicit copies
        _insert(cfg, "transport/shared_memory/transport_optimization/enabled", False)
    if mode == "router":
        _insert(cfg, "listen/endpoints", listen or [s.endpoint])
        _insert(cfg, "adminspace/enabled", True)
    else:
        if not has_endpoints:
            _insert(cfg, "connect/endpoints", [s.endpoint])
        _insert(cfg, "connect/timeout_ms", connect_timeout_ms)
        # Reconnect by ourselves after a router restart (measured: ~0.2 s).
        _insert(cfg, "connect/retry", {"period_init_ms": 100, "period_max_ms": 1000,
                                       "period_increase_factor": 2})
    return cfg


def open_session(settings: BusSettings | None = None, *, wait_s: float | None = None,
                 stop: threading.Event | None = None) -> zenoh.Session:
    """Open a client session, retrying until the router answers.

    ``wait_s=None`` waits forever (services); a number gives up after that long with
    :class:`BusError` (commands). ``stop`` aborts the wait (SIGTERM during start-up).
    """
    s = settings or BusSettings.from_env()
    deadline = None if wait_s is None else time.monotonic() + wait_s
    warned = False
    while True:
        try:
            return zenoh.open(make_config(s, connect_timeout_ms=500))
        except BusError:
            raise
        except Exception as exc:  # zenoh.ZError and friends
            if deadline is not None and time.monotonic() >= deadline:
                if _port_open(s.endpoint):  # something listens: a router that refused our credentials
                    raise BusError(f"the zenoh router at {s.endpoint} refused this session "
                                   f"({_zenoh_reason(exc)}): it requires a user and password (a "
                                   f"closed bus of another user, or a deployment's); give "
                                   f"the right ones in a config file (--zenoh-config / {ENV_ZENOH_CONFIG}, "
                                   f"docs/deploy.md); or it listens but is too busy or hung to "
                                   f"answer{_implicit_login(s)}") from None
                raise BusError(f"no zenoh router at {s.endpoint} ({_zenoh_reason(exc)})") from None
            if not warned:
                # services wait forever and say so; commands fail after wait_s with one line
                log.log(logging.WARNING if wait_s is None else logging.DEBUG,
                        "waiting for the zenoh router at %s ...", s.endpoint)
                warned = True
            if stop is not None and stop.wait(0.2):
                raise BusError("stopped while waiting for the router") from None
            if stop is None:
                time.sleep(0.2)


def _implicit_login(s: BusSettings) -> str:
    """What a refused session logged in with when no config file was given: a closed run's file
    found by endpoint (an open router refuses a client with credentials too)."""
    if s.config_file is not None:
        return ""
    from services.common.credentials import find_client_file

    found = find_client_file(s.endpoint)
    return (f"; it logged in with {found}, the file of this user's closed run on that endpoint: if "
            f"that run has ended and this router is an open one, remove {found.parent}") if found else ""


def _port_open(endpoint: str) -> bool:
    """True when a TCP/TLS endpoint's port accepts a connection (to tell 'no router' from 'router
    refused us')."""
    import socket

    m = re.match(r"^(?:tcp|tls)/(\[[^\]]+\]|[^:/]+):(\d+)", endpoint)
    if not m:
        return False
    try:
        with socket.create_connection((m.group(1).strip("[]"), int(m.group(2))), timeout=0.5):
            return True
    except OSError:
        return False


def _zenoh_reason(exc: BaseException) -> str:
    """zenoh's error text without the Rust source location."""
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()


class RateLimitedLog:
    """Log at most one message per ``period_s`` per instance, counting the ones suppressed."""

    def __init__(self, logger: logging.Logger, period_s: float = 2.0) -> None:
        self._log = logger
        self._period = period_s
        self._last = -1e9
        self._suppressed = 0
        self._lock = threading.Lock()

    def warning(self, msg: str, *args: object) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last < self._period:
                self._suppressed += 1
                return
            n, self._suppressed, self._last = self._suppressed, 0, now
        if n:
            msg = msg + f" (+{n} similar suppressed)"
        self._log.warning(msg, *args)


class TypedPublisher(Generic[M]):
    """Publishes one model type on one key. With ``shm`` (a :class:`ShmWriter`) each message is
    written into a shared-memory buffer (same bytes; the plain way when that fails).

    ``if_matched``: a message that no subscriber would get (zenoh's matching status, kept by a
    matching listener) is counted but neither encoded nor handed to zenoh, which would drop it
    at this publisher anyway: for streams nobody may be watching (the sim's ground truth), where
    that still cost ~0.1 ms a message here (docs/speed.md)."""

    def __init__(self, session: zenoh.Session, key: str, model: type[M], *, reliable: bool,
                 express: bool | None = None, shm: ShmWriter | None = None, if_matched: bool = False) -> None:
        self.key = key
        self.model = model
        cc = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
        self._pub = session.declare_publisher(key, congestion_control=cc,
                                              express=reliable if express is None else express)
        self.shm = shm
        self.count = 0  # messages put, sent or (if_matched) not wanted by anyone
        self.unmatched = 0  # of them, not sent: no subscriber matched
        self._matched = True
        self._matching = None
        if if_matched:
            self._matching = self._pub.declare_matching_listener(self._on_matching)
            self._matched = bool(self._pub.matching_status.matching)

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:  # zenoh's thread
        self._matched = bool(status.matching)

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.model):
            raise TypeError(f"{self.key} carries {self.model.__name__}, not {type(msg).__name__}")
        self.count += 1
        if not self._matched:
            self.unmatched += 1
            return
        payload = self.shm.payload(encode_parts(msg)) if self.shm is not None else None
        self._pub.put(payload if payload is not None else encode(msg))

    def undeclare(self) -> None:
        for entity in (self._matching, self._pub):
            try:
                if entity is not None:
                    entity.undeclare()
            except Exception:  # already closed with its session
                pass


def _in_shm(payload: zenoh.ZBytes) -> bool:
    """The payload came in a shared-memory buffer (zenoh's ``as_shm`` is marked unstable: a
    build without it only loses the counter, never the message)."""
    try:
        return payload.as_shm() is not None
    except Exception:
        return False


class TypedSubscriber(Generic[M]):
    """Decodes every sample into ``model``; malformed ones are counted in :attr:`malformed`.

    ``latest_only=True`` keeps only the newest message (camera frames): older unread ones are
    counted in :attr:`dropped`. Otherwise a FIFO of ``depth``: overflow drops the oldest (and
    counts it) rather than blocking zenoh's thread. ``on_message`` is called on zenoh's thread
    instead of queueing: it must be quick and must not call zenoh.
    """

    def __init__(self, session: zenoh.Session, key: str, model: type[M], *, latest_only: bool = False,
                 depth: int = 64, on_message: Callable[[M], None] | None = None,
                 logger: logging.Logger | None = None) -> None:
        self.key = key
        self.model = model
        self.received = 0
        self.malformed = 0
        self.dropped = 0
        self.shm = 0  # samples that came in a shared-memory buffer
        self.last_error: str | None = None
        self._q: collections.deque[M] = collections.deque(maxlen=1 if latest_only else depth)
        self._cv = threading.Condition()
        self._woken = False
        self._on_message = on_message
        self._warn = RateLimitedLog(logger or log)
        self._sub = session.declare_subscriber(key, self._callback)

    def _callback(self, sample: zenoh.Sample) -> None:
        try:
            payload = sample.payload
            if len(payload) >= SHM_MIN_BYTES and _in_shm(payload):  # smaller: never by shm
                self.shm += 1
            msg = decode(payload.to_bytes(), self.model)
        except DecodeError as exc:
            self.malformed += 1
            self.last_error = str(exc)
            self._warn.warning("malformed message on %s (#%d): %s", self.key, self.malformed, exc)
            return
        except Exception as exc:  # never raise into zenoh
            self.malformed += 1
            self.last_error = repr(exc)
            self._warn.warning("undecodable message on %s: %r", self.key, exc)
            return
        self.received += 1
        if self._on_message is not None:
            try:
                self._on_message(msg)
            except Exception:
                log.exception("on_message handler for %s failed", self.key)
            return
        with self._cv:
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append(msg)
            self._cv.notify()

    def recv(self, timeout: float | None = None) -> M | None:
        """Oldest queued message (the newest when latest-only), or None after ``timeout`` s
        or at a :meth:`wake`."""
        with self._cv:
            if not self._q:
                self._cv.wait_for(lambda: bool(self._q) or self._woken, timeout)
            self._woken = False
            return self._q.popleft() if self._q else None

    def wake(self) -> None:
        """Make a waiting (or the next) :meth:`recv` return now, with None when nothing is queued
        (the waiting loop has something else to do)."""
        with self._cv:
            self._woken = True
            self._cv.notify_all()

    def try_recv(self) -> M | None:
        with self._cv:
            return self._q.popleft() if self._q else None

    def drain(self) -> list[M]:
        with self._cv:
            items = list(self._q)
            self._q.clear()
            return items

    def undeclare(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


class ServeError(Exception):
    """Raised by a queryable handler: the query gets an error reply carrying the reason."""


INBOX_DEPTH = 256


class QueryInbox:
    """Queues incoming queries for a worker thread (zenoh's callback only appends).

    Every query gets an answer: when ``depth`` queries already wait, a new one is answered at
    once, on zenoh's thread, with an error reply ``busy: ...`` (a few bytes, no decoding) and
    counted in :attr:`busy`, never dropped in silence (a dropped query ends the client's stream
    without a reply: the client would report a healthy server lost)."""

    def __init__(self, session: zenoh.Session, key: str, depth: int = INBOX_DEPTH,
                 logger: logging.Logger | None = None) -> None:
        self.key = key
        self.depth = depth
        self.received = 0
        self.busy = 0
        self._q: collections.deque[zenoh.Query] = collections.deque()
        self._cv = threading.Condition()
        self._warn = RateLimitedLog(logger or log)
        self._busy_reply = encode(ErrorReply(reason=clip(
            f"busy: {depth} requests already wait on {key}; retry later")))
        self._session = session
        self.complete = False
        self._qbl = session.declare_queryable(key, self._callback)

    def set_complete(self, complete: bool) -> None:
        """Declare this queryable complete or not. A ``get`` with the default target
        (BEST_MATCHING) reaches the complete queryables only, and every matching one when none is
        complete (measured: docs/protocol.md, "Two controllers"). The new declaration comes before
        the old one goes: no query finds no queryable in between."""
        if complete == self.complete:
            return
        old = self._qbl
        self._qbl = self._session.declare_queryable(self.key, self._callback, complete=complete)
        self.complete = complete
        try:
            old.undeclare()
        except Exception:
            pass

    def _callback(self, query: zenoh.Query) -> None:
        with self._cv:
            full = len(self._q) >= self.depth
            if not full:
                self.received += 1
                self._q.append(query)
                self._cv.notify()
                return
            self.busy += 1
            n = self.busy
        try:
            query.reply_err(self._busy_reply)
        except Exception:  # never raise into zenoh
            pass
        finally:
            query.drop()
        self._warn.warning("%s: inbox full (%d waiting): answered 'busy' (#%d)", self.key, self.depth, n)

    def __len__(self) -> int:
        with self._cv:
            return len(self._q)

    def recv(self, timeout: float | None = None) -> zenoh.Query | None:
        with self._cv:
            if not self._q and not self._cv.wait_for(lambda: bool(self._q), timeout):
                return None
            return self._q.popleft()

    def undeclare(self) -> None:
        try:
            self._qbl.undeclare()
        except Exception:
            pass


def query_payload(query: zenoh.Query) -> bytes:
    p = query.payload
    return p.to_bytes() if p is not None else b""


def reply(query: zenoh.Query, msg: BaseModel, key: str | None = None) -> None:
    """``msg`` under ``key`` (default: the query's key; a server gives its own: a wildcard query's
    key, e.g. ``diag/*``, is not the server's, and the router's access list allows a service to
    reply on its keys only)."""
    query.reply(key if key is not None else query.key_expr, encode(msg))


def reply_err(query: zenoh.Query, reason: str) -> None:
    """An error reply; the reason is cut to the wire's bound (it may echo the request)."""
    query.reply_err(encode(ErrorReply(reason=clip(reason))))


class Server(Generic[M]):
    """A typed queryable: ``handler(request) -> reply model`` runs on a worker thread.

    An empty payload is decoded as ``request_model()`` when that model has no required fields
    (plain ``get`` from any zenoh tool works for read-only services). A malformed request gets an
    error reply naming the field and is counted in :attr:`malformed`.
    """

    def __init__(self, session: zenoh.Session, key: str, request_model: type[M],
                 handler: Callable[[M], BaseModel], stop: threading.Event,
                 logger: logging.Logger | None = None) -> None:
        self.key = key
        self.request_model = request_model
        self.handler = handler
        self.malformed = 0
        self.served = 0
        self._log = logger or log
        self._warn = RateLimitedLog(self._log)
        self._stop = stop
        self._inbox = QueryInbox(session, key, logger=self._log)
        self._thread = threading.Thread(target=self._run, name=f"serve:{key}", daemon=True)
        self._thread.start()

    @property
    def busy(self) -> int:
        """Queries answered 'busy' because the inbox was full."""
        return self._inbox.busy

    def _decode(self, data: bytes) -> M:
        if not data:
            try:
                return self.request_model()
            except Exception:
                raise DecodeError(self.request_model.__name__, "empty request") from None
        return decode(data, self.request_model)

    def _run(self) -> None:
        while not self._stop.is_set():
            query = self._inbox.recv(timeout=0.2)
            if query is None:
                continue
            try:
                try:
                    req = self._decode(query_payload(query))
                except DecodeError as exc:
                    self.malformed += 1
                    self._warn.warning("malformed request on %s: %s", self.key, clip(str(exc), 300))
                    reply_err(query, f"malformed request: {exc}")
                    continue
                try:
                    reply(query, self.handler(req), key=self.key)
                    self.served += 1
                except ServeError as exc:
                    reply_err(query, str(exc))
                except Exception as exc:
                    self._log.exception("handler for %s failed", self.key)
                    reply_err(query, f"internal error: {exc!r}")
            except Exception:
                self._log.exception("could not reply on %s", self.key)
            finally:
                query.drop()

    def set_complete(self, complete: bool) -> None:
        self._inbox.set_complete(complete)

    def undeclare(self) -> None:
        self._inbox.undeclare()


_heap_settled = False


def settle_heap() -> None:
    """Once per process, when its service is ready: a full collection, then every object alive
    (modules, schemas, the service's own state) moved to the collector's permanent generation
    (``gc.freeze``). A later full collection walks only what the service allocated since. Without
    it a controller's full collection took 31-34 ms (gc.callbacks, in a fleet of 4), longer than a
    30 Hz camera period; frozen, none came in the flight. ``bench/fleet.py --robots 4``, 10 runs
    each alternating: 16 frames missed in all before, 7 after (the rest is not the collector)."""
    global _heap_settled
    if _heap_settled:
        return
    _heap_settled = True
    gc.collect()
    gc.freeze()


@dataclass
class Node:
    """A service's bus presence. Use as a context manager::

        with Node("detector", settings) as node:
            frames = node.subscriber(node.keys.camera_image, Image, latest_only=True)
            tags = node.publisher(node.keys.tags, TagDetections)
            node.ready()
            while not node.stopped:
                ...

    On enter: opens the session (waiting for the router) and makes SIGINT/SIGTERM set
    :attr:`stop_event` (when entered on the main thread). :meth:`ready` declares ``alive/<service>``
    once the service has declared its entities. On exit: undeclares everything and closes the
    session.
    """

    service: str
    settings: BusSettings = field(default_factory=BusSettings.from_env)
    liveliness: bool = True
    handle_signals: bool = True
    wait_s: float | None = None
    stop_event: threading.Event = field(default_factory=threading.Event)

    def __post_init__(self) -> None:
        self.keys = self.settings.keys
        self.log = logging.getLogger(f"ibvs.{self.service}")
        self._entities: list = []
        self._token = None
        self.session: zenoh.Session | None = None
        self._signals: StopOnSignals | None = None
        self._t_open = time.monotonic()
        # service-specific counters for diag/<service>: name -> number or zero-argument callable
        self.counters: dict[str, float | int | Callable[[], float]] = {}

    # -- lifecycle -------------------------------------------------------------------------------
    def __enter__(self) -> Node:
        if self.handle_signals:  # (main thread only: StopOnSignals installs nothing elsewhere)
            self._signals = StopOnSignals(self.stop_event, self._on_signal).install()
        self.session = open_session(self.settings, wait_s=self.wait_s, stop=self.stop_event)
        if self.liveliness:
            self._t_open = time.monotonic()
            self.serve(self.keys.diag(self.service), DiagnosticsRequest, lambda _r: self.diagnostics())
        # services say where they are; a command's own session stays quiet (one-line CLI output)
        self.log.log(logging.INFO if self.liveliness else logging.DEBUG, "connected to %s as %s (robot %s)",
                     self.settings.endpoint, self.service, self.settings.robot)
        return self

    def ready(self) -> None:
        """Declare the liveliness token ``alive/<service>``: call it once every subscriber and
        queryable is declared, so that whoever waits for the token (``ibvs up``, clients) never
        talks to a half-built service. Idempotent. The first call also settles the process's heap
        (:func:`settle_heap`), reported in ``diag/<service>`` (``gc_frozen_objects``,
        ``gc_full_collections``)."""
        if self.liveliness and self._token is None and self.session is not None:
            settle_heap()
            self.counters.setdefault("gc_frozen_objects", gc.get_freeze_count)
            self.counters.setdefault("gc_full_collections", lambda: gc.get_stats()[2]["collections"])
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.service))
            self.log.info("ready: %s", self.keys.alive(self.service))

    def unready(self) -> None:
        """Undeclare ``alive/<service>`` while the service cannot do its job (a camera whose
        source is gone), so that whoever watches the token names it; :meth:`ready` declares it
        again. Idempotent."""
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
            self._token = None
            self.log.info("not ready: %s undeclared", self.keys.alive(self.service))

    def diagnostics(self) -> Diagnostics:
        """Counters of every channel of this node, plus :attr:`counters` (service-specific)."""
        chans = []
        for ent in self._entities:
            if isinstance(ent, TypedSubscriber):
                chans.append(ChannelStats(key=ent.key, kind="sub", received=ent.received,
                                          malformed=ent.malformed, dropped=ent.dropped, shm=ent.shm))
            elif isinstance(ent, Server):
                chans.append(ChannelStats(key=ent.key, kind="serve", received=ent.served,
                                          malformed=ent.malformed, busy=ent.busy))
            elif isinstance(ent, QueryInbox):
                chans.append(ChannelStats(key=ent.key, kind="serve", received=ent.received, busy=ent.busy))
            elif isinstance(ent, TypedPublisher):
                chans.append(ChannelStats(key=ent.key, kind="pub", received=ent.count,
                                          shm=ent.shm.sent if ent.shm is not None else 0))
        extra = {}
        for k, v in list(self.counters.items()):
            try:
                extra[k] = float(v() if callable(v) else v)
            except Exception:  # a counter must never break the diagnostics reply
                continue
        return Diagnostics(service=self.service, uptime_s=time.monotonic() - self._t_open,
                           channels=chans, counters=extra)

    def _on_signal(self, signum: int) -> None:  # on StopOnSignals' thread, before stop_event is set
        self.log.info("signal %d: stopping", signum)

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.stop_event.set()
        for ent in reversed(self._entities):
            ent.undeclare()
        self._entities.clear()
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
            self._token = None
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                self.log.exception("closing the session failed")
            self.session = None
        if self._signals is not None:
            self._signals.uninstall()
            self._signals = None

    @property
    def stopped(self) -> bool:
        return self.stop_event.is_set()

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s; True when stopping."""
        return self.stop_event.wait(timeout)

    # -- entities --------------------------------------------------------------------------------
    def _s(self) -> zenoh.Session:
        if self.session is None:
            raise BusError("node is not open")
        return self.session

    def publisher(self, key: str, model: type[M], *, reliable: bool = True,
                  express: bool | None = None, shm: bool = False,
                  if_matched: bool = False) -> TypedPublisher[M]:
        """``reliable=True``: congestion control BLOCK (commands, goals, results); ``False``:
        DROP (camera frames). ``express`` (default: ``reliable``): written to the socket by the
        caller at once, never batched; not express: queued for zenoh's sender thread (batched
        with what follows; same order within the session). ``shm``: through shared memory when
        this session has it on (``BusSettings.shm``; camera frames, :mod:`services.common.shm`).
        ``if_matched``: not encoded nor sent while no subscriber matches (:class:`TypedPublisher`)."""
        writer = ShmWriter() if shm and self.settings.shm else None
        pub = TypedPublisher(self._s(), key, model, reliable=reliable, express=express, shm=writer,
                             if_matched=if_matched)
        self._entities.append(pub)
        return pub

    def subscriber(self, key: str, model: type[M], *, latest_only: bool = False, depth: int = 64,
                   on_message: Callable[[M], None] | None = None) -> TypedSubscriber[M]:
        sub = TypedSubscriber(self._s(), key, model, latest_only=latest_only, depth=depth,
                              on_message=on_message, logger=self.log)
        self._entities.append(sub)
        return sub

    def serve(self, key: str, request_model: type[M],
              handler: Callable[[M], BaseModel]) -> Server[M]:
        srv = Server(self._s(), key, request_model, handler, self.stop_event, logger=self.log)
        self._entities.append(srv)
        return srv

    def query_inbox(self, key: str, depth: int = INBOX_DEPTH) -> QueryInbox:
        inbox = QueryInbox(self._s(), key, depth, logger=self.log)
        self._entities.append(inbox)
        return inbox

    def liveliness_subscriber(self, key: str, on_change: Callable[[str, bool], None]) -> LivelinessWatch:
        """``on_change(key, alive)`` for every token on ``key`` (wildcards allowed), including the
        ones already up (history). Runs on zenoh's thread: quick, no zenoh calls."""
        watch = LivelinessWatch(self._s(), key, on_change)
        self._entities.append(watch)
        return watch

    def call(self, key: str, request: BaseModel, reply_model: type[M], *,
             timeout: float = 5.0) -> M:
        """One request, one reply (see :func:`call`)."""
        return call(self._s(), key, request, reply_model, timeout=timeout)


class LivelinessWatch:
    """Liveliness tokens on a key: ``on_change(token_key, alive)`` (:meth:`Node.liveliness_subscriber`)."""

    def __init__(self, session: zenoh.Session, key: str, on_change: Callable[[str, bool], None]) -> None:
        self.key = key
        self._on_change = on_change

        def cb(sample: zenoh.Sample) -> None:
            try:
                self._on_change(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)
            except Exception:  # never raise into zenoh
                log.exception("liveliness handler for %s failed", key)

        self._sub = session.liveliness().declare_subscriber(key, cb, history=True)

    def undeclare(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


class CallError(RuntimeError):
    """A query got an error reply (``reason`` is the server's text) or no reply at all."""

    def __init__(self, reason: str, *, no_server: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.no_server = no_server


def call(session: zenoh.Session, key: str, request: BaseModel | None, reply_model: type[M], *,
         timeout: float = 5.0) -> M:
    """Send ``request`` as a ``get`` on ``key`` and decode the single reply as ``reply_model``."""
    payload = encode(request) if request is not None else None
    replies = session.get(key, payload=payload, timeout=timeout,
                          consolidation=zenoh.ConsolidationMode.NONE,
                          congestion_control=zenoh.CongestionControl.BLOCK)
    got_any = False
    for r in replies:
        got_any = True
        if r.ok is not None:
            try:
                return decode(r.ok.payload.to_bytes(), reply_model)
            except DecodeError as exc:
                raise CallError(f"bad reply on {key}: {exc}") from None
        raise CallError(error_reason(r.err))
    raise CallError(f"no reply on {key}" + ("" if got_any else " (is the service running?)"),
                    no_server=not got_any)


def error_reason(err: zenoh.ReplyError) -> str:
    """The text of an error reply: our :class:`ErrorReply`, or zenoh's own (e.g. 'Timeout')."""
    data = err.payload.to_bytes()
    try:
        return decode(data, ErrorReply).reason
    except DecodeError:
        return data.decode("utf-8", "replace")


def wait_for_liveliness(session: zenoh.Session, key: str, timeout: float) -> bool:
    """True once a liveliness token on ``key`` exists, False after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        for r in session.liveliness().get(key, timeout=max(0.1, min(1.0, left))):
            if r.ok is not None:
                return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)
