"""MAVSDK flies the sim's stand-in PX4; prints what happened as one JSON line.

Run by test_mavsdk.py inside a private network namespace (``unshare -rn``): mavsdk_server's gRPC
server listens on every address (0.0.0.0, no option to change it), and in its own namespace every
address is that namespace's loopback. Starts its own router, ``ibvs sim --mavlink`` and
mavsdk_server; ground truth from the sim's ``state``."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import mavsdk
from ibvs_testing import Spawner, start_router, stop_proc
from mavlink_testing import free_port
from mavsdk import System
from mavsdk.offboard import VelocityBodyYawspeed
from mavsdk.telemetry import FlightMode

from schemas import State
from services.common.bus import BusSettings, Node

SERVER = Path(mavsdk.__file__).parent / "bin" / "mavsdk_server"


async def _first(stream, pred, timeout: float):
    async def go():
        async for x in stream:
            if pred(x):
                return x
    return await asyncio.wait_for(go(), timeout)


class States:
    def __init__(self, node: Node) -> None:
        self.sub = node.subscriber(node.keys.state, State, latest_only=True)
        self.last: State | None = None

    def xyz(self) -> list[float]:
        while (s := self.sub.try_recv()) is not None:
            self.last = s
        if self.last is None:
            self.last = self.sub.recv(timeout=5.0)
        assert self.last is not None
        p = self.last.body.position
        return [p.x, p.y, p.z, self.last.header.stamp]  # m, and s of the sim's clock (+ a constant)


async def fly(grpc_port: int, states: States) -> dict:
    drone = System(mavsdk_server_address="127.0.0.1", port=grpc_port)
    await drone.connect()
    await _first(drone.core.connection_state(), lambda s: s.is_connected, 60)
    version = await drone.info.get_version()
    await drone.action.arm()
    await _first(drone.telemetry.armed(), bool, 10)
    zero = VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0)
    await drone.offboard.set_velocity_body(zero)
    await drone.offboard.start()
    await _first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.OFFBOARD, 10)
    p0 = states.xyz()
    await drone.offboard.set_velocity_body(VelocityBodyYawspeed(0.5, 0.0, 0.0, 0.0))  # forward, FRD
    await asyncio.sleep(3.0)
    p1 = states.xyz()
    await drone.offboard.set_velocity_body(zero)
    await drone.action.land()
    await _first(drone.telemetry.flight_mode(), lambda m: m == FlightMode.LAND, 10)
    await _first(drone.telemetry.armed(), lambda a: not a, 60)
    return {"flight_sw_major": version.flight_sw_major, "flight_sw_minor": version.flight_sw_minor,
            "p0": p0, "p1": p1, "p2": states.xyz()}


def main() -> int:
    router, endpoint = start_router()
    tmp = Path(tempfile.mkdtemp(prefix="mavsdk-"))
    spawn = Spawner(BusSettings(robot="mavsdk", endpoint=endpoint), tmp)
    server = None
    try:
        with Node("test", spawn.settings, liveliness=False, handle_signals=False, wait_s=10) as node:
            states = States(node)
            udp, grpc_port = free_port(), free_port(socket.SOCK_STREAM)
            spawn("sim", "--mavlink", f"udpout://127.0.0.1:{udp}", "--start", "0,0,1.5,0", "--width", "320",
                  "--height", "240")
            spawn.wait_alive(node, "camera", timeout=90)
            server = subprocess.Popen([str(SERVER), "-p", str(grpc_port), f"udpin://127.0.0.1:{udp}"],
                                      stdout=(tmp / "mavsdk_server.log").open("w"), stderr=subprocess.STDOUT)
            out = asyncio.run(asyncio.wait_for(fly(grpc_port, states), 180))
        print(json.dumps(out))
        return 0
    finally:
        if server is not None:
            server.terminate()
            server.wait(10)
        spawn.stop_all()
        stop_proc(router)
        for p in sorted(tmp.glob("*.log")):
            sys.stderr.write(f"--- {p.name}\n{p.read_text()[-2000:]}\n")


if __name__ == "__main__":
    sys.exit(main())
