"""Shared fixtures: a real zenoh router on a free loopback port, real service processes.

- ``router`` (module scope): ``ibvs router --endpoint tcp/127.0.0.1:0`` in a subprocess; yields its
  endpoint string.
- ``settings``: a :class:`BusSettings` for that router with a robot name unique to the test, so
  tests sharing a router never see each other's messages.
- ``node``: an open :class:`Node` ("test") on those settings.
- ``spawn``: start ``ibvs <args>`` as a subprocess (stdout+stderr to a log file); every process it
  started is SIGTERMed (then SIGKILLed) at the end of the test. ``spawn.wait_alive(node, service)``.

Plain helpers (``start_router``, ``stop_proc``, ``ibvs_cmd``, ``shared_path``, ``Spawner``,
``GoalRunner``, ``reset``) live in ``tests/ibvs_testing.py``: ``from ibvs_testing import shared_path``.

Marker ``stack``: every test that starts processes (a router, a stack, services, node, pip) gets
it here, by what the test and its fixtures do (:func:`starts_processes`), not by hand:
``pytest -m "not stack"`` runs the pure tests alone.
"""

from __future__ import annotations

import inspect
import types
import uuid
from collections.abc import Iterator
from functools import cache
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
    # 30 s: a clean-clone CI run beside other work once took over 10 s to open this session on the
    # starved 2-core box (tests/foxglove/test_recording_kinds.py, at setup); a router that is up
    # answers in milliseconds, so only a broken one costs the wait
    with Node("test", settings, liveliness=False, handle_signals=False, wait_s=30) as n:
        yield n


@pytest.fixture
def spawn(settings: BusSettings, tmp_path: Path) -> Iterator[Spawner]:
    s = Spawner(settings, tmp_path)
    try:
        yield s
    finally:
        s.stop_all()


# -- the `stack` marker -----------------------------------------------------------------------------

# What starting a process looks like in this suite's code (the fixtures above use them too).
PROCESS_CALLS = ("start_router(", "Stack(", "Spawner(", "spawn(", "ibvs_cmd(", "subprocess.", "Popen(",
                 "run_stack(")


@cache
def _starts(obj: object, depth: int = 3) -> bool:
    """True when ``obj``'s source, or a function/class of its own module that it names (to
    ``depth`` levels: test -> helper -> helper), starts a process."""
    obj = inspect.unwrap(obj)  # type: ignore[arg-type]
    try:
        src = inspect.getsource(obj)  # type: ignore[arg-type]
    except (OSError, TypeError):
        return False
    if any(c in src for c in PROCESS_CALLS):
        return True
    if depth == 0:
        return False
    module = inspect.getmodule(obj)
    code = getattr(obj, "__code__", None)
    names = set(code.co_names) if code is not None else set(src.split())
    for name in names:
        ref = getattr(module, name, None)
        own = isinstance(ref, types.FunctionType | type) and getattr(ref, "__module__", "") == module.__name__
        if own and ref is not obj and _starts(ref, depth - 1):
            return True
    return False


def starts_processes(item: pytest.Item) -> bool:
    """The test or one of the fixtures it uses (at any depth) starts a process."""
    if isinstance(item, pytest.Function) and _starts(item.obj):
        return True
    info = getattr(item, "_fixtureinfo", None)
    for name in getattr(item, "fixturenames", ()):
        for fdef in (info.name2fixturedefs.get(name, ()) if info is not None else ()):
            if _starts(fdef.func):
                return True
    return False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if starts_processes(item):
            item.add_marker(pytest.mark.stack)
