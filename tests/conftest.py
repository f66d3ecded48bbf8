"""Shared fixtures: a real zenoh router on a free loopback port, real service processes.

- ``router`` (module scope): ``ibvs router --endpoint tcp/127.0.0.1:0`` in a subprocess; yields its
  endpoint string.
- ``settings``: a :class:`BusSettings` for that router with a robot name unique to the test, so
  tests sharing a router never see each other's messages.
- ``node``: an open :class:`Node` ("test") on those settings.
- ``spawn``: start ``ibvs <args>`` as a subprocess (stdout+stderr to a log file); every process it
  started is SIGTERMed (then SIGKILLed) at the end of the test. ``spawn.wait_alive(node, service)``.

Plain helpers (``start_router``, ``stop_proc``, ``ibvs_cmd``, ``shared_path``, ``Spawner``) live in
``tests/ibvs_testing.py``: ``from ibvs_testing import shared_path``.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from ibvs_testing import Spawner, ibvs_cmd, shared_path, start_router, stop_proc  # noqa: F401 (re-exported)

from services.common.bus import BusSettings, Node


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    proc, endpoint = start_router()
    try:
        yield endpoint
    finally:
        stop_proc(proc)


@pytest.fixture
def settings(router: str) -> BusSettings:
    return BusSettings(robot=f"t{uuid.uuid4().hex[:8]}", endpoint=router)


@pytest.fixture
def node(settings: BusSettings) -> Iterator[Node]:
    with Node("test", settings, liveliness=False, handle_signals=False, wait_s=10) as n:
        yield n


@pytest.fixture
def spawn(settings: BusSettings, tmp_path: Path) -> Iterator[Spawner]:
    s = Spawner(settings, tmp_path)
    try:
        yield s
    finally:
        s.stop_all()
