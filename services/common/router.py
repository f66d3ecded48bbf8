"""An in-process zenoh router (no zenohd binary exists on these machines).

Plain (``ibvs router``): one loopback listener, no authentication. Closed (``ibvs router --users
FILE``, what plain ``ibvs up`` runs): user/password checked on every session against FILE and the
services' access list (:func:`services.common.security.local_acl`: least privilege per service).
With a role (``ibvs router --role onboard|ground --secrets DIR``, see
:mod:`services.common.security` and docs/deploy.md) the router also carries the host-to-host link
over TLS: the onboard one listens on it, the ground one connects to it (retrying forever, so that
a cut link or a restarted onboard router heals by itself), both checking user/password and
applying the access-control list.
"""

from __future__ import annotations

import json
import logging
import threading
from pathlib import Path

import zenoh

from services.common.bus import BusSettings, make_config

log = logging.getLogger("ibvs.router")


def listening_locators(session: zenoh.Session) -> list[str]:
    """The router's real locators (resolves port 0), read from its admin space."""
    for r in session.get(f"@/{session.zid()}/router", timeout=2.0):
        if r.ok is not None:
            info = json.loads(r.ok.payload.to_bytes())
            return [str(loc) for loc in info.get("locators", [])]
    return []


def peer_routers(session: zenoh.Session) -> list[str]:
    """Zids of the routers this one has a session with (the host-to-host link), from its admin space."""
    for r in session.get(f"@/{session.zid()}/router", timeout=2.0):
        if r.ok is not None:
            info = json.loads(r.ok.payload.to_bytes())
            return [str(x.get("peer")) for x in info.get("sessions", []) if x.get("whatami") == "router"]
    return []


def router_config(endpoint: str, *, role: str | None = None, secrets: str | Path | None = None,
                  link: str | None = None, users: str | Path | None = None) -> zenoh.Config:
    """The router's config: ``endpoint`` (the local listener) and, with ``role``, the link
    (``onboard``: a TLS listen endpoint; ``ground``: the onboard TLS endpoint to connect to).
    Shared memory follows ``IBVS_SHM`` as in the clients (a frame only travels by shared memory
    when every hop, the router included, has it on)."""
    shm = BusSettings.from_env().shm
    listen: list[str] = [endpoint]
    from services.common.security import HostSecrets, SecurityError, local_acl

    if role is None:
        cfg = make_config(BusSettings(endpoint=endpoint, shm=shm), mode="router", listen=listen)
        if users is not None:
            if not Path(users).is_file():
                raise SecurityError(f"{users} is missing: the router's user:password file")
            auth = {"dictionary_file": str(Path(users).resolve())}
            cfg.insert_json5("transport/auth/usrpwd", json.dumps(auth))
            cfg.insert_json5("access_control", json.dumps(local_acl()))
        return cfg

    if secrets is None:
        raise SecurityError(f"--role {role} needs --secrets DIR/{role} (made by `ibvs certs`)")
    host = HostSecrets.load(role, secrets)
    if link is None or not link.startswith("tls/"):
        raise SecurityError(f"--role {role} needs --link tls/HOST:PORT (the host-to-host link is TLS)")
    if role == "onboard":
        listen.append(link)
    cfg = make_config(BusSettings(endpoint=endpoint, shm=shm), mode="router", listen=listen)
    for key, value in host.router_overrides().items():
        cfg.insert_json5(key, json.dumps(value))
    if role == "ground":
        from services.common.security import LINK_RETRY

        cfg.insert_json5("connect/endpoints", json.dumps([link]))
        cfg.insert_json5("connect/timeout_ms", "-1")  # start even when the link is down
        cfg.insert_json5("connect/exit_on_failure", "false")
        cfg.insert_json5("connect/retry", json.dumps(LINK_RETRY))
    return cfg


def open_router(endpoint: str, *, role: str | None = None, secrets: str | Path | None = None,
                link: str | None = None, users: str | Path | None = None) -> tuple[zenoh.Session, list[str]]:
    """Open a router session listening on ``endpoint`` (plus the link, see :func:`router_config`)
    and return it with its locators, the local listener's first."""
    session = zenoh.open(router_config(endpoint, role=role, secrets=secrets, link=link, users=users))
    locators = listening_locators(session) or [endpoint]
    proto = endpoint.split("/", 1)[0] + "/"
    locators.sort(key=lambda loc: not loc.startswith(proto))  # stable: the local kind first
    return session, locators


def run_router(endpoint: str, stop: threading.Event, *, role: str | None = None,
               secrets: str | Path | None = None, link: str | None = None,
               users: str | Path | None = None) -> None:
    """Serve until ``stop`` is set. Prints ``listening on <locator>`` once ready (stdout, one
    line per locator, the local listener first, flushed) so that a parent can read the real port."""
    session, locators = open_router(endpoint, role=role, secrets=secrets, link=link, users=users)
    try:
        for loc in locators:
            print(f"listening on {loc}", flush=True)  # noqa: T201 - the contract with callers
        where = f" ({role}, link {link})" if role else " (closed: users and access list)" if users else ""
        log.info("zenoh router up on %s%s", ", ".join(locators), where)
        linked: bool | None = None
        while not stop.wait(0.5):
            if role is None:
                continue
            now = bool(peer_routers(session))  # the link's state, logged on change
            if now != linked:
                if now:
                    log.info("link up (%s)", link)
                elif linked is not None or role == "ground":
                    log.warning("link down (%s): %s", link,
                                "redialing" if role == "ground" else "waiting for the ground")
                linked = now
    finally:
        session.close()
        log.info("router stopped")
