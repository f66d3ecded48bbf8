"""The view server's life around the stack: nothing subscribed while nobody watches, "no stack"
while the services or the router are gone, and back to live when they return."""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import socket
import subprocess
import threading
import time
import uuid
from pathlib import Path

import pytest
from ibvs_testing import REPO, ibvs_cmd, stop_proc

from services.common.bus import BusSettings, open_session
from services.task_cli.stack import Stack, StackConfig


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def router_on(endpoint: str, log: Path) -> subprocess.Popen:
    with log.open("a") as f:
        proc = subprocess.Popen(ibvs_cmd("router", "--endpoint", endpoint), stdout=f,
                                stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
    deadline = time.monotonic() + 20
    while "listening on" not in log.read_text():
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)
    return proc


def wait_for(pred, timeout: float, what: str) -> None:  # noqa: ANN001
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def test_no_load_without_a_page_no_stack_and_recovery(browser, start_view, tmp_path: Path) -> None:  # noqa: ANN001
    from playwright.sync_api import expect

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    robot = f"v{uuid.uuid4().hex[:8]}"
    router = router_on(endpoint, tmp_path / "router.log")
    stack: Stack | None = None
    try:
        view = start_view(endpoint, robot)
        settings = BusSettings(robot=robot, endpoint=endpoint)
        with open_session(settings, wait_s=10) as s:
            # who would receive a camera frame published now: nobody while no page is open
            pub = s.declare_publisher(settings.keys.camera_image)
            time.sleep(1.5)  # the view has joined the bus by now
            assert not pub.matching_status.matching
            assert view.stats()["subscribed"] is False
            page = browser.new_page()
            page.goto(view.url)
            status = page.get_by_test_id("status")
            expect(status).to_contain_text("no stack: not running: camera, vehicle, detector, controller")
            wait_for(lambda: pub.matching_status.matching, 10, "the view's camera subscription")
            page.close()
            wait_for(lambda: not pub.matching_status.matching, 10, "the view to unsubscribe")
            assert view.stats()["subscribed"] is False
            pub.undeclare()

        page = browser.new_page()
        page.goto(view.url)
        status = page.get_by_test_id("status")
        expect(status).to_contain_text("no stack")
        cfg = StackConfig(endpoint=endpoint, start_router=False, mode="lockstep", robot=robot,
                          log_level="WARNING", log_dir=tmp_path / "stack")
        for _ in range(2):  # the stack comes, goes and comes back
            stack = Stack(cfg).__enter__()
            expect(page.get_by_test_id("stack")).to_have_text("stack up", timeout=30_000)
            expect(status).to_contain_text("idle")
            n = page.evaluate("window.ibvsView.frames")
            page.wait_for_function(f"window.ibvsView.frames > {n} + 3", timeout=30_000)
            stack.close()
            stack = None
            expect(status).to_contain_text("no stack: not running", timeout=15_000)
            expect(page.get_by_test_id("stack")).to_have_text("no stack")

        # the router itself goes away and returns on the same endpoint
        stack = Stack(cfg).__enter__()
        expect(page.get_by_test_id("stack")).to_have_text("stack up", timeout=30_000)
        stop_proc(router)
        expect(status).to_contain_text(f"no stack: no zenoh router at {endpoint}", timeout=15_000)
        router = router_on(endpoint, tmp_path / "router.log")
        expect(page.get_by_test_id("stack")).to_have_text("stack up", timeout=30_000)
        n = page.evaluate("window.ibvsView.frames")
        page.wait_for_function(f"window.ibvsView.frames > {n} + 3", timeout=30_000)
        assert view.proc.poll() is None
        page.close()
    finally:
        if stack is not None:
            stack.close()
        stop_proc(router)


def test_bad_websocket_requests_get_a_reply(start_view, router: str) -> None:  # noqa: ANN001
    import aiohttp

    view = start_view(router, f"v{uuid.uuid4().hex[:8]}")

    async def talk() -> list[dict]:
        replies = []
        async with aiohttp.ClientSession() as http, http.ws_connect(view.url + "ws") as ws:
            # the view joins the bus in the background: wait until it says it reaches the router
            deadline = time.monotonic() + 30
            while True:
                assert time.monotonic() < deadline, "the view never reached the router"
                msg = await ws.receive(timeout=30)
                if msg.type == aiohttp.WSMsgType.TEXT and \
                        json.loads(msg.data).get("slots", {}).get("stack", {}).get("router"):
                    break
            for raw in ("not json", json.dumps([1, 2]), json.dumps({"type": "fly", "req": 7}),
                        json.dumps({"type": "goal", "req": 8, "tag_id": 0, "depth": "1", "x": "0", "y": "0",
                                    "yaw": "0"})):
                await ws.send_str(raw)
            deadline = time.monotonic() + 10
            while len(replies) < 4 and time.monotonic() < deadline:
                msg = await ws.receive(timeout=10)
                if msg.type != aiohttp.WSMsgType.TEXT:
                    continue
                replies += [e for e in json.loads(msg.data).get("events", []) if e["kind"] == "reply"]
        return replies

    # a thread of its own: Playwright's sync API keeps an event loop on this one
    with concurrent.futures.ThreadPoolExecutor(1) as ex:
        replies = ex.submit(asyncio.run, talk()).result(timeout=60)
    texts = [r["message"] for r in replies]
    assert texts[:2] == ["bad request: not a JSON object"] * 2
    assert texts[2] == "unknown request 'fly'"
    assert replies[3]["req"] == 8 and not replies[3]["ok"] and texts[3].startswith("no controller")
    assert view.proc.poll() is None


def test_warns_when_not_on_loopback() -> None:
    from services.view.cli import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("127.0.0.2") and is_loopback("localhost")
    assert is_loopback("::1") and is_loopback("[::1]")
    assert not is_loopback("0.0.0.0") and not is_loopback("example.org")


@pytest.mark.parametrize("port", ["-1", "x"])
def test_bad_port_is_a_usage_error(port: str) -> None:
    r = subprocess.run(ibvs_cmd("view", "--port", port), capture_output=True, text=True, cwd=REPO, timeout=30)
    assert r.returncode == 2 and "--port" in r.stderr


def test_a_slow_page_gets_the_newest_frame_never_a_backlog(start_view, node) -> None:  # noqa: ANN001
    """Frames published at 50 Hz; a page that does not acknowledge gets 2 frames and no more; once
    it acknowledges, the next frame is the newest one, not the next in line."""
    import aiohttp
    import numpy as np

    from schemas import Header, Image
    from services.view.page import parse_frame_packet

    view = start_view(node.settings.endpoint, node.settings.robot)
    pub = node.publisher(node.keys.camera_image, Image, reliable=False)
    stop, seq = threading.Event(), [0]
    pixels = (np.arange(640 * 480) % 251).astype(np.uint8).tobytes()

    def publish() -> None:
        while not stop.wait(0.02):
            seq[0] += 1
            pub.put(Image(header=Header(stamp=seq[0] / 50, seq=seq[0]), width=640, height=480, data=pixels))

    async def slow_page() -> tuple[list[int], int, int, int]:
        got: list[int] = []
        async with aiohttp.ClientSession() as http, http.ws_connect(view.url + "ws") as ws:
            async def next_frame() -> int:
                while True:
                    msg = await ws.receive(timeout=10)
                    if msg.type == aiohttp.WSMsgType.BINARY:
                        return parse_frame_packet(msg.data)[0]["seq"]

            got.append(await next_frame())
            await asyncio.sleep(1.5)  # busy page: no ack
            sent = view.stats()["frames_sent"]
            got.append(await next_frame())
            await ws.send_str('{"type": "ack"}')
            newest_before = seq[0]
            got.append(await next_frame())
            return got, sent, newest_before, seq[0]

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    try:
        with concurrent.futures.ThreadPoolExecutor(1) as ex:
            got, sent, newest_before, newest_after = ex.submit(asyncio.run, slow_page()).result(timeout=60)
    finally:
        stop.set()
        t.join(5)
    assert sent == 2  # while ~75 frames were published
    # after the ack: a frame of the last moments, not the one after got[1] (a queue would send
    # got[1] + 1; 1.5 s at 50 Hz were skipped)
    assert got[1] + 30 <= got[2] <= newest_after, (got, newest_before, newest_after)
