"""Camera frames through zenoh's shared memory (services/common/shm.py) against a real router with
shared memory on: the same bytes as the plain path, a subscriber without shared memory served by
TCP, and no frame lost by a receiver descheduled for 300 ms around each one (the drop pitfall)."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest
from ibvs_testing import start_router, stop_proc

from schemas import Diagnostics, DiagnosticsRequest, Header, Image, TagDetections, Twist, encode
from schemas.codec import encode_parts
from services.common.bus import ENV_SHM, BusSettings, Node


def frame(seq: int, width: int = 640, height: int = 480) -> Image:
    rng = np.random.default_rng(seq)
    return Image(header=Header(stamp=seq / 30.0, seq=seq, frame_id="camera_optical"), width=width,
                 height=height, data=rng.integers(0, 256, width * height, dtype=np.uint8).tobytes())


def test_encode_parts_concatenate_to_the_encoding_and_keep_the_pixels_uncopied() -> None:
    for w, h in ((10, 10), (40, 30), (300, 300), (640, 480)):
        img = frame(w, w, h)
        parts = encode_parts(img)
        assert b"".join(parts) == encode(img), (w, h)
        if w * h >= 1024:
            assert len(parts) == 2 and parts[1] is img.data
    t = Twist(header=Header(stamp=1.0, seq=2))
    assert b"".join(encode_parts(t)) == encode(t)


@pytest.fixture(scope="module")
def router() -> Iterator[str]:
    """The suite's router, with shared memory on (IBVS_SHM=1 in its environment)."""
    old = os.environ.get(ENV_SHM)
    os.environ[ENV_SHM] = "1"
    try:
        proc, endpoint = start_router()
    finally:
        if old is None:
            os.environ.pop(ENV_SHM)
        else:
            os.environ[ENV_SHM] = old
    try:
        yield endpoint
    finally:
        stop_proc(proc)


def open_node(settings: BusSettings, name: str, shm: bool) -> Node:
    return Node(name, dataclasses.replace(settings, shm=shm), liveliness=False, handle_signals=False,
                wait_s=10)


def test_frames_by_shared_memory_arrive_identical_and_a_plain_subscriber_gets_them_by_tcp(settings) -> None:
    with open_node(settings, "pub", True) as pn, open_node(settings, "shm", True) as sn, \
            open_node(settings, "tcp", False) as tn:
        pub = pn.publisher(pn.keys.camera_image, Image, shm=True)
        plain = tn.publisher(tn.keys.cmd_vel, Twist, shm=True)  # a session without shm: no writer
        by_shm = sn.subscriber(sn.keys.camera_image, Image, depth=16)
        by_tcp = tn.subscriber(tn.keys.camera_image, Image, depth=16)
        time.sleep(0.3)
        sent = [frame(i) for i in range(5)]
        for img in sent:
            pub.put(img)
        got_shm = [by_shm.recv(timeout=5) for _ in sent]
        got_tcp = [by_tcp.recv(timeout=5) for _ in sent]
        assert got_shm == sent and got_tcp == sent
        assert pub.shm is not None and pub.shm.sent == 5 and pub.shm.fallbacks == 0
        assert by_shm.shm == 5 and by_tcp.shm == 0
        assert plain.shm is None
        chans = {c.key: c for c in pn.diagnostics().channels}
        assert chans[pn.keys.camera_image].shm == 5


def test_a_receiver_stopped_300ms_around_every_frame_loses_none(settings, spawn) -> None:
    """The upstream drop pitfall: a chunk the sender let go is invalidated when the receiver maps
    it > 100 ms late. The writer holds its buffers: a real detector, SIGSTOPped while each frame is
    put and for 300 ms after, still answers every frame, and says the frames came by shm."""
    proc = spawn("detector", env={ENV_SHM: "1"})
    with open_node(settings, "pub", True) as node:
        spawn.wait_alive(node, "detector")
        pub = node.publisher(node.keys.camera_image, Image, reliable=True, shm=True)
        tags = node.subscriber(node.keys.tags, TagDetections, depth=16)
        time.sleep(0.3)
        for seq in range(5):
            os.kill(proc.pid, signal.SIGSTOP)
            try:
                pub.put(frame(seq))
                time.sleep(0.3)
            finally:
                os.kill(proc.pid, signal.SIGCONT)
            out = tags.recv(timeout=10)
            assert out is not None and out.header.seq == seq, (seq, out)
        assert pub.shm is not None and pub.shm.sent == 5
        diag = node.call(node.keys.diag("detector"), DiagnosticsRequest(), Diagnostics, timeout=5)
        chans = {c.key: c for c in diag.channels}
        assert chans[node.keys.camera_image].shm == 5, chans[node.keys.camera_image]


def test_one_pool_serves_frames_whose_header_grows_and_a_small_payload_goes_plainly() -> None:
    """A frame's msgpack header grows with its seq (1 byte at 127 -> 128, more at 65536): the pool
    made for the first frame keeps serving; payloads under zenoh's 3 KB threshold are not copied."""
    from services.common.shm import ShmWriter

    w = ShmWriter(hold=2)
    first = w.payload(encode_parts(frame(0)))
    pool = w._provider
    assert first is not None and bytes(first) == encode(frame(0))
    for seq in (127, 128, 255, 256, 65535, 65536, 2**32):
        img = frame(seq)
        z = w.payload(encode_parts(img))
        assert z is not None and bytes(z) == encode(img), seq
    assert w._provider is pool and w.sent == 8 and w.fallbacks == 0
    assert w.payload(encode_parts(frame(1, 40, 30))) is None  # 1,200 px: the plain way
