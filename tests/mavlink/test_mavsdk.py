"""Checked by software nobody here wrote: MAVSDK (its own mavsdk_server, C++) connects to the sim's
MAVLink face, sees a PX4 vehicle (AUTOPILOT_VERSION), arms, starts offboard, flies
set_velocity_body and lands; the sim's ground truth says where the vehicle went.

mavsdk_server's gRPC server listens on 0.0.0.0 (no option to bind loopback), so the whole flight
(router, sim, mavsdk_server, client: tests/mavlink/mavsdk_flight.py) runs in a private network
namespace (``unshare -rn``) whose only interface is its own loopback."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mavsdk")
HERE = Path(__file__).resolve().parent


def test_mavsdk_flies_the_stand_in() -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE.parents[1]), str(HERE.parent)])}
    script = f"ip link set lo up && exec {sys.executable} {HERE / 'mavsdk_flight.py'}"
    r = subprocess.run(["unshare", "-rn", "sh", "-c", script], capture_output=True, text=True, env=env,
                       timeout=280, cwd=HERE.parents[1])
    assert r.returncode == 0, r.stderr[-6000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert (out["flight_sw_major"], out["flight_sw_minor"]) == (1, 15)  # the PX4 the stand-in mimics
    p0, p1, p2 = out["p0"], out["p1"], out["p2"]
    # start yaw 0 (ENU): the body's forward axis is +x. 3 s (wall) at 0.5 m/s, minus the velocity
    # loop's rise; by the sim's clock, which a loaded machine slows (the realtime sim drops frames)
    dt = p1[3] - p0[3]
    assert dt > 1.0 and 0.35 < (p1[0] - p0[0]) / dt < 0.55, out
    assert abs(p1[1] - p0[1]) < 0.1 and abs(p1[2] - p0[2]) < 0.1, out
    # AUTO.LAND at MPC_LAND_SPEED, disarmed on touching down (the stand-in's LAND_Z), in place
    assert p2[2] < 0.25, out
    assert math.hypot(p2[0] - p1[0], p2[1] - p1[1]) < 0.3, out
