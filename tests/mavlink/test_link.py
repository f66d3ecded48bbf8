"""The MAVLink connection of services.mavlink.link under two threads, on loopback sockets."""

from __future__ import annotations

import socket
import threading

from services.mavlink.link import mavlink, open_link, parse_url


def test_a_peer_heard_while_a_setpoint_goes_out_does_not_break_the_link() -> None:
    """pymavlink's udpin connection keeps its peers in a set that ``recv`` adds to and ``write``
    iterates: with one thread receiving and another sending, new peers used to raise "Set changed
    size during iteration" in the sender (the driver died under a flood of foreign heartbeats)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    conn = open_link(parse_url(f"udpin://127.0.0.1:{port}"), source_system=1, source_component=191)
    errors: list[BaseException] = []
    stop = threading.Event()
    sent = [0]

    def send() -> None:
        while not stop.is_set():
            try:
                conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                        0, 0, mavlink.MAV_STATE_ACTIVE)
                sent[0] += 1
            except BaseException as exc:  # what the driver's sending thread would have died of
                errors.append(exc)
                return

    def receive() -> None:
        while not stop.is_set():
            conn.recv_match(blocking=True, timeout=0.05)

    threads = [threading.Thread(target=send, daemon=True), threading.Thread(target=receive, daemon=True)]
    for t in threads:
        t.start()
    other = mavlink.MAVLink(None, srcSystem=42, srcComponent=1)
    peers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(200)]
    try:
        for _ in range(20):  # 4,000 heartbeats from 200 source ports (without the lock: < 0.6 s)
            for peer in peers:
                hb = other.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4)
                peer.sendto(hb.pack(other), ("127.0.0.1", port))
    finally:
        stop.set()
        for t in threads:
            t.join(5)
        for peer in peers:
            peer.close()
        conn.close()
    assert errors == [] and sent[0] > 0
