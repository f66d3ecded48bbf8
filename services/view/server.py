"""The web side of ``ibvs view``: aiohttp serves the page and one WebSocket per tab.

Why aiohttp: asyncio HTTP, WebSocket and static files in one well-kept dependency; a sender
task per page that awaits the socket's drain gives "only the newest frame to a slow page" for
free (the page gets whatever is newest when its socket has room again, never a queue).

The :class:`Hub` lives on the event loop: the bus bridge hands it slots, events and frames
through ``call_soon_threadsafe``; each :class:`PageClient` has its own sender task. See
:mod:`services.view.page` for the page protocol.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import signal
from collections import deque
from collections.abc import Callable
from pathlib import Path

from aiohttp import WSCloseCode, WSMsgType, web

from services.common.bus import BusSettings
from services.view.bridge import Bridge
from services.view.form import FormError

log = logging.getLogger("ibvs.view")

STATIC = Path(__file__).with_name("static")
HISTORY_POINTS = 3000  # feedback points of the current goal kept for a page opened mid-flight
EVENTS_PER_PAGE = 1000  # a slow page loses the oldest chart points beyond this, never blocks us
# Frames a page may have unacknowledged. The socket's own buffers (megabytes on loopback) would
# otherwise hold seconds of old frames for a page that draws slowly: with the page acking each
# frame it drew, it gets the newest frame whenever it is ready, never a backlog.
FRAMES_IN_FLIGHT = 2


class PageClient:
    def __init__(self, ws: web.WebSocketResponse) -> None:
        self.ws = ws
        self.wake = asyncio.Event()
        self.events: deque[dict] = deque(maxlen=EVENTS_PER_PAGE)
        self.seen: dict[str, int] = {}
        self.frame_seen = -1
        self.frames_sent = 0
        self.in_flight = 0  # frames sent and not yet acknowledged by the page


class Hub:
    """Newest slots and frame, the current goal's chart history, the connected pages."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.clients: set[PageClient] = set()
        self.slots: dict[str, tuple[int, dict]] = {}
        self.latest_frame: tuple[int, bytes] | None = None
        self.history: list[dict] = []
        self.history_goal: str | None = None
        self.frames_sent = 0
        self.pages_total = 0
        self._version = 0
        self.on_watch: Callable[[bool], None] = lambda _on: None

    # -- Sink (any thread) ------------------------------------------------------------------------
    def _later(self, fn: Callable, *args: object) -> None:
        with contextlib.suppress(RuntimeError):  # the loop is closing
            self.loop.call_soon_threadsafe(fn, *args)

    def slot(self, name: str, value: dict) -> None:
        self._later(self._set_slot, name, value)

    def event(self, ev: dict) -> None:
        self._later(self._add_event, ev)

    def frame(self, packet: bytes) -> None:
        self._later(self._set_frame, packet)

    # -- loop thread ------------------------------------------------------------------------------
    def _next(self) -> int:
        self._version += 1
        return self._version

    def _wake_all(self) -> None:
        for c in self.clients:
            c.wake.set()

    def _set_slot(self, name: str, value: dict) -> None:
        self.slots[name] = (self._next(), value)
        self._wake_all()

    def _add_event(self, ev: dict) -> None:
        if ev.get("kind") == "fb":
            if ev["goal_id"] != self.history_goal:
                self.history_goal, self.history = ev["goal_id"], []
            self.history.append(ev)
            if len(self.history) > HISTORY_POINTS:
                del self.history[: len(self.history) - HISTORY_POINTS]
        for c in self.clients:
            c.events.append(ev)
        self._wake_all()

    def _set_frame(self, packet: bytes) -> None:
        self.latest_frame = (self._next(), packet)
        self._wake_all()

    def add(self, c: PageClient) -> None:
        if self.history:
            c.events.append({"kind": "history", "goal_id": self.history_goal, "points": list(self.history)})
        self.clients.add(c)
        self.pages_total += 1
        c.wake.set()
        if len(self.clients) == 1:
            self.on_watch(True)

    def remove(self, c: PageClient) -> None:
        self.clients.discard(c)
        if not self.clients:
            self.on_watch(False)
            self.latest_frame = None  # a page that comes later must not see an old picture as live
            self.slots.pop("tags", None)

    def reply(self, c: PageClient, req: object, ok: bool, message: str) -> None:
        c.events.append({"kind": "reply", "req": req, "ok": ok, "message": message})
        c.wake.set()

    async def sender(self, c: PageClient) -> None:
        """Whatever is new for this page, as fast as its socket drains: only the newest slots
        and frame, the events queued meanwhile (bounded). A failure other than the socket's own
        closes the socket (the page shows it and reconnects) rather than leaving a connected page
        that never hears again."""
        try:
            await self._send_loop(c)
        except ConnectionError:  # the page went away mid-send: its handler removes it
            return
        except Exception:
            log.exception("sending to a page failed: closing its socket (the page reconnects)")
            with contextlib.suppress(Exception):
                await c.ws.close(code=WSCloseCode.INTERNAL_ERROR, message=b"view server error")

    async def _send_loop(self, c: PageClient) -> None:
        while not c.ws.closed:
            await c.wake.wait()
            c.wake.clear()
            slots = {}
            for name, (ver, value) in self.slots.items():
                if c.seen.get(name) != ver:
                    c.seen[name] = ver
                    slots[name] = value
            events = list(c.events)
            c.events.clear()
            if slots or events:
                await c.ws.send_str(json.dumps({"type": "update", "slots": slots, "events": events}))
            f = self.latest_frame
            if f is not None and f[0] != c.frame_seen and c.in_flight < FRAMES_IN_FLIGHT:
                c.frame_seen = f[0]
                c.in_flight += 1
                await c.ws.send_bytes(f[1])
                c.frames_sent += 1
                self.frames_sent += 1


def make_app(settings: BusSettings, *, max_fps: float = 30.0, jpeg_quality: int = 80) -> web.Application:
    app = web.Application()

    async def on_startup(app: web.Application) -> None:
        hub = Hub(asyncio.get_running_loop())
        bridge = Bridge(settings, hub, max_fps=max_fps, jpeg_quality=jpeg_quality)
        hub.on_watch = bridge.watch
        app["hub"], app["bridge"] = hub, bridge
        bridge.start()

    async def on_shutdown(app: web.Application) -> None:
        for c in list(app["hub"].clients):
            await c.ws.close(code=1001, message=b"server stopping")

    async def on_cleanup(app: web.Application) -> None:
        await asyncio.get_running_loop().run_in_executor(None, app["bridge"].close)

    app.on_startup.append(on_startup)
    app.on_shutdown.append(on_shutdown)
    app.on_cleanup.append(on_cleanup)

    async def index(_request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def stats(request: web.Request) -> web.Response:
        hub: Hub = request.app["hub"]
        return web.json_response({"pages": len(hub.clients), "pages_total": hub.pages_total,
                                  "frames_sent": hub.frames_sent,
                                  "frames_sent_per_page": [c.frames_sent for c in hub.clients],
                                  **request.app["bridge"].stats_dict()})

    async def ws_handler(request: web.Request) -> web.WebSocketResponse:
        hub: Hub = request.app["hub"]
        bridge: Bridge = request.app["bridge"]
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=1 << 16)
        await ws.prepare(request)
        c = PageClient(ws)
        hub.add(c)
        task = asyncio.create_task(hub.sender(c))
        loop = asyncio.get_running_loop()
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    data = json.loads(msg.data)
                    if not isinstance(data, dict):
                        raise ValueError("not an object")
                except ValueError:
                    hub.reply(c, None, False, "bad request: not a JSON object")
                    continue
                kind, req = data.get("type"), data.get("req")
                if kind == "ack":  # the page drew a frame: it may have the next
                    c.in_flight = max(0, c.in_flight - 1)
                    c.wake.set()
                    continue
                action = {"goal": lambda d=data: bridge.send_goal(d), "cancel": bridge.cancel,
                          "reset": lambda d=data: bridge.reset(d)}.get(kind)  # type: ignore[arg-type]
                if action is None:
                    hub.reply(c, req, False, f"unknown request {kind!r}")
                    continue
                try:
                    text = await loop.run_in_executor(None, action)
                except FormError as exc:
                    hub.reply(c, req, False, str(exc))
                except Exception as exc:
                    log.exception("%s request failed", kind)
                    hub.reply(c, req, False, f"{kind} failed: {exc}")
                else:
                    hub.reply(c, req, True, text)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, ConnectionError):
                await task
            hub.remove(c)
        return ws

    app.router.add_get("/", index)
    app.router.add_get("/ws", ws_handler)
    app.router.add_get("/api/stats", stats)
    app.router.add_static("/static/", STATIC, show_index=False)
    return app


async def serve(settings: BusSettings, host: str, port: int, *, max_fps: float = 30.0,
                jpeg_quality: int = 80, on_ready: Callable[[str], None] | None = None) -> None:
    """Serve until SIGINT/SIGTERM; ``on_ready(url)`` once listening (port 0: a free port)."""
    app = make_app(settings, max_fps=max_fps, jpeg_quality=jpeg_quality)
    runner = web.AppRunner(app, handle_signals=False, access_log=None)
    await runner.setup()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        bound = runner.addresses[0]
        h = f"[{bound[0]}]" if ":" in bound[0] else bound[0]
        url = f"http://{h}:{bound[1]}/"
        log.info("serving %s (bus %s, robot %s)", url, settings.endpoint, settings.robot)
        if on_ready is not None:
            on_ready(url)
        await stop.wait()
    finally:
        await runner.cleanup()
