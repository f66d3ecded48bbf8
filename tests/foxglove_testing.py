"""Helpers of the Foxglove tests: the Node project with Foxglove's own TypeScript packages."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

NODE_DIR = Path(__file__).parent / "foxglove" / "node"


def node_binary() -> str:
    """``node``, with tests/foxglove/node/node_modules installed (``npm ci``, done by make test);
    skips when absent in a user's clone, fails in CI."""
    node = shutil.which("node")
    if node is None or not (NODE_DIR / "node_modules" / "@mcap" / "core").exists():
        msg = f"node or {NODE_DIR}/node_modules missing: run `npm ci` there (make test does)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return node
