"""`ibvs task send` checks every flag before anything is sent (issue 18): a usage error (exit 2)
and not one goal query reaches the (stand-in) server on a real router."""

from __future__ import annotations

import os
import subprocess
import time

import pytest
from ibvs_testing import REPO, ibvs_cmd


@pytest.fixture
def goal_counter(node):
    """A queryable on servo/goal that counts (and rejects) every goal, plus the server's token."""
    seen: list[bytes] = []

    def on_query(q):
        seen.append(q.payload.to_bytes() if q.payload is not None else b"")
        q.drop()

    qbl = node.session.declare_queryable(node.keys.servo_goal, on_query)
    tok = node.session.liveliness().declare_token(node.keys.alive("controller"))
    time.sleep(0.2)
    yield seen
    tok.undeclare()
    qbl.undeclare()


def send(settings, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "IBVS_ENDPOINT": settings.endpoint, "IBVS_ROBOT": settings.robot}
    return subprocess.run(ibvs_cmd("task", "send", "--tag", "0", *args), capture_output=True, text=True,
                          timeout=60, env=env, cwd=REPO)


@pytest.mark.parametrize("args,named", [
    (("--timeout", "1e10"), "--timeout"),
    (("--wall-timeout", "1e300"), "--wall-timeout"),
    (("--wall-timeout", "inf"), "--wall-timeout"),
    (("--timeout", "nan"), "--timeout"),
    (("--depth", "-1"), "--depth"),
    (("--tol-translation", "0"), "--tol-translation"),
    (("--server-timeout", "1e12"), "--server-timeout"),
    (("--tag", str(2**40)), "--tag"),
    (("--family", "x" * 1000), "--family"),
])
def test_bad_flags_are_usage_errors_and_nothing_is_sent(settings, goal_counter, args, named):
    r = send(settings, *args)
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    assert named in r.stderr and "Traceback" not in r.stderr
    time.sleep(0.2)
    assert goal_counter == []


def test_a_valid_goal_reaches_the_server(settings, goal_counter):
    # the stand-in ends the stream without a reply: the client reports it (exit 7), the goal was sent
    r = send(settings, "--timeout", "30", "--wall-timeout", "5")
    assert r.returncode == 7, r.stderr
    assert len(goal_counter) == 1
