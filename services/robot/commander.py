"""Who commands the vehicle: authority granted by the vehicle, never claimed by a sender.

Both sides of one small protocol (docs/protocol.md, "Who commands the robot"):

- the vehicle (:class:`CommanderLock`, served by :class:`services.robot.contract.VehicleContract`)
  answers ``command/lease``: the first controller to ask while none holds the lease gets it, with
  a random 32-byte secret in the reply (a query's reply reaches the asker only). It then obeys the
  ``cmd_vel`` of that holder only, each carrying ``nonce`` (strictly increasing) and ``mac`` =
  HMAC-SHA256(secret, the Twist's encoding with ``mac`` empty): a forged ``commander`` field, a
  replayed or altered command, another session's token are all rejected. The lease ends when the
  holder releases it, when its ``commander/<id>`` token goes away (its session closed: a crash), or
  when it has been neither renewed nor used for ``lease_s`` and another controller asks. A takeover
  is only ``command/takeover``, a separate key that the router's access list grants to whom it
  trusts (an operator's tool): it always wins and the old holder is told so at its next renewal;
- the controller (:class:`Commander`) declares ``commander/<id>`` (who it is, for ``ibvs keys``
  and for a fast release when it dies), asks for the lease, renews it every ``lease_s / 4`` on a
  thread of its own, and stamps every Twist with its id, the next nonce and the MAC. Refused or
  displaced, it keeps asking (and the controller rejects goals, saying why, meanwhile).

Pure logic apart from the queries and the token; ``hmac``/``secrets`` of the standard library.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import secrets
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from schemas import Keys, LeaseGrant, LeaseRequest, Twist, encode
from services.common.bus import CallError, call

log = logging.getLogger("ibvs.robot")

T = TypeVar("T", bound=Twist)

LEASE_S = 2.0  # wall s a lease stays the holder's without a renewal or a valid command
SECRET_BYTES = 32


def commander_id(started_ns: int, zid: str) -> str:
    """``<start, ns since the epoch, 20 digits>-<zenoh session id>``: unique per controller run, and
    the log and ``ibvs keys`` read when it started."""
    return f"{started_ns:020d}-{zid}"


def twist_mac(secret: str, twist: Twist) -> str:
    """HMAC-SHA256 of the Twist's wire encoding with ``mac`` empty: every field (contents, header,
    commander, nonce) is covered; msgpack of the same model is the same bytes on both sides."""
    return hmac.new(bytes.fromhex(secret), encode(twist.model_copy(update={"mac": ""})),
                    hashlib.sha256).hexdigest()


def request_mac(secret: str, action: str, commander: str, counter: int) -> str:
    msg = f"{action}|{commander}|{counter}".encode()
    return hmac.new(bytes.fromhex(secret), msg, hashlib.sha256).hexdigest()


class Commander:
    """This session as a commander: asks for the vehicle's lease, keeps it, MACs every Twist.

    ``takeover``: ask ``command/takeover`` (the access list decides who may) instead of waiting for
    a free lease. The first request is made in the constructor (``held`` says how it went); a thread
    renews or asks again every ``renew_s``. ``on_change(held, why)`` is called on that thread
    whenever the lease is won or lost."""

    def __init__(self, session: zenoh.Session, keys: Keys, started_ns: int | None = None, *,
                 takeover: bool = False, renew_s: float = LEASE_S / 4,
                 on_change: Callable[[bool, str], None] | None = None) -> None:
        self.session, self.keys = session, keys
        self.id = commander_id(time.time_ns() if started_ns is None else started_ns, str(session.zid()))
        self.key = keys.commander(self.id)
        self._token = session.liveliness().declare_token(self.key)  # kept: undeclared when collected
        self.renew_s = renew_s
        self.on_change = on_change
        self._takeover = takeover
        self._lock = threading.Lock()
        self._secret: str | None = None
        self._nonce = 0
        self._counter = 0
        self.holder: str | None = None  # the last holder the vehicle named
        self.why = "not asked yet"  # why this session does not hold the lease (or how it got it)
        # nothing at all answers command/lease: no vehicle on this robot (a camera alone, a test
        # plant), so nobody to command and nobody who refused
        self.vehicle_absent = False
        self._stop = threading.Event()
        self._attempt()
        self._thread = threading.Thread(target=self._run, name="commander-lease", daemon=True)
        self._thread.start()

    @property
    def held(self) -> bool:
        return self._secret is not None

    # -- the lease -------------------------------------------------------------------------------
    def _ask(self, key: str, req: LeaseRequest, timeout: float = 1.0) -> LeaseGrant:
        return call(self.session, key, req, LeaseGrant, timeout=timeout)

    def _attempt(self) -> None:
        """Acquire (or take over) when not held, renew when held; never raises."""
        with self._lock:
            secret = self._secret
            self._counter += 1
            counter = self._counter
        try:
            if secret is None:
                key = self.keys.command_takeover if self._takeover else self.keys.command_lease
                grant = self._ask(key, LeaseRequest(commander=self.id))
            else:
                grant = self._ask(self.keys.command_lease, LeaseRequest(
                    commander=self.id, action="renew", counter=counter,
                    mac=request_mac(secret, "renew", self.id, counter)))
        except CallError as exc:
            self.vehicle_absent = exc.no_server
            if secret is None:
                self._set(None, f"no vehicle granted command: {exc.reason}")
            return  # a held lease stays held across a missed renewal (the vehicle decides)
        except Exception as exc:  # the session closed under us (its owner ended): stop asking
            self._stop.set()
            self._set(None, f"session closed ({exc})")
            return
        self.vehicle_absent = False
        if grant.granted:
            self._takeover = False  # taken once; from now on an ordinary lease
            self.holder = grant.holder
            self._set(grant.secret if secret is None else secret,
                      grant.reason or "granted by the vehicle")
        else:
            self.holder = grant.holder or None
            self._set(None, grant.reason or f"refused: commander {grant.holder or '?'} holds the robot")

    def _set(self, secret: str | None, why: str) -> None:
        with self._lock:
            changed = (secret is None) != (self._secret is None)
            if secret is not None and secret != self._secret:
                self._nonce = 0
            self._secret = secret
            self.why = why
        if changed:
            (log.info if secret is not None else log.warning)(
                "commander %s: %s", self.id, "holds the robot's lease" if secret is not None else why)
            if self.on_change is not None:
                try:
                    self.on_change(secret is not None, why)
                except Exception:
                    log.exception("commander on_change failed")

    def refresh(self) -> bool:
        """Ask (or renew) now, on the caller's thread; True when held."""
        self._attempt()
        return self.held

    def _run(self) -> None:
        # not held: ask again soon (the vehicle may just be starting); held: renew
        while not self._stop.wait(self.renew_s if self.held else min(self.renew_s, 0.2)):
            self._attempt()

    # -- commands --------------------------------------------------------------------------------
    def stamp(self, twist: T) -> T:
        """``twist`` carrying this commander's id, the next nonce and the MAC (no MAC without the
        lease: the vehicle rejects it, as it should)."""
        with self._lock:
            self._nonce += 1
            t = twist.model_copy(update={"commander": self.id, "nonce": self._nonce, "mac": ""})
            secret = self._secret
        if secret is None:
            return t
        return t.model_copy(update={"mac": twist_mac(secret, t)})

    def undeclare(self) -> None:
        """Release the lease (the next controller need not wait) and the token."""
        self._stop.set()
        with self._lock:
            secret, self._secret = self._secret, None
            self._counter += 1
            counter = self._counter
        if secret is not None:
            try:
                self._ask(self.keys.command_lease, LeaseRequest(
                    commander=self.id, action="release", counter=counter,
                    mac=request_mac(secret, "release", self.id, counter)), timeout=0.5)
            except Exception:
                pass
        try:
            self._token.undeclare()
        except Exception:
            pass


class CommanderLock:
    """The vehicle's side: who holds the lease, and whether a command is theirs (any thread).

    ``clock``: wall seconds (monotonic) for the lease's expiry, whatever clock the vehicle's
    watchdog runs on."""

    def __init__(self, lease_s: float = LEASE_S, clock: Callable[[], float] = time.monotonic) -> None:
        self.lease_s, self.clock = lease_s, clock
        self._lock = threading.Lock()
        self._holder: str | None = None
        self._secret = ""  # hex
        self._nonce = 0  # the last accepted command's
        self._counter = 0  # the last accepted renew/release's
        self._seen = 0.0  # last renewal or valid command (clock)
        # the holder's token went away: its session ended, or the router restarted under both of
        # us. The lease is kept for the holder (its renewals and MACs still prove it, so a goal
        # rides out a router restart) but goes at once to any other controller that asks.
        self._holder_gone = False
        self.grants = 0
        self.takeovers = 0
        self.refusals = 0
        self.bad_mac = 0
        self.replays = 0

    @property
    def current(self) -> str | None:
        """The commander this vehicle obeys (None: every cmd_vel is rejected)."""
        with self._lock:
            return self._holder

    def _grant(self, who: str, why: str) -> LeaseGrant:
        self._holder, self._secret = who, secrets.token_hex(SECRET_BYTES)
        self._nonce = self._counter = 0
        self._seen = self.clock()
        self._holder_gone = False
        self.grants += 1
        return LeaseGrant(granted=True, holder=who, secret=self._secret, lease_s=self.lease_s, reason=why)

    def on_lease(self, req: LeaseRequest) -> LeaseGrant:
        """``command/lease``: acquire, renew, release."""
        with self._lock:
            holder, now = self._holder, self.clock()
            if req.action == "acquire":
                gone_or_expired = self._holder_gone or now - self._seen > self.lease_s
                if holder is None or (gone_or_expired and holder != req.commander):
                    prev = (f" (the lease of {holder} had {'no token' if self._holder_gone else 'expired'})"
                            if holder else "")
                    log.info("commander: %s granted the lease%s", req.commander, prev)
                    return self._grant(req.commander, "granted: no controller held the robot" + prev)
                self.refusals += 1
                log.warning("lease asked by %s refused: commander %s holds the robot", req.commander, holder)
                return LeaseGrant(granted=False, holder=holder, lease_s=self.lease_s, reason=(
                    f"refused: commander {holder} holds the robot (a takeover is command/takeover)"))
            proven = (holder == req.commander and req.counter > self._counter and hmac.compare_digest(
                req.mac, request_mac(self._secret, req.action, holder, req.counter)))
            if not proven:
                self.refusals += 1
                why = (f"commander {holder} holds the robot" if holder else "no controller holds the robot")
                return LeaseGrant(granted=False, holder=holder or "", lease_s=self.lease_s,
                                  reason=f"{req.action} refused for {req.commander}: {why}")
            self._counter = req.counter
            if req.action == "release":
                log.info("commander: %s released the lease", holder)
                self._holder, self._secret = None, ""
                return LeaseGrant(granted=False, holder="", reason="released")
            self._seen = now
            return LeaseGrant(granted=True, holder=holder, lease_s=self.lease_s, reason="renewed")

    def on_takeover(self, req: LeaseRequest) -> LeaseGrant:
        """``command/takeover``: the asker holds the lease from now on (whoever may reach this
        key is authorised: the router's access list restricts it)."""
        with self._lock:
            prev = self._holder
            self.takeovers += 1
            log.warning("commander: %s TOOK OVER the robot%s", req.commander, f" from {prev}" if prev else "")
            return self._grant(req.commander, f"taken over from {prev}" if prev else "granted (takeover)")

    def on_token(self, key: str, alive: bool) -> None:
        """A ``commander/<id>`` token came or went. The holder's gone: the next controller to ask
        gets the lease at once; until then the holder keeps it (a router restart takes every token
        away and brings them back: the goal in flight rides it out)."""
        cid = key.rsplit("/", 1)[-1]
        with self._lock:
            if cid != self._holder:
                return
            self._holder_gone = not alive
        if not alive:
            log.info("commander: %s went away (token gone): its lease goes to the next controller that "
                     "asks", cid)

    def why_not(self, cmd: Twist) -> str | None:
        """None when ``cmd`` is the holder's, fresh and authentic; else why not (counted)."""
        with self._lock:
            if self._holder is None:
                return "no controller holds the robot's lease"
            if cmd.commander != self._holder:
                return f"the robot obeys commander {self._holder} only"
            if not hmac.compare_digest(cmd.mac, twist_mac(self._secret, cmd)):
                self.bad_mac += 1
                return f"bad MAC for commander {self._holder} (forged or altered)"
            if cmd.nonce <= self._nonce:
                self.replays += 1
                return f"replayed (nonce {cmd.nonce} <= {self._nonce})"
            self._nonce = cmd.nonce
            self._seen = self.clock()
            return None

    def allows(self, cmd: Twist) -> bool:
        return self.why_not(cmd) is None
