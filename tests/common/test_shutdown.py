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


@pytest.mark.parametrize("service", ["detector", "controller"])
def test_a_burst_of_sigterms_still_ends_it(spawn, node, service):
    """SIGTERM several times at once (a stack child gets one from its parent's death and one from
    the stack): a handler that took a lock (threading.Event.set) deadlocked when the next signal
    interrupted it, and the process lived on for good, orphaned."""
    proc = spawn(service)
    spawn.wait_alive(node, service, timeout=60)
    time.sleep(0.5)
    deadline = time.monotonic() + 10.0  # spread over the handlers' runs, not one coalesced burst
    while time.monotonic() < deadline and proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    code = proc.poll()
    log = spawn.log_of(proc)
    assert code is not None, "still running 10 s into the signals: a handler deadlocked"
    # 0, or SIGTERM's default action once the service closed its node and gave its handler back
    assert code in (0, -signal.SIGTERM) and "Traceback" not in log, (code, log[-3000:])
