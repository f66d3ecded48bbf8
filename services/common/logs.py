"""Logging set-up shared by the services (stderr, one line per record)."""

from __future__ import annotations

import logging
import os


def setup_logging(level: str | None = None, service: str = "ibvs") -> None:
    lvl = (level or os.environ.get("IBVS_LOG_LEVEL") or "INFO").upper()
    logging.basicConfig(
        level=getattr(logging, lvl, logging.INFO),
        format=f"%(asctime)s {service} %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        force=True,
    )
