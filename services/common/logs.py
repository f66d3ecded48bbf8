"""Logging set-up shared by the services (stderr, one line per record)."""

from __future__ import annotations

import logging
import os
import sys


def setup_logging(level: str | None = None, service: str = "ibvs") -> None:
    lvl = (level or os.environ.get("IBVS_LOG_LEVEL") or "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, lvl, logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        force=True,
    )


def exit_without_finalizing(code: int = 0) -> None:
    """Flush logs and std streams, then end the process at once (``os._exit``).

    For processes that host a Rust extension's own threads (the Foxglove SDK's tokio runtime):
    on Python < 3.14 a native thread that calls into Python (a log record, a listener callback)
    while the interpreter finalizes is ended with ``pthread_exit``, whose forced unwind through
    Rust frames aborts the process ("FATAL: exception not rethrown", SIGABRT) after a clean
    shutdown. Call this only once every resource has been closed by the caller.
    """
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed pipe: nothing left to flush into
            pass
    os._exit(code)
