"""The view's side of the bus: one client session, subscribed only while a page watches.

- A supervisor thread opens the session (waiting for the router as long as it takes: the web
  server is up meanwhile and the page says "no stack"), then declares the subscribers when the
  first page connects and undeclares them when the last one leaves: nobody watching = no
  subscription, no decoding, no encoding (no load on the services or the router from us).
- While watched: ``camera/image`` latest-only into an encoder thread (JPEG, at most ``max_fps``
  per wall second: the newest frame, never a queue), ``tags``, ``state`` (throttled),
  ``servo/feedback`` and ``servo/result``; every 0.5 s the stack's liveliness tokens and the
  router link are polled for the "no stack" line.
- Goals, cancels, resets and the parameter read go through the operator facade
  (:class:`~services.common.operator.Operator`), as ``ibvs task``/``reset``/``params``.

Everything reaches the web side through a :class:`Sink` (thread-safe, never blocks).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from schemas import (
    Feedback,
    Image,
    Result,
    ServoStatus,
    State,
    TagDetections,
    parts_alive,
)
from services.common.bus import BusError, BusSettings, CallError, Node, TypedSubscriber
from services.common.operator import Operator
from services.common.protocol import GoalEvent, ServerUnavailable
from services.view import page
from services.view.form import FormError, depth_range, goal_from_form, reset_from_form

log = logging.getLogger("ibvs.view")

ENCODER_NICE = 10  # niceness of the JPEG encoder thread


class Sink(Protocol):
    """Where the bridge puts what the pages see; every method is thread-safe and returns at once."""

    def slot(self, name: str, value: dict) -> None: ...
    def event(self, ev: dict) -> None: ...
    def frame(self, packet: bytes) -> None: ...


@dataclass
class BridgeStats:
    frames_received: int = 0  # camera frames decoded (only while watched)
    frames_encoded: int = 0
    encode_s: float = 0.0  # wall seconds spent in JPEG encoding
    jpeg_bytes: int = 0
    goals_sent: int = 0
    watch_starts: int = 0
    subscribed: bool = False


@dataclass
class _Watch:
    """The subscriptions and threads that exist only while a page is connected."""

    subs: list[TypedSubscriber] = field(default_factory=list)
    image: TypedSubscriber[Image] | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    encoder: threading.Thread | None = None


class Bridge:
    def __init__(self, settings: BusSettings, sink: Sink, *, max_fps: float = 30.0,
                 jpeg_quality: int = 80, state_hz: float = 10.0) -> None:
        self.settings = settings
        self.keys = settings.keys
        self.sink = sink
        self.max_fps = max_fps
        self.jpeg_quality = jpeg_quality
        self.state_period = 1.0 / state_hz
        self.stats = BridgeStats()
        self.node: Node | None = None
        self._stop = threading.Event()
        self._cv = threading.Condition()
        self._want = False
        self._watch: _Watch | None = None
        self._thread = threading.Thread(target=self._run, name="view-bus", daemon=True)
        self._lock = threading.Lock()
        self._goal_tags: dict[str, int] = {}  # goal_id -> tag id, for "tag N" in the status line
        self._finished: deque[str] = deque(maxlen=64)  # goal ids with a result: late feedback ignored
        self._need_status = False
        self._last_state_wall = 0.0
        self._vehicle_seen = False  # robot/info is asked again when the vehicle comes or goes
        self._robot_info = None
        self._stack: dict | None = None

    # -- lifecycle --------------------------------------------------------------------------------
    def start(self) -> None:
        self.sink.slot("stack", self._stack_slot(False, set()))
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        with self._cv:
            self._cv.notify_all()
        if self.node is not None:
            self.node.stop_event.set()
        self._thread.join(10)

    def watch(self, on: bool) -> None:
        """A page connected (the first) or left (the last)."""
        with self._cv:
            self._want = on
            self._cv.notify_all()

    @property
    def session(self):  # noqa: ANN201 - zenoh.Session | None
        return self.node.session if self.node is not None else None

    def _run(self) -> None:
        node = Node("view", self.settings, liveliness=False, handle_signals=False, wait_s=None)
        self.node = node
        try:
            node.__enter__()
        except BusError as exc:  # stopped while waiting for the router
            log.info("bus: %s", exc)
            return
        log.info("joined the bus at %s (robot %s)", self.settings.endpoint, self.settings.robot)
        next_poll = 0.0
        try:
            while not self._stop.is_set():
                with self._cv:
                    self._cv.wait_for(lambda: self._stop.is_set() or self._want != (self._watch is not None),
                                      timeout=max(0.0, next_poll - time.monotonic()))
                if self._stop.is_set():
                    break
                if self._want and self._watch is None:
                    self._declare()
                    next_poll = 0.0
                elif not self._want and self._watch is not None:
                    self._undeclare()
                if self._watch is not None and time.monotonic() >= next_poll:
                    next_poll = time.monotonic() + 0.5
                    self._poll()
                elif self._watch is None:
                    next_poll = time.monotonic() + 3600
        except Exception:
            log.exception("view bus thread failed")
        finally:
            if self._watch is not None:
                self._undeclare()
            node.close()

    # -- subscriptions while watched --------------------------------------------------------------
    def _declare(self) -> None:
        s = self.session
        assert s is not None
        k = self.keys
        w = _Watch()
        w.image = TypedSubscriber(s, k.camera_image, Image, latest_only=True, logger=log)
        w.subs = [w.image,
                  TypedSubscriber(s, k.tags, TagDetections, on_message=self._on_tags, logger=log),
                  TypedSubscriber(s, k.state, State, on_message=self._on_state, logger=log),
                  TypedSubscriber(s, k.servo_feedback, Feedback, on_message=self._on_feedback, logger=log),
                  TypedSubscriber(s, k.servo_result, Result, on_message=self._on_result, logger=log)]
        w.encoder = threading.Thread(target=self._encode_loop, args=(w,), name="view-jpeg", daemon=True)
        w.encoder.start()
        self._watch = w
        self.stats.subscribed = True
        self.stats.watch_starts += 1
        log.info("a page is watching: subscribed to %s", k.ns)
        self._seed_status()

    def _undeclare(self) -> None:
        w, self._watch = self._watch, None
        if w is None:
            return
        w.stop.set()
        if w.image is not None:
            w.image.wake()
        for sub in w.subs:
            sub.undeclare()
        if w.encoder is not None:
            w.encoder.join(5)
        self.stats.subscribed = False
        log.info("no page is watching: unsubscribed")

    def _encode_loop(self, w: _Watch) -> None:
        assert w.image is not None
        # JPEG encoding is the view's one real cost (ms per frame): on a shared box it yields to
        # the control loop's processes (Linux nice is per thread)
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), ENCODER_NICE)
        except (OSError, AttributeError):
            pass
        period = 1.0 / self.max_fps if self.max_fps > 0 else 0.0
        params = [cv2.IMWRITE_JPEG_QUALITY, int(self.jpeg_quality)]
        while not w.stop.is_set():
            img = w.image.recv(timeout=0.5)
            if img is None:
                continue
            t0 = time.monotonic()
            self.stats.frames_received = w.image.received
            pixels = np.frombuffer(img.data, dtype=np.uint8).reshape(img.height, img.width)
            ok, buf = cv2.imencode(".jpg", pixels, params)
            if not ok:
                continue
            jpeg = buf.tobytes()
            self.stats.frames_encoded += 1
            self.stats.jpeg_bytes += len(jpeg)
            dt = time.monotonic() - t0
            self.stats.encode_s += dt
            self.sink.frame(page.frame_packet(img.header.seq, img.header.stamp, img.width, img.height, jpeg))
            if period > dt:
                w.stop.wait(period - dt)  # newer frames overwrite the slot meanwhile

    # zenoh's threads: convert and hand over, nothing else
    def _on_tags(self, msg: TagDetections) -> None:
        self.sink.slot("tags", page.tags_slot(msg))

    def _on_state(self, msg: State) -> None:
        now = time.monotonic()
        if now - self._last_state_wall >= self.state_period:
            self._last_state_wall = now
            self.sink.slot("state", page.state_slot(msg))

    def _on_feedback(self, fb: Feedback) -> None:
        with self._lock:
            if fb.goal_id in self._finished:
                return
            tag = self._goal_tags.get(fb.goal_id)
            if tag is None:
                self._need_status = True  # a goal someone else sent: ask its tag
        self.sink.event(page.feedback_point(fb))
        self.sink.slot("servo", page.running_slot(fb, tag))

    def _on_result(self, res: Result) -> None:
        with self._lock:
            self._finished.append(res.goal_id)
        self.sink.slot("servo", page.result_slot(res))

    # -- polling (supervisor thread) --------------------------------------------------------------
    def _stack_slot(self, router: bool, alive: set[str]) -> dict:
        parts = parts_alive(alive)  # by role: the sim's alive/robot is both camera and vehicle
        missing = [p for p, up in parts.items() if not up]
        # a robot without a vehicle (a camera on a desk, a replay) still shows and servos open loop
        return {"router": router, "services": parts, "missing": missing,
                "up": router and not [p for p in missing if p != "vehicle"],
                "endpoint": self.settings.endpoint, "robot": self.settings.robot}

    def _capabilities(self, slot: dict) -> tuple[bool, bool, str]:
        """(has ground truth, can be reset, driver kind) from robot/info, asked again only when the
        vehicle comes or goes; a robot without a vehicle has neither (a camera alone, a replay)."""
        vehicle = bool(slot["services"].get("vehicle"))
        if vehicle != self._vehicle_seen or (vehicle and self._robot_info is None):
            from services.robot.capabilities import query_robot_info

            self._vehicle_seen = vehicle
            self._robot_info = query_robot_info(self.session, self.keys, timeout=0.5) if vehicle else None
        info = self._robot_info
        if info is None:
            return False, False, ""
        return "state" in info.provides, "reset" in info.provides, info.kind

    def _poll(self) -> None:
        s = self.session
        assert s is not None
        try:
            router = bool(list(s.info.routers_zid()))
        except Exception:
            router = False
        alive: set[str] = set()
        if router:
            prefix = self.keys.alive("")
            try:
                for r in s.liveliness().get(self.keys.alive("*"), timeout=0.4):
                    if r.ok is not None:
                        alive.add(str(r.ok.key_expr)[len(prefix):])
            except Exception:
                log.debug("liveliness poll failed", exc_info=True)
        slot = self._stack_slot(router, alive)
        slot["ground_truth"], slot["resettable"], slot["kind"] = self._capabilities(slot)
        if slot != self._stack:
            was_up = bool(self._stack and self._stack["up"])
            self._stack = slot
            self.sink.slot("stack", slot)
            if slot["up"] and not was_up:
                log.info("stack up: %s", ", ".join(sorted(alive)))
                self._need_status = True
            elif was_up:
                log.info("stack incomplete: missing %s%s", ", ".join(slot["missing"]) or "-",
                         "" if router else " (no router)")
        if self._need_status and slot["services"]["controller"]:
            self._seed_status()

    def _seed_status(self) -> None:
        """The servo's current goal and last result (a page opened mid-flight sees them)."""
        self._need_status = False
        s = self.session
        if s is None:
            return
        try:
            st: ServoStatus = Operator(s, self.keys).status(timeout=1.0)
        except CallError:
            return
        with self._lock:
            if st.active and st.goal_id and st.goal is not None:
                self._goal_tags[st.goal_id] = st.goal.tag_id
        if st.active and st.last_feedback is not None:
            self.sink.slot("servo", page.running_slot(st.last_feedback, st.goal.tag_id if st.goal else None))
        elif st.active:
            self.sink.slot("servo", {"state": "running", "goal_id": st.goal_id, "phase": st.phase,
                                     "tag_id": st.goal.tag_id if st.goal else None, "names": [], "e": []})
        elif st.last_result is not None:
            self.sink.slot("servo", page.result_slot(st.last_result))
        else:
            self.sink.slot("servo", {"state": "idle"})

    # -- the page's requests (run on worker threads: they block on the bus) -----------------------
    def _operator_or_error(self) -> Operator:
        s = self.session
        try:
            linked = s is not None and bool(list(s.info.routers_zid()))
        except Exception:
            linked = False
        if not linked:
            raise FormError(f"no stack: no zenoh router at {self.settings.endpoint}")
        return Operator(s, self.keys)

    def send_goal(self, form: Mapping[str, object]) -> str:
        """Check the form, send the goal; returns at acceptance-pending with a message. The goal
        is then followed by a thread; its end reaches the pages through the sink."""
        op = self._operator_or_error()
        rng = None
        try:
            rng = depth_range(op.params(timeout=2.0).params)
        except CallError as exc:
            if exc.no_server:
                raise FormError("no controller: servo/params did not answer") from None
            log.warning("servo/params: %s; sending without the depth check", exc)
        goal = goal_from_form(form, rng)
        if not op.wait_for_server(1.0):
            raise FormError("no controller: its liveliness token is absent")
        self.stats.goals_sent += 1
        threading.Thread(target=self._follow, args=(op, goal), name="view-goal", daemon=True).start()
        return f"goal sent: tag {goal.tag_id} at depth {goal.pose.position.z:g} m"

    def _follow(self, op: Operator, goal) -> None:  # noqa: ANN001 - schemas.Goal
        ev: GoalEvent | None = None
        try:
            for ev in op.send(goal, server_timeout=3.0):
                if ev.kind == "accepted" and ev.accepted is not None:
                    with self._lock:
                        self._goal_tags[ev.accepted.goal_id] = goal.tag_id
                    self.sink.event({"kind": "notice", "text": f"goal {ev.accepted.goal_id} accepted "
                                                               f"(tag {goal.tag_id})"})
        except ServerUnavailable as exc:
            self.sink.slot("servo", page.ended_slot("LOST", str(exc)))
            return
        except Exception as exc:
            log.exception("goal stream failed")
            self.sink.slot("servo", page.ended_slot("LOST", f"goal stream failed: {exc}"))
            return
        if ev is None:
            return
        if ev.kind == "rejected":
            self.sink.slot("servo", page.ended_slot("REJECTED", ev.text))
        elif ev.kind in ("lost", "timeout"):
            self.sink.slot("servo", page.ended_slot(ev.kind.upper(), ev.text))
        elif ev.result is not None:
            with self._lock:
                self._finished.append(ev.result.goal_id)
            self.sink.slot("servo", page.result_slot(ev.result))

    def cancel(self) -> str:
        op = self._operator_or_error()
        try:
            resp = op.cancel(timeout=3.0)
        except CallError as exc:
            raise FormError(f"cancel: {exc}") from None
        if not resp.ok:
            raise FormError(f"nothing canceled: {resp.message}")
        return f"canceled goal {resp.goal_id}"

    def reset(self, form: Mapping[str, object]) -> str:
        if self._stack and not self._stack.get("resettable", True):
            from services.robot.capabilities import capability_gap

            raise FormError(capability_gap(self._robot_info, "reset") or "this robot cannot be reset")
        req = reset_from_form(form)
        op = self._operator_or_error()
        try:
            resp = op.reset(req, timeout=12.0)
        except CallError as exc:
            raise FormError(f"reset: {exc}") from None
        if not resp.ok:
            raise FormError(f"reset refused: {resp.message}")
        return f"reset: episode {resp.episode} at t = {resp.stamp:.2f} s"

    def stats_dict(self) -> dict:
        st = self.stats
        return {"frames_received": st.frames_received, "frames_encoded": st.frames_encoded,
                "encode_ms_mean": 1e3 * st.encode_s / st.frames_encoded if st.frames_encoded else None,
                "jpeg_bytes_mean": st.jpeg_bytes / st.frames_encoded if st.frames_encoded else None,
                "goals_sent": st.goals_sent, "subscribed": st.subscribed, "watch_starts": st.watch_starts,
                "stack": self._stack}
