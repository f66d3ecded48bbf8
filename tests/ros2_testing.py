"""Helpers of tests/ros2 (and bench/ros2.py): the ROS 2 side runs as subprocesses under .venv-ros2.

One ROS_DOMAIN_ID per test session (random: other engineers' ROS 2 runs on this machine stay
apart) and the loopback-only Fast DDS profile for every ROS 2 process (services/ros2/env.py).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from services.ros2 import env as ros2_env

REPO = Path(__file__).resolve().parents[1]
ROS_SIDE = REPO / "tests" / "ros2" / "ros_side.py"
DOMAIN = int(os.environ.get("IBVS_TEST_ROS_DOMAIN") or ros2_env.random_domain())


def ros2_python() -> Path:
    """.venv-ros2's python; skips only where it cannot exist (not x86_64), fails in CI."""
    try:
        return ros2_env.python()
    except ros2_env.Ros2Missing as exc:
        if platform.machine() != "x86_64" and not os.environ.get("CI"):
            pytest.skip(f"ROS 2 Jazzy wheels are x86_64 only (this is {platform.machine()})")
        pytest.fail(str(exc))


def ros_env(**extra: str) -> dict[str, str]:
    e = ros2_env.ros_env(DOMAIN)
    e["PYTHONPATH"] = str(REPO)  # this tree's code (a worktree), not the .pth's checkout
    e.update(extra)
    return e


def ros_side(*args: str, timeout: float = 120.0, ns: str = "uav") -> dict:
    """Run tests/ros2/ros_side.py under .venv-ros2; its JSON output."""
    r = subprocess.run([str(ros2_python()), str(ROS_SIDE), "--ns", ns, *args], capture_output=True, text=True,
                       timeout=timeout, env=ros_env(), cwd=REPO)
    if r.returncode != 0:
        raise AssertionError(f"ros_side {args} failed ({r.returncode}):\n{r.stderr[-4000:]}")
    return json.loads(r.stdout)


def start_bridge(endpoint: str, robot: str, log: Path, *args: str) -> subprocess.Popen:
    """``ibvs ros2 ARGS`` as a user runs it (the click command re-executes under .venv-ros2)."""
    ros2_python()
    f = log.open("w")
    env = ros_env(IBVS_ENDPOINT=endpoint, IBVS_ROBOT=robot)
    return subprocess.Popen([sys.executable, "-m", "services.task_cli.cli", "ros2", *args], stdout=f,
                            stderr=subprocess.STDOUT, env=env, cwd=REPO, start_new_session=True)


def sockets(pid: int) -> list[tuple[str, str]]:
    """(udp | tcp, local address) of every UDP and TCP socket of process ``pid`` (``ss -tuanp``:
    IPv4 and IPv6, listening or not)."""
    out = subprocess.run(["ss", "-tuanp"], capture_output=True, text=True, check=True).stdout
    return sorted((line.split()[0], line.split()[4]) for line in out.splitlines() if f"pid={pid}," in line)


# Where a loopback-only ROS 2 process may have sockets: 127.0.0.1, and the Fast DDS discovery
# multicast group, which the profile joins on lo only (services/ros2/fastdds_loopback.xml).
LOOPBACK = ("127.0.0.1:", "239.255.0.1:")


def beyond_loopback(pid: int) -> list[tuple[str, str]]:
    """The sockets of ``pid`` bound anywhere but :data:`LOOPBACK` (0.0.0.0, [::], a host address)."""
    return [s for s in sockets(pid) if not s[1].startswith(LOOPBACK)]
