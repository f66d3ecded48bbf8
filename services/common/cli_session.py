"""A short-lived bus session for CLI commands: fails fast (exit 7) when the router is away."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from services.common.bus import BusError, BusSettings, Node
from services.common.cli_errors import NoServer


@contextlib.contextmanager
def cli_node(settings: BusSettings, name: str = "cli", wait_s: float = 3.0) -> Iterator[Node]:
    try:
        node = Node(name, settings, liveliness=False, handle_signals=False, wait_s=wait_s)
        node.__enter__()
    except BusError as exc:
        raise NoServer(str(exc)) from None
    try:
        yield node
    finally:
        node.close()
