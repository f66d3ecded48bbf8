"""What the compose tests share (tests/deploy/test_compose.py: the static checks;
tests/deploy/test_compose_live.py: the live stack of `make compose-test`)."""

from __future__ import annotations

import os

from ibvs_testing import REPO

COMPOSE = REPO / "docker-compose.yml"
STACK = ("router", "sim", "detector", "controller")


def defaults_env() -> dict[str, str]:
    """This process's environment without any setting of the compose file (IBVS_*, COMPOSE_*):
    compose sees its defaults."""
    return {k: v for k, v in os.environ.items() if not k.startswith(("IBVS_", "COMPOSE_"))}
