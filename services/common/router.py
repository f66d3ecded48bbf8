"""An in-process zenoh router (no zenohd binary exists on these machines)."""

from __future__ import annotations

import json
import logging
import threading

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


def open_router(endpoint: str) -> tuple[zenoh.Session, list[str]]:
    """Open a router session listening on ``endpoint`` and return it with its locators. Shared
    memory follows ``IBVS_SHM`` as in the clients (a frame only travels by shared memory when
    every hop, the router included, has it on)."""
    shm = BusSettings.from_env().shm
    cfg = make_config(BusSettings(endpoint=endpoint, shm=shm), mode="router", listen=[endpoint])
    session = zenoh.open(cfg)
    locators = listening_locators(session) or [endpoint]
    return session, locators


def run_router(endpoint: str, stop: threading.Event) -> None:
    """Serve until ``stop`` is set. Prints ``listening on <locator>`` once ready (stdout, one
    line per locator, flushed) so that a parent process can read the real port."""
    session, locators = open_router(endpoint)
    try:
        for loc in locators:
            print(f"listening on {loc}", flush=True)  # noqa: T201 - the contract with callers
        log.info("zenoh router up on %s", ", ".join(locators))
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
        log.info("router stopped")
