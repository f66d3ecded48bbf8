"""The floors of the house (docs/architecture.md), enforced on the source: every import of a
project module, at module level or inside a function, goes down or sideways within a package,
never up. Pure: reads the files with ``ast``."""

from __future__ import annotations

import ast
from pathlib import Path

from ibvs_testing import REPO

# package -> the project packages it may import (besides itself)
FLOORS: dict[str, set[str]] = {
    "schemas": set(),
    "common": {"schemas"},
    "robot": {"schemas", "common"},
    "sim": {"schemas", "common", "robot", "mavlink"},  # the stand-in autopilot speaks the driver's MAVLink
    "camera": {"schemas", "common", "robot"},  # a real camera's driver
    "detector": {"schemas", "common", "robot"},
    "controller": {"schemas", "common", "robot"},
    "view": {"schemas", "common", "robot", "sim", "detector", "controller", "mavlink"},
    "foxglove": {"schemas", "common", "robot", "sim", "detector", "controller", "mavlink"},
    "ros2": {"schemas", "common", "robot"},  # the bridge (a front end) and the ros2 robot driver
    "mavlink": {"schemas", "common", "robot"},  # the MAVLink vehicle driver
    "task_cli": {"schemas", "common", "robot", "sim", "camera", "detector", "controller", "view", "foxglove",
                 "ros2", "mavlink"},
}
TOOLS = {"task_cli"}  # the packages that may know the CLI


def _package(path: Path) -> str:
    rel = path.relative_to(REPO).parts
    return "schemas" if rel[0] == "schemas" else rel[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported project package) of every absolute import in ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        for name in names:
            parts = name.split(".")
            if parts[0] == "schemas":
                out.append((node.lineno, "schemas"))
            elif parts[0] == "services" and len(parts) > 1:
                out.append((node.lineno, parts[1]))
    return out


SOURCES = sorted([*(REPO / "schemas").rglob("*.py"), *(p for p in (REPO / "services").rglob("*.py")
                                                      if len(p.relative_to(REPO).parts) > 2)])


def test_every_package_has_a_floor():
    assert {_package(p) for p in SOURCES} == set(FLOORS)


def test_imports_go_down_never_up():
    bad = [f"{path.relative_to(REPO)}:{line} imports {target}" for path in SOURCES
           for line, target in _imports(path)
           if target != _package(path) and target not in FLOORS[_package(path)]]
    assert not bad, bad


def test_no_service_imports_the_cli():
    users = sorted({str(p.relative_to(REPO)) for p in SOURCES if _package(p) not in TOOLS
                    and any(t == "task_cli" for _, t in _imports(p))})
    assert users == []
