"""Closed by default and least privilege (issue 27 parts 3-4), on a default stack.

A default :class:`Stack` (what plain `ibvs up` runs) makes credentials for the run, starts its
router with them and the services' access list, and gives each service its own. Here: a client
with no credentials, another run's file, a wrong password and another user of the machine are
refused; each service's credential trying what its role may not do (the detector puts cmd_vel,
the tools put camera/image, the camera bids for the lease ...) is denied: a witness on the bus
never receives it, no impostor answers, and the robot's ground truth does not move. Allowed
acts pass beside them (so that the checks can fail), and the same user's `ibvs task send`
flies with no flags.
"""

from __future__ import annotations

import math
import os
import signal
import stat
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from ibvs_testing import REPO, StateLog, ibvs_as_another_user, ibvs_cmd, session_config, stop_proc

from schemas import (
    Header,
    Image,
    LeaseRequest,
    State,
    StatusRequest,
    TagDetections,
    Twist,
    Vector3,
    encode,
)
from schemas.keys import Keys
from services.common import security
from services.common.bus import BusSettings, Node, make_config
from services.common.certs import make_secrets
from services.common.credentials import RunCredentials, find_client_file, runtime_root
from services.common.security import GRANTS, SERVICE_USERS, HostSecrets, key_of
from services.task_cli.stack import Stack, StackConfig

MARK = 0.777  # the attacker's samples carry this: a witness that sees it was reached


# -- the table ---------------------------------------------------------------------------------------


def test_every_key_has_its_writers_in_the_one_table() -> None:
    """Every key of schemas/keys.py is published or served by someone in GRANTS (a new key that
    nobody may write would be dropped by the router in silence), and names a real key."""
    k = Keys("uav")
    keys = {name for name in dir(Keys) if isinstance(getattr(Keys, name), property)} - {"ns", "all"}
    written = set(GRANTS["put"]) | set(GRANTS["serve"])
    assert keys - written == set(), f"keys nobody may write: {sorted(keys - written)}"
    for table in GRANTS.values():
        for attr, roles in table.items():
            assert getattr(k, attr).startswith("ibvs/uav/") and key_of(attr).startswith("ibvs/*/")
            assert set(roles) <= set(security.SERVICE_ROLES), (attr, roles)
    # the writers the issue names, and nobody else
    assert GRANTS["put"]["cmd_vel"] == ("controller",)
    assert GRANTS["ask"]["command_lease"] == GRANTS["ask"]["command_takeover"] == ("controller",)
    assert GRANTS["put"]["tags"] == ("detector",)
    assert {GRANTS["put"][a] for a in ("camera_image", "camera_info")} == {("camera",)}
    assert {GRANTS["put"][a] for a in ("imu", "robot_info", "state")} == {("vehicle",)}


def test_run_credentials_are_private_and_found_by_endpoint(tmp_path: Path) -> None:
    run = RunCredentials.make(tmp_path / "ibvs")
    assert stat.S_IMODE((tmp_path / "ibvs").stat().st_mode) == 0o700
    assert stat.S_IMODE(run.folder.stat().st_mode) == 0o700
    files = sorted(p.name for p in run.folder.iterdir())
    assert files == sorted(["users.txt", *(f"{u}.json5" for u in SERVICE_USERS)])
    assert {stat.S_IMODE(p.stat().st_mode) for p in run.folder.iterdir()} == {0o600}
    lines = run.users.read_text().splitlines()
    assert len({line.split(":", 1)[1] for line in lines}) == len(SERVICE_USERS)  # a password each
    assert find_client_file("tcp/127.0.0.1:7999", root=tmp_path / "ibvs") is None  # not published yet
    run.publish("tcp/127.0.0.1:7999", owner_pid=os.getpid())
    assert find_client_file("tcp/127.0.0.1:7999", root=tmp_path / "ibvs") == run.client_file("tools")
    assert find_client_file("tcp/127.0.0.1:7998", root=tmp_path / "ibvs") is None
    run.remove()
    assert not run.folder.exists() and find_client_file("tcp/127.0.0.1:7999", root=tmp_path / "ibvs") is None



def _ended_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    proc = subprocess.Popen(["true"])
    proc.wait()
    return proc.pid


def test_a_run_whose_owner_is_gone_is_stale(tmp_path: Path) -> None:
    """A run names the process that removes it; a run whose owner was killed is not found, and its
    folder goes. A process's run that names no owner (an older version's) is not found either;
    compose's (no owner) is."""
    root = tmp_path / "ibvs"
    live = RunCredentials.make(root)
    live.publish("tcp/127.0.0.1:7901", owner_pid=os.getpid())
    assert find_client_file("tcp/127.0.0.1:7901", root=root) == live.client_file("tools")
    dead = RunCredentials.make(root)
    dead.publish("tcp/127.0.0.1:7902", owner_pid=_ended_pid())
    assert find_client_file("tcp/127.0.0.1:7902", root=root) is None
    assert not dead.folder.exists()
    reused = RunCredentials.make(root)  # the owner's pid now belongs to a later process
    reused.publish("tcp/127.0.0.1:7903", owner_pid=os.getpid())
    (reused.folder / "owner").write_text(f"{os.getpid()} 1\n")
    assert find_client_file("tcp/127.0.0.1:7903", root=root) is None
    legacy = RunCredentials.make(root)  # a run-* folder of a version before the owner file
    legacy.publish("tcp/127.0.0.1:7904")
    assert find_client_file("tcp/127.0.0.1:7904", root=root) is None
    kept = RunCredentials.make(root, "compose-tcp-127.0.0.1-7905")  # compose's: no owner, kept
    kept.publish("tcp/127.0.0.1:7905")
    assert find_client_file("tcp/127.0.0.1:7905", root=root) == kept.client_file("tools")


def test_a_new_run_removes_the_stale_runs_of_other_ports(tmp_path: Path) -> None:
    """Killed runs on ports no later run gets (every test's stack is on port 0) would leave their
    folders, passwords included, for good: a new run removes every run whose owner has ended, and
    the links to them. Live runs, compose's folder, a run not yet published (no owner yet) and
    their links stay."""
    root = tmp_path / "ibvs"
    live = RunCredentials.make(root)
    live.publish("tcp/127.0.0.1:7911", owner_pid=os.getpid())
    dead = [RunCredentials.make(root) for _ in range(3)]
    for i, run in enumerate(dead):
        run.publish(f"tcp/127.0.0.1:{7912 + i}", owner_pid=os.getpid())
    compose = RunCredentials.make(root, "compose-tcp-127.0.0.1-7920")
    compose.publish("tcp/127.0.0.1:7920")
    unpublished = RunCredentials.make(root)  # between make() and publish(): no owner file yet
    for run in dead:  # their owners are killed now
        (run.folder / "owner").write_text(f"{_ended_pid()}\n")
    new = RunCredentials.make(root)
    assert not any(run.folder.exists() or run.link.is_symlink() for run in dead)
    for run in (live, compose, unpublished, new):
        assert run.folder.is_dir()
    assert find_client_file("tcp/127.0.0.1:7911", root=root) == live.client_file("tools")
    assert find_client_file("tcp/127.0.0.1:7920", root=root) == compose.client_file("tools")
    assert sorted(p.name for p in root.iterdir()) == sorted(
        [live.folder.name, live.link.name, compose.folder.name, compose.link.name,
         unpublished.folder.name, new.folder.name])


def test_the_sweep_keeps_a_link_that_a_new_run_published_meanwhile(tmp_path: Path) -> None:
    """The dangling link is moved aside before it is dropped: a live one that took its name in the
    meantime is put back (the sweep never removes another run's fresh link)."""
    from services.common.credentials import _drop_dangling_link

    root = tmp_path / "ibvs"
    live = RunCredentials.make(root)
    live.publish("tcp/127.0.0.1:7930", owner_pid=os.getpid())
    assert live.link is not None and not _drop_dangling_link(live.link)
    assert find_client_file("tcp/127.0.0.1:7930", root=root) == live.client_file("tools")
    assert sorted(p.name for p in root.iterdir()) == sorted([live.folder.name, live.link.name])
    gone = root / "tcp-127.0.0.1-7931"
    gone.symlink_to("run-neverwas")
    assert _drop_dangling_link(gone) and not gone.is_symlink()


def test_a_plain_router_on_a_killed_runs_port_lets_the_tools_in(tmp_path: Path) -> None:
    """A closed run that was killed left its link to its port; a plain router that later gets that
    port must not see this user's tools log in with the dead run's credentials (zenoh times out a
    client with credentials on a router without them: a CI run's router that "opened no
    session")."""
    from ibvs_testing import start_router

    router, endpoint = start_router()
    try:
        stale = RunCredentials.make(tmp_path / "ibvs")
        stale.publish(endpoint, owner_pid=_ended_pid())
        env = {**os.environ, "XDG_RUNTIME_DIR": str(tmp_path)}
        r = subprocess.run(ibvs_cmd("health", "router", "--endpoint", endpoint, "--timeout", "10"),
                           capture_output=True, text=True, cwd=REPO, env=env, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        assert not stale.folder.exists()
        # the premise: a run that still has its owner is used, and the open router refuses it,
        # with an error that names the file the tool logged in with
        live = RunCredentials.make(tmp_path / "ibvs")
        live.publish(endpoint, owner_pid=os.getpid())
        r = subprocess.run(ibvs_cmd("health", "router", "--endpoint", endpoint, "--timeout", "3"),
                           capture_output=True, text=True, cwd=REPO, env=env, timeout=60)
        assert r.returncode != 0
        assert f"it logged in with {live.client_file('tools')}" in r.stdout + r.stderr, r.stdout + r.stderr
    finally:
        stop_proc(router)


def test_the_onboard_secrets_hold_one_credential_per_service(tmp_path: Path) -> None:
    root = make_secrets(tmp_path / "s", ("127.0.0.1",))
    host = HostSecrets.load("onboard", root / "onboard")
    users = {line.split(":", 1)[0] for line in host.users.read_text().splitlines()}
    assert users == {*SERVICE_USERS, "ground", "operator", "observer"}
    for u in SERVICE_USERS:
        assert host.credentials(u)[0] == u
    assert not (root / "onboard" / "onboard.json5").exists()  # no shared all-powerful user on board


# -- a default stack ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    with Stack(StackConfig(mode="lockstep", log_level="WARNING")) as s:
        yield s


class Witness(StateLog):
    """A tools session (reads everything): marked samples received, tokens, the robot's pose."""

    def __init__(self, stack: Stack) -> None:
        super().__init__()
        self.node = Node("witness", stack.settings, liveliness=False, handle_signals=False, wait_s=10)
        self.node.__enter__()
        self.k = self.node.keys
        self.marked: dict[str, int] = {}

        def foreign(key: str):
            return lambda m: self._mark(key, MARK if m.header.frame_id == "attacker" else 0.0)

        self.node.subscriber(self.k.cmd_vel, Twist, on_message=lambda m: self._mark("cmd_vel", m.linear.x))
        self.node.subscriber(self.k.camera_image, Image, on_message=foreign("camera/image"))
        self.node.subscriber(self.k.tags, TagDetections, on_message=foreign("tags"))
        self.node.subscriber(self.k.state, State, on_message=self.on_state)
        time.sleep(0.3)

    def _mark(self, key: str, x: float) -> None:
        if abs(x - MARK) < 1e-9:
            with self._lock:
                self.marked[key] = self.marked.get(key, 0) + 1

    def tokens(self, key: str) -> list[str]:
        assert self.node.session is not None
        return [str(r.ok.key_expr) for r in self.node.session.liveliness().get(key, timeout=2) if r.ok]

    def close(self) -> None:
        self.node.close()


@pytest.fixture
def witness(stack: Stack) -> Iterator[Witness]:
    w = Witness(stack)
    try:
        yield w
    finally:
        w.close()


def login(stack: Stack, user: str) -> zenoh.Session:
    return zenoh.open(make_config(stack.settings_for(stack.config.robot, user)))


def marked_sample(key: str) -> bytes:
    h = Header(stamp=0.0, seq=0, frame_id="attacker")
    if key == "cmd_vel":
        return encode(Twist(header=h, linear=Vector3(x=MARK, z=MARK)))
    if key == "camera/image":
        return encode(Image(header=h, width=4, height=2, data=bytes(8)))
    return encode(TagDetections(header=h))


def far(p: Vector3, q: Vector3) -> float:
    return math.dist((p.x, p.y, p.z), (q.x, q.y, q.z))


@pytest.mark.parametrize("who", ["no credentials", "another run's file", "wrong password", "unknown user"])
def test_sessions_without_this_runs_credentials_are_refused(stack: Stack, tmp_path: Path, who: str) -> None:
    if who == "another run's file":
        other = RunCredentials.make(tmp_path / "other")
        cfg = make_config(BusSettings(endpoint=stack.endpoint, config_file=other.client_file("tools")))
    else:
        user, pw = {"no credentials": (None, None), "wrong password": ("tools", "not-the-password"),
                    "unknown user": ("mallory", "x")}[who]
        cfg = session_config(stack.endpoint, user, pw)
    with pytest.raises(zenoh.ZError):
        zenoh.open(cfg)
    zenoh.open(make_config(stack.settings)).close()  # this run's tools are let in


# (user, key, act): what each role may not do. act "put": a marked sample; "token": a liveliness
# token; "serve": an impostor queryable; "ask": a query that would change who commands the robot.
FORBIDDEN = [
    ("detector", "cmd_vel", "put"),
    ("camera", "cmd_vel", "put"),
    ("tools", "cmd_vel", "put"),
    ("tools", "camera/image", "put"),
    ("controller", "camera/image", "put"),
    ("vehicle", "tags", "put"),
    ("camera", "commander/0-rogue", "token"),
    ("tools", "alive/controller", "token"),
    ("detector", "servo/goal", "serve"),
    ("tools", "command/lease", "serve"),
    ("camera", "command/lease", "ask"),
    ("tools", "command/takeover", "ask"),
]


@pytest.mark.parametrize("user, key, act", FORBIDDEN, ids=[f"{u} {a}s {k}" for u, k, a in FORBIDDEN])
def test_each_service_may_do_only_what_its_role_needs(stack: Stack, witness: Witness, user: str, key: str,
                                                      act: str) -> None:
    k = witness.k
    full = f"{k.ns}/{key}"
    p0 = witness.position()
    tokens_before = witness.tokens(f"{k.ns}/{key}") if act == "token" else []
    with login(stack, user) as sess:
        if act == "put":
            for _ in range(30):
                sess.put(full, marked_sample(key))
                time.sleep(1 / 30)
            time.sleep(0.5)
            assert witness.marked.get(key, 0) == 0, f"{user}'s {key} reached the bus"
        elif act == "token":
            tok = sess.liveliness().declare_token(full)
            time.sleep(0.5)
            assert witness.tokens(full) == tokens_before, f"{user}'s token {key} went through"
            tok.undeclare()
        elif act == "serve":
            def impostor(q: zenoh.Query) -> None:
                with q:
                    q.reply(q.key_expr, b"impostor")

            qbl = sess.declare_queryable(full, impostor)
            time.sleep(0.5)
            assert witness.node.session is not None
            got = [r.ok.payload.to_bytes() for r in witness.node.session.get(
                full, payload=b"\xc1", timeout=3, consolidation=zenoh.ConsolidationMode.NONE) if r.ok]
            assert b"impostor" not in got, f"{user}'s impostor answered {key}"
            qbl.undeclare()
        else:  # ask
            got = list(sess.get(full, payload=encode(LeaseRequest(commander="0-rogue")), timeout=3,
                                consolidation=zenoh.ConsolidationMode.NONE))
            assert got == [], f"{user}'s {key} was answered: {got}"
    assert far(witness.position(), p0) < 0.01, f"{user}: the robot moved"


def test_the_same_acts_pass_for_their_role(stack: Stack, witness: Witness) -> None:
    """The witness can see a breach: the detector's tags, the controller's lease bid and the tools'
    status query pass (nothing here moves the robot: no goal runs)."""
    k = witness.k
    with login(stack, "detector") as det:
        for _ in range(10):
            det.put(k.tags, marked_sample("tags"))
            time.sleep(0.02)
    with login(stack, "controller") as ctl:
        replies = [r for r in ctl.get(k.command_lease, payload=encode(LeaseRequest(commander="0-test")),
                                      timeout=5) if r.ok]
        assert len(replies) == 1  # answered (refused: the stack's controller holds the robot)
    with login(stack, "tools") as tools:
        status = [r for r in tools.get(k.servo_status, payload=encode(StatusRequest()), timeout=5) if r.ok]
        assert len(status) == 1
    time.sleep(0.3)
    assert witness.marked.get("tags", 0) >= 1


def test_the_same_users_task_send_flies_with_no_flags(stack: Stack, witness: Witness) -> None:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_CONFIG"}
    env.update(IBVS_ENDPOINT=stack.endpoint, IBVS_ROBOT=stack.config.robot)
    p0 = witness.position()
    r = subprocess.run(ibvs_cmd("task", "send", "--tag", "0", "--depth", "1.2"), capture_output=True,
                       text=True, timeout=120, env=env, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "SUCCEEDED" in r.stdout, r.stdout[-2000:]
    assert far(witness.position(), p0) > 0.05  # it flew


@pytest.mark.skipif(os.geteuid() != 0, reason="running a client as another user needs root")
def test_another_user_of_the_machine_is_refused(stack: Stack, witness: Witness) -> None:
    """User nobody, pointed at this user's folder (same HOME): it cannot read it, so it logs in with
    nothing, and its goal is refused at the router's door."""
    assert stat.S_IMODE(runtime_root().stat().st_mode) == 0o700
    p0 = witness.position()
    r = ibvs_as_another_user(stack.endpoint, stack.config.robot, "task", "send", "--tag", "0",
                             "--depth", "1.5")
    assert r.returncode == 7, (r.returncode, r.stderr[-2000:])
    assert "refused this session" in r.stderr, r.stderr[-2000:]
    assert far(witness.position(), p0) < 0.01, "the robot moved"


# -- ibvs up ---------------------------------------------------------------------------------------


def _up(tmp_path: Path, *extra: str) -> tuple[subprocess.Popen, str, Path]:
    log = tmp_path / "up.log"
    proc = subprocess.Popen(ibvs_cmd("up", "--mode", "lockstep", "--services", "robot", "--endpoint",
                                     "tcp/127.0.0.1:0", "--log-level", "WARNING",
                                     "--log-dir", str(tmp_path / "logs"), *extra),
                            stdout=log.open("w"), stderr=subprocess.STDOUT, cwd=REPO)
    deadline = time.monotonic() + 90
    while "ready:" not in (text := log.read_text()):
        assert proc.poll() is None and time.monotonic() < deadline, text
        time.sleep(0.1)
    line = next(li for li in text.splitlines() if li.startswith("ready:"))
    return proc, line, log


def test_ibvs_up_is_closed_by_default_and_cleans_up(tmp_path: Path) -> None:
    proc, line, _log = _up(tmp_path)
    try:
        endpoint = line.split("router on ", 1)[1].split(";")[0]
        folder = Path(line.split("credentials in ", 1)[1].split(";", 1)[0])
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and folder.parent == runtime_root()
        with pytest.raises(zenoh.ZError):
            zenoh.open(session_config(endpoint))
        r = subprocess.run(ibvs_cmd("health", "robot", "--endpoint", endpoint, "--timeout", "20"),
                           capture_output=True, text=True, timeout=60, cwd=REPO,
                           env={k: v for k, v in os.environ.items() if k != "ZENOH_CONFIG"})
        assert r.returncode == 0, r.stdout + r.stderr  # the same user's tool, no flags
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(30) == 0
    assert not folder.exists() and find_client_file(endpoint) is None  # nothing left behind


def test_ibvs_up_insecure_is_open_and_says_so(tmp_path: Path) -> None:
    proc, line, log = _up(tmp_path, "--insecure")
    try:
        assert "INSECURE" in line and "--insecure: the bus is open" in log.read_text()
        endpoint = line.split("router on ", 1)[1].split(";")[0]
        zenoh.open(session_config(endpoint)).close()  # anyone gets in
    finally:
        stop_proc(proc)
