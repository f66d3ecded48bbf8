"""Fixtures of the web console tests: Debian's chromium driven by Playwright, `ibvs view` processes.

- ``browser`` (module): a persistent Chromium context on a fresh user-data-dir, launched from
  /usr/bin/chromium with the offline flags (no browser download). Missing chromium or playwright
  skips on a user's machine and FAILS in CI (CI=true): `make test` installs both.
- ``start_view(endpoint, robot)``: ``ibvs view --port 0`` as a subprocess; returns a ViewProc
  with its URL (read from the line it prints) and its log; stopped at the end of the test.
"""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from ibvs_testing import REPO, ibvs_cmd, stop_proc

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _missing(what: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{what} is missing in CI (`make test` installs it)")
    pytest.skip(f"{what} not installed (`make test` installs it)")


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not CHROMIUM.exists():
        _missing("Debian's chromium (/usr/bin/chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("playwright (the test extras)")
    with sync_playwright() as pw, tempfile.TemporaryDirectory(prefix="ibvs-chromium-") as profile:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True,
            viewport={"width": 1280, "height": 900})
        ctx.set_default_timeout(20_000)
        try:
            yield ctx
        finally:
            ctx.close()


@dataclass
class ViewProc:
    proc: subprocess.Popen
    url: str
    log: Path

    def stats(self) -> dict:
        import json
        import urllib.request

        with urllib.request.urlopen(self.url + "api/stats", timeout=5) as r:
            return json.loads(r.read())


def launch_view(endpoint: str, robot: str, log: Path, *extra: str) -> ViewProc:
    env = {**os.environ, "IBVS_LOG_LEVEL": "INFO"}
    with log.open("w") as err:
        argv = ibvs_cmd("view", "--port", "0", "--endpoint", endpoint, "--robot", robot, *extra)
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, text=True, cwd=REPO, env=env,
                                start_new_session=True)
    assert proc.stdout is not None
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(30)
    m = re.search(r"(http://127\.0\.0\.1:\d+/)", line[0] if line else "")
    if m is None:
        stop_proc(proc)
        raise AssertionError(f"ibvs view printed no URL: {line!r}\n{log.read_text()[-3000:]}")
    return ViewProc(proc, m.group(1), log)


@pytest.fixture(scope="session")
def view_launcher():  # noqa: ANN201 - for module-scoped fixtures of the test files
    return launch_view


@pytest.fixture
def start_view(tmp_path: Path) -> Iterator:
    procs: list[ViewProc] = []

    def start(endpoint: str, robot: str, *extra: str) -> ViewProc:
        v = launch_view(endpoint, robot, tmp_path / f"view-{len(procs)}.log", *extra)
        procs.append(v)
        return v

    try:
        yield start
    finally:
        for v in procs:
            stop_proc(v.proc)
