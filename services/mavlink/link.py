"""Connection URLs (MAVSDK's spelling) -> pymavlink connections, MAVLink 2 with the common dialect.

``udp://HOST:PORT`` / ``udpin://HOST:PORT`` listen on HOST:PORT (an empty HOST is every address,
as in MAVSDK's ``udp://:14540``; the project's defaults name 127.0.0.1); ``udpout://HOST:PORT``
sends to HOST:PORT (PX4 SITL's side of 14540); ``tcp://HOST:PORT`` connects; ``serial:///dev/X[:BAUD]``
is a serial port (default 57600 baud, the telemetry radios' rate).
"""

from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from urllib.parse import urlsplit

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 framing

from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

DEFAULT_BAUD = 57600


class LinkError(ValueError):
    """A connection URL that cannot be used."""


@dataclass(frozen=True)
class LinkSpec:
    kind: str  # "udpin" | "udpout" | "tcp" | "serial"
    host: str  # or the device path
    port: int  # or the baud rate

    @property
    def device(self) -> str:
        """pymavlink's device string."""
        if self.kind == "serial":
            return self.host
        return f"{self.kind}:{self.host}:{self.port}"


def parse_url(url: str, *, udp: str = "udpin") -> LinkSpec:
    """``url`` -> :class:`LinkSpec`. ``udp``: what a bare ``udp://`` means (the driver listens,
    ``udpin``; the sim's MAVLink face sends, ``udpout``, as PX4 SITL does)."""
    u = urlsplit(url)
    scheme = u.scheme.lower()
    if scheme == "serial":
        path, _, baud = (u.netloc + u.path).partition(":")
        if not path:
            raise LinkError(f"{url!r}: expected serial:///dev/DEVICE[:BAUD]")
        try:
            return LinkSpec("serial", path, int(baud) if baud else DEFAULT_BAUD)
        except ValueError:
            raise LinkError(f"{url!r}: baud rate {baud!r} is not a number") from None
    kinds = {"udp": udp, "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpout": "tcp"}
    if scheme not in kinds:
        raise LinkError(f"{url!r}: expected udp://, udpin://, udpout://, tcp:// or serial:// ")
    try:
        port = u.port
    except ValueError:
        raise LinkError(f"{url!r}: bad port") from None
    if port is None or not 0 < port < 65536:
        raise LinkError(f"{url!r}: a port is required (e.g. udp://127.0.0.1:14540)")
    host = u.hostname or ""
    kind = kinds[scheme]
    if kind == "udpin" and not host:
        host = "0.0.0.0"  # MAVSDK's udp://:PORT: every address (the user's explicit choice)
    if kind in ("udpout", "tcp") and not host:
        raise LinkError(f"{url!r}: {kind} needs a host")
    return LinkSpec(kind, host, port)


def open_link(spec: LinkSpec, *, source_system: int, source_component: int):
    """A pymavlink connection (``mavfile``) for ``spec``; raises LinkError when it cannot open."""
    try:
        if spec.kind == "serial":
            conn = mavutil.mavlink_connection(spec.host, baud=spec.port, source_system=source_system,
                                              source_component=source_component, dialect="common")
        else:
            # udpin answers every peer heard within udp_timeout s (pymavlink's behaviour): a
            # one-off foreign sender drops out after 2 s; pin a peer with udpout:// when it matters
            conn = mavutil.mavlink_connection(spec.device, source_system=source_system,
                                              source_component=source_component, dialect="common",
                                              udp_timeout=2.0)
    except Exception as exc:  # OSError, serial errors
        raise LinkError(f"cannot open {spec.device}: {exc}") from None
    conn.mav.robust_parsing = True  # garbage bytes become BAD_DATA, counted, never an exception
    _serialize_io(conn)
    return conn


def _serialize_io(conn) -> None:
    """One lock around the connection's raw ``recv`` and ``write``, so that one thread may receive
    while another sends. pymavlink's udpin connection adds every new peer to a set in ``recv`` and
    iterates that set in ``write``: a peer heard while a setpoint went out raised "Set changed size
    during iteration" in the sending thread and ended the driver (a flood from 200 source ports did
    it within half a second; tests/mavlink/test_link.py). ``recv`` does not block (pymavlink waits
    in ``select`` outside it), so a send waits at most for one datagram's read."""
    lock = threading.Lock()
    raw_recv, raw_write = conn.recv, conn.write

    def recv(*args, **kwargs):
        with lock:
            return raw_recv(*args, **kwargs)

    def write(buf):
        with lock:
            return raw_write(buf)

    conn.recv, conn.write = recv, write
