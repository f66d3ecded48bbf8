"""Large payloads (camera frames) through zenoh's shared memory: one copy into a buffer that the
subscribers on this host map, instead of the bytes crossing two TCP sockets and the router.

Measured here (eclipse-zenoh 1.10.2, 2-core box, a 307,200 B frame through the Python router to
another process and a 100 B answer back, medians over 400): 0.96-1.36 ms by TCP, 0.62-0.71 ms by
shared memory, the router's CPU per frame halved (0.50 -> 0.22 ms); alloc 3 us + copy 26 us here.

How it is used (:class:`ShmWriter`, :meth:`services.common.bus.Node.publisher` with ``shm=True``):
only when the session has shared memory on (``IBVS_SHM``, :class:`~services.common.bus.BusSettings`).
The wire format does not change (the buffer holds exactly the msgpack bytes of the message), so a
subscriber, or a hop, without shared memory gets the same bytes by TCP: zenoh's router reads the
buffer for a TCP-only face, and a link whose two ends cannot map each other's memory (containers,
another host) is probed at session opening and stays TCP.

The drop pitfall (reported upstream, eclipse-zenoh/zenoh#2628): a sender that drops its buffer as
soon as it is written lets zenoh's watchdog invalidate the chunk when a receiver is descheduled for
> 100 ms before it maps it, and the sample is lost without a word. Two things keep us out of it:

- zenoh's *implicit* promotion of every payload >= 3 KB into shared memory (the path of the
  report, queries included) is turned off (``transport_optimization``, :func:`bus.make_config`):
  only the buffers allocated here travel by shared memory;
- the writer HOLDS the newest ``hold`` buffers (32: > 1 s of a 30 Hz camera; a lockstep sim
  publishes a frame only once the previous one was answered), so the sender keeps confirming each
  chunk while receivers map it. tests/common/test_shm.py stops a receiver for 300 ms around
  every frame and loses none.

When an allocation fails (no /dev/shm, the pool full of held buffers, any zenoh error) the payload
goes the plain way, counted in :attr:`ShmWriter.fallbacks` and logged once.
"""

from __future__ import annotations

import collections
import logging
from collections.abc import Sequence

import zenoh

log = logging.getLogger(__name__)

HOLD = 32  # newest buffers kept alive by the sender (see the module docstring)
SPARE = 8  # pool slots beyond the held ones, so an allocation finds a free chunk at once
SLOT_HEADROOM = 1024  # bytes of a pool slot beyond the first payload's size
MIN_BYTES = 3072  # below this, a copy into shared memory costs more than the socket (zenoh's own threshold)


class ShmWriter:
    """Puts payloads on one zenoh publisher through a shared-memory pool made at the first put,
    sized for ``hold + SPARE`` payloads of that size (a larger payload later makes a new pool)."""

    def __init__(self, hold: int = HOLD) -> None:
        if hold < 1:
            raise ValueError(f"hold {hold}: must be >= 1")
        self.hold = hold
        self.sent = 0  # payloads sent through shared memory
        self.fallbacks = 0  # payloads sent the plain way because shared memory failed
        self._provider: zenoh.shm.ShmProvider | None = None
        self._slot = 0  # bytes per pool slot
        self._held: collections.deque[zenoh.ZBytes] = collections.deque(maxlen=hold)
        self._broken = False  # no shared memory on this host: stop trying
        self._warned = False

    def _pool(self, size: int) -> zenoh.shm.ShmProvider:
        if self._provider is None or size > self._slot:
            self._held.clear()
            # headroom: a frame's header grows by a byte or two as its seq grows (msgpack ints)
            self._slot = -(-(size + SLOT_HEADROOM) // 4096) * 4096
            self._provider = zenoh.shm.ShmProvider.default_backend((self.hold + SPARE) * self._slot)
        return self._provider

    def _alloc(self, size: int) -> zenoh.shm.ZShmMut:
        provider = self._pool(size)
        try:
            return provider.alloc(size, zenoh.shm.GarbageCollect())
        except zenoh.ZError:
            if not self._held:
                raise
            self._held.popleft()  # the oldest held frame is long consumed: make room
            return provider.alloc(size, zenoh.shm.GarbageCollect())

    def payload(self, parts: Sequence[bytes]) -> zenoh.ZBytes | None:
        """The concatenation of ``parts`` in a shared-memory buffer (held), or None: send it plainly."""
        size = sum(len(p) for p in parts)
        if self._broken or size < MIN_BYTES:
            return None
        try:
            buf = self._alloc(size)
            at = 0
            for p in parts:  # the buffer takes bytes only (no memoryview, no numpy)
                buf[at:at + len(p)] = p
                at += len(p)
            z = zenoh.ZBytes(buf)
        except Exception as exc:  # no /dev/shm, a pool that cannot be made, out of memory
            self.fallbacks += 1
            if self._provider is None:
                self._broken = True
            if not self._warned:
                self._warned = True
                log.info("shared memory unavailable (%s): payloads go by the socket", exc)
            return None
        self._held.append(z)  # the sender keeps confirming the chunk (the drop pitfall)
        self.sent += 1
        return z
