"""Every service ends within 2 s of SIGTERM, with exit code 0 (sessions closed, no hang)."""

from __future__ import annotations

import signal
import time

import pytest


@pytest.mark.parametrize("service,args", [("sim", ["--mode", "realtime"]), ("detector", []),
                                          ("controller", [])])
def test_sigterm_within_2s(spawn, node, service, args):
    proc = spawn(service, *args)
    spawn.wait_alive(node, {"sim": "robot"}.get(service, service), timeout=60)  # the sim's token: its role
    time.sleep(0.5)  # let it reach its main loop
    t0 = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(10)
    took = time.monotonic() - t0
    assert code == 0, spawn.log_of(proc)[-2000:]
    assert took < 2.0, took
