"""Helpers of the MAVLink tests: free loopback ports and a UDP relay the test can cut."""

from __future__ import annotations

import select
import socket
import threading


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class UdpRelay:
    """A cable between a sender (the stand-in's udpout) and a listener (the driver's udpin), both
    on 127.0.0.1, that the test can cut (:attr:`cut` = True drops every datagram both ways) and
    splice again. Real sockets: the two MAVLink ends see only a link that goes silent."""

    def __init__(self, to_port: int) -> None:
        self.listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.listen.bind(("127.0.0.1", 0))
        self.port = self.listen.getsockname()[1]  # the stand-in sends here
        self.out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # to the driver, from our port
        self.out.bind(("127.0.0.1", 0))
        self.to = ("127.0.0.1", to_port)
        self.peer: tuple[str, int] | None = None
        self.cut = False
        self.forwarded = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.listen, self.out], [], [], 0.1)
            for s in ready:
                data, addr = s.recvfrom(65535)
                if s is self.listen:
                    self.peer = addr
                    if not self.cut:
                        self.out.sendto(data, self.to)
                        self.forwarded += 1
                elif self.peer is not None and not self.cut:
                    self.listen.sendto(data, self.peer)
                    self.forwarded += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.listen.close()
        self.out.close()
