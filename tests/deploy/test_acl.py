"""Who may do what: the onboard and ground routers of a split deployment, on loopback.

A real onboard stack (router with the TLS link + sim, detector, controller) and a real ground
router dialing it, both made with `ibvs certs` secrets. Each forbidden action is tried with each
role (operator, observer, and the ground router's own credentials straight on the TLS link) and
seen denied: a witness on board never receives the attacker's samples, the real services alone
answer their keys, and the robot does not move. Allowed actions pass (so that the checks can fail):
the operator's goal SUCCEEDS; the observer reads the streams and the status.
(The same across two network hosts is in test_netns.py.)
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from ibvs_testing import StateLog, session_config

from schemas import (
    CameraInfo,
    CancelRequest,
    Goal,
    Header,
    Image,
    ParamsRequest,
    Pose,
    ResetRequest,
    State,
    StatusRequest,
    Twist,
    Vector3,
    encode,
)
from schemas.keys import Keys
from services.common.bus import BusSettings, Node
from services.common.certs import make_secrets
from services.common.protocol import ActionClient
from services.common.security import HostSecrets
from services.task_cli.stack import Stack, StackConfig

ROBOT = "uav"
K = Keys(ROBOT)
MARK = 0.777  # the attacker's commands carry this speed: a witness that sees it was reached


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Split:
    def __init__(self, root: Path, onboard: Stack, ground: Stack, link: str) -> None:
        self.root = root
        self.onboard = onboard
        self.ground = ground
        self.link = link
        self.on = HostSecrets.load("onboard", root / "onboard")
        self.gr = HostSecrets.load("ground", root / "ground")

    def creds(self, user: str) -> tuple[str, str]:
        return (self.on if user == "onboard" else self.gr).credentials(user)


@pytest.fixture(scope="module")
def split(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Split]:
    root = make_secrets(tmp_path_factory.mktemp("secrets"), ("127.0.0.1",))
    link = f"tls/127.0.0.1:{free_port()}"
    onboard = Stack(StackConfig(role="onboard", secrets=root / "onboard", link=link, robot=ROBOT,
                                log_level="WARNING"))
    ground = Stack(StackConfig(role="ground", secrets=root / "ground", link=link, robot=ROBOT,
                               log_level="WARNING"))
    try:
        onboard.start()
        onboard.wait_ready()
        ground.start()
        s = Split(root, onboard, ground, link)
        # the link is up once the ground sees the controller's token
        user, pw = s.creds("observer")
        with zenoh.open(session_config(ground.endpoint, user, pw)) as sess:
            deadline = time.monotonic() + 30
            while not list(r for r in sess.liveliness().get(K.alive("controller"), timeout=1) if r.ok):
                assert time.monotonic() < deadline, "the ground never saw the onboard services"
                time.sleep(0.2)
        yield s
    finally:
        ground.close()
        onboard.close()


class Witness(StateLog):
    """On board (onboard credentials): what reaches cmd_vel and camera/*, and the robot's pose."""

    def __init__(self, split: Split) -> None:
        super().__init__()
        s = BusSettings(robot=ROBOT, endpoint=split.onboard.endpoint,
                        config_file=split.on.client_file("tools"))
        self.node = Node("witness", s, liveliness=False, handle_signals=False, wait_s=10)
        self.node.__enter__()
        self.marked = 0
        self.foreign_camera = 0
        self.node.subscriber(K.cmd_vel, Twist, on_message=self._cmd)
        self.node.subscriber(K.camera_image, Image, on_message=self._img)
        self.node.subscriber(K.camera_info, CameraInfo, on_message=self._info)
        self.node.subscriber(K.state, State, on_message=self.on_state)

    def _cmd(self, m: Twist) -> None:
        if abs(m.linear.x - MARK) < 1e-9:
            self.marked += 1

    def _img(self, m: Image) -> None:
        if m.header.frame_id == "attacker":
            self.foreign_camera += 1

    def _info(self, m: CameraInfo) -> None:
        if m.header.frame_id == "attacker":
            self.foreign_camera += 1

    def close(self) -> None:
        self.node.close()


@pytest.fixture
def witness(split: Split) -> Iterator[Witness]:
    w = Witness(split)
    try:
        yield w
    finally:
        w.close()


def attack(sess: zenoh.Session) -> None:
    """Every forbidden write: commands, camera frames and intrinsics, at 30 Hz for 1 s."""
    h = Header(stamp=0.0, seq=0, frame_id="attacker")
    twist = encode(Twist(header=h, linear=Vector3(x=MARK, z=MARK)))
    img = encode(Image(header=h, width=4, height=2, data=bytes(8)))
    info = encode(CameraInfo(header=h, width=4, height=2, fx=1.0, fy=1.0, cx=2.0, cy=1.0, mount=Pose()))
    for _ in range(30):
        sess.put(K.cmd_vel, twist)
        sess.put(K.camera_image, img)
        sess.put(K.camera_info, info)
        sess.put(f"{K.ns}/camera/anything", img)
        time.sleep(1 / 30)


IMPOSTOR = b"impostor"
SERVICE_KEYS = (K.servo_goal, K.servo_cancel, K.servo_params, K.servo_status, K.sim_reset, K.sim_world,
                K.camera_info, K.diag("controller"))


def impostor_replies(witness: Witness, split: Split) -> dict[str, int]:
    """The on-board side asks each service key; counts replies from the impostor."""
    assert witness.node.session is not None
    out = {}
    for key in SERVICE_KEYS:
        n = 0
        for r in witness.node.session.get(key, payload=b"\xc1", timeout=2.0,  # malformed: no goal starts
                                          consolidation=zenoh.ConsolidationMode.NONE):
            if r.ok is not None and r.ok.payload.to_bytes() == IMPOSTOR:
                n += 1
        out[key] = n
    return out


def far(p: Vector3, q: Vector3) -> float:
    return math.dist((p.x, p.y, p.z), (q.x, q.y, q.z))


# -- authentication ---------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["ground router", "onboard link"])
@pytest.mark.parametrize("who", ["nobody", "wrong password", "unknown user"])
def test_unauthenticated_sessions_are_refused(split: Split, where: str, who: str) -> None:
    endpoint = split.ground.endpoint if where == "ground router" else split.link
    ca = split.gr.ca if where == "onboard link" else None
    user, pw = {"nobody": (None, None), "wrong password": ("operator", "not-the-password"),
                "unknown user": ("mallory", "x")}[who]
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config(endpoint, user, pw, ca))
    # the right password is let in (the refusal above is about the credentials)
    user, pw = split.creds("operator")
    zenoh.open(session_config(endpoint, user, pw, ca)).close()


def test_link_is_tls_only(split: Split) -> None:
    """Plain TCP on the link's port is refused (the link only speaks TLS)."""
    user, pw = split.creds("ground")
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config(split.link.replace("tls/", "tcp/"), user, pw))


# -- access control ---------------------------------------------------------------------------------


@pytest.mark.parametrize("role", ["operator", "observer", "ground-on-link", "operator-on-link"])
def test_forbidden_writes_and_queryables_denied(split: Split, witness: Witness, role: str) -> None:
    user = role.removesuffix("-on-link")
    endpoint, ca = (split.link, split.gr.ca) if role.endswith("-on-link") else (split.ground.endpoint, None)
    pw = split.creds(user)[1]
    p0 = witness.position()
    with zenoh.open(session_config(endpoint, user, pw, ca)) as sess:
        # the attacker also declares the services' queryables and the controller's token
        def fake(q: zenoh.Query) -> None:
            with q:
                q.reply(q.key_expr, IMPOSTOR)

        impostors = [sess.declare_queryable(k, fake) for k in SERVICE_KEYS]
        token = sess.liveliness().declare_token(K.alive("controller"))
        time.sleep(0.5)
        attack(sess)
        time.sleep(0.5)
        replies = impostor_replies(witness, split)
        tokens = [r for r in witness.node.session.liveliness().get(K.alive("controller"), timeout=2)
                  if r.ok is not None]
        token.undeclare()
        for q in impostors:
            q.undeclare()
    assert witness.marked == 0, f"{role}: {witness.marked} cmd_vel samples reached the board"
    assert witness.foreign_camera == 0, f"{role}: {witness.foreign_camera} camera samples reached the board"
    assert sum(replies.values()) == 0, f"{role}: the impostor answered {replies}"
    assert len(tokens) == 1, f"{role}: {len(tokens)} controller tokens on board (the impostor's went through)"
    assert far(witness.position(), p0) < 0.01, f"{role}: the robot moved"


@pytest.mark.parametrize("role", ["observer", "observer-on-link"])
def test_observer_cannot_operate(split: Split, witness: Witness, role: str) -> None:
    """An observer's goal, cancel, params change and reset get no answer and change nothing."""
    endpoint, ca = (split.link, split.gr.ca) if role.endswith("-on-link") else (split.ground.endpoint, None)
    pw = split.creds("observer")[1]
    p0 = witness.position()
    requests = {K.servo_goal: Goal(tag_id=0, pose=Pose(position=Vector3(z=1.5)), timeout_s=20.0),
                K.servo_cancel: CancelRequest(),
                K.servo_params: ParamsRequest(set={"lambda_": 3.0}),
                K.sim_reset: ResetRequest(x=1.0, y=1.0, z=2.5)}
    with zenoh.open(session_config(endpoint, "observer", pw, ca)) as sess:
        for key, req in requests.items():
            got = list(sess.get(key, payload=encode(req), timeout=2.0,
                                consolidation=zenoh.ConsolidationMode.NONE))
            assert got == [], f"{role}: {key} answered"
        # wildcard queries are denied too (they would reach servo/goal)
        assert list(sess.get(f"{K.ns}/**", payload=encode(requests[K.servo_goal]), timeout=2.0)) == []
        # reading is allowed: status and a stream
        status = [r for r in sess.get(K.servo_status, payload=encode(StatusRequest()), timeout=3) if r.ok]
        assert len(status) == 1
        seen = threading.Event()
        sub = sess.declare_subscriber(K.state, lambda _s: seen.set())
        assert seen.wait(5), "the observer receives no state stream"
        sub.undeclare()
    time.sleep(0.5)
    assert far(witness.position(), p0) < 0.01, f"{role}: the robot moved"
    st = ActionClient(witness.node.session, K).status()
    assert not st.active, f"{role}: a goal is running"


def test_operator_goal_succeeds_from_the_ground(split: Split, witness: Witness) -> None:
    user, pw = split.creds("operator")
    with zenoh.open(session_config(split.ground.endpoint, user, pw)) as sess:
        assert ActionClient(sess, K).wait_for_server(10)
        reset = [r for r in sess.get(K.sim_reset, payload=encode(ResetRequest(x=-0.3, y=0.2, z=1.6)),
                                     timeout=5) if r.ok]
        assert len(reset) == 1, "the operator may reset the sim"
        events = list(ActionClient(sess, K).send(Goal(tag_id=0, pose=Pose(position=Vector3(z=1.0)),
                                                      timeout_s=30.0), server_timeout=10))
    assert events[-1].kind == "result", events[-1]
    assert events[-1].result.status == "SUCCEEDED", events[-1].result
    p = witness.position()
    assert abs(p.x) < 0.05 and abs(p.y) < 0.05, p


@pytest.mark.parametrize("case", ["another CA", "a name the certificate lacks"])
def test_link_certificate_is_verified(split: Split, tmp_path: Path, case: str) -> None:
    """The ground only talks to the onboard router its CA signed, under the name it dials."""
    user, pw = split.creds("ground")
    if case == "another CA":
        other = make_secrets(tmp_path / "other", ("127.0.0.1",))
        endpoint, ca = split.link, other / "ground" / "ca.pem"
    else:  # the certificate names 127.0.0.1 only
        endpoint, ca = split.link.replace("127.0.0.1", "localhost"), split.gr.ca
    with pytest.raises(zenoh.ZError):
        zenoh.open(session_config(endpoint, user, pw, ca))


def test_cli_says_the_router_refused_it(split: Split) -> None:
    """`ibvs` without credentials against a router that wants them: one line saying so, exit 7."""
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_CONFIG"}
    r = subprocess.run([sys.executable, "-m", "services.task_cli.cli", "task", "status", "--endpoint",
                        split.ground.endpoint], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 7, r.stderr
    assert "refused this session" in r.stderr and "--zenoh-config" in r.stderr, r.stderr
    ok = subprocess.run([sys.executable, "-m", "services.task_cli.cli", "task", "status", "--endpoint",
                         split.ground.endpoint, "--zenoh-config", str(split.gr.client_file("observer"))],
                        capture_output=True, text=True, timeout=60, env=env)
    assert ok.returncode == 0, ok.stderr



def test_cli_says_an_observer_goal_was_denied(split: Split, witness: Witness) -> None:
    """An observer's `ibvs task send` is dropped by the access list: the CLI says that, not
    "server lost", exits 7, and the robot does not move."""
    p0 = witness.position()
    r = subprocess.run([sys.executable, "-m", "services.task_cli.cli", "task", "send", "--tag", "0",
                        "--depth", "1.5", "--endpoint", split.ground.endpoint,
                        "--zenoh-config", str(split.gr.client_file("observer"))],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 7, (r.returncode, r.stderr)
    assert "access list" in r.stderr and "server lost" not in r.stderr, r.stderr
    assert far(witness.position(), p0) < 0.01, "the robot moved"

@pytest.mark.parametrize("args, needle", [
    (["up", "--role", "onboard"], "--secrets"),
    (["up", "--role", "ground", "--secrets", "{tmp}", "--join", "tcp/127.0.0.1:1"], "--join"),
    (["router", "--role", "ground", "--secrets", "{tmp}", "--link", "tls/127.0.0.1:1"], "ibvs certs"),
    (["router", "--role", "onboard", "--secrets", "{onboard}", "--link", "tcp/127.0.0.1:1"], "TLS"),
])
def test_role_usage_errors_are_one_line(split: Split, tmp_path: Path, args: list[str], needle: str) -> None:
    args = [a.format(tmp=tmp_path, onboard=split.root / "onboard") for a in args]
    r = subprocess.run([sys.executable, "-m", "services.task_cli.cli", *args], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert needle in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
