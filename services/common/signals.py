"""SIGINT/SIGTERM that stop a process, without taking a lock inside a signal handler.

A Python signal handler runs on the main thread between two bytecodes of whatever that thread was
doing. One that calls ``threading.Event.set()`` takes the Event's lock, which is not reentrant: a
second signal arriving while the first handler holds it runs the handler again on the same thread,
and that one waits for the lock forever (as does a handler that interrupts the main thread inside
its own ``Event.wait``). A stack child gets SIGTERM twice when its parent dies (the parent-death
signal, then the stack's own); one such detector was found an hour later, orphaned, its main thread
stuck in four nested handlers.

Here the Python-level handler does nothing. CPython's C-level handler writes the signal's number
to a pipe (``signal.set_wakeup_fd``, async-signal-safe), and a thread of ours reads it and sets the
event. Install on the main thread only; a wakeup fd that was already set (another owner, such as an
asyncio loop) still gets every byte."""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
from collections.abc import Callable, Sequence

log = logging.getLogger("ibvs.signals")

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _ignore(_signum: int, _frame: object) -> None:
    """The Python-level handler: nothing (the wakeup pipe carries the signal to our thread)."""


class StopOnSignals:
    """``with StopOnSignals(event):`` SIGINT/SIGTERM set ``event`` (``on_signal(signum)`` first,
    on the watcher thread: a log line). Outside the main thread it installs nothing."""

    def __init__(self, event: threading.Event, on_signal: Callable[[int], None] | None = None,
                 signals: Sequence[int] = STOP_SIGNALS) -> None:
        self.event, self.on_signal, self.signals = event, on_signal, tuple(signals)
        self._old: dict[int, object] = {}
        self._pipe: tuple[int, int] | None = None
        self._old_fd = -1
        self._thread: threading.Thread | None = None

    def install(self) -> StopOnSignals:
        if self._pipe is not None or threading.current_thread() is not threading.main_thread():
            return self
        r, w = os.pipe()
        os.set_blocking(w, False)  # the C handler must never block on a full pipe
        self._old_fd = signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        self._pipe = (r, w)
        for sig in self.signals:
            self._old[sig] = signal.signal(sig, _ignore)
        self._thread = threading.Thread(target=self._watch, args=(r, self._old_fd), name="signals",
                                        daemon=True)
        self._thread.start()
        return self

    def _watch(self, r: int, old_fd: int) -> None:
        while True:
            try:
                data = os.read(r, 64)
            except OSError:
                return
            if not data:  # the write end closed: uninstalled
                return
            if old_fd >= 0:  # the previous owner of the wakeup fd still hears of its signals
                with contextlib.suppress(OSError):
                    os.write(old_fd, data)
            for signum in data:
                if signum in self.signals:
                    if self.on_signal is not None:
                        try:
                            self.on_signal(signum)
                        except Exception:
                            log.exception("signal callback failed")
                    self.event.set()

    def uninstall(self) -> None:
        if self._pipe is None:
            return
        with contextlib.suppress(ValueError):  # (not on the main thread: the process is ending)
            for sig, old in self._old.items():
                signal.signal(sig, old)  # type: ignore[arg-type]
            signal.set_wakeup_fd(self._old_fd)
        self._old.clear()
        r, w = self._pipe
        self._pipe = None
        os.close(w)  # the watcher reads end-of-file and ends
        if self._thread is not None:
            self._thread.join(1.0)
        os.close(r)

    def __enter__(self) -> StopOnSignals:
        return self.install()

    def __exit__(self, *exc: object) -> None:
        self.uninstall()
