"""A vehicle made of the robot contract alone (what a driver is, minus its hardware), for tests of
the contract and of the tools on a robot that is not a simulator."""

from __future__ import annotations

from schemas import RobotInfo
from services.common.bus import Node
from services.robot.contract import VehicleContract

INFO = RobotInfo(name="test-vehicle", max_speed=1.0, max_yaw_rate=0.5, kind="test", clock="monotonic",
                 provides=[], watchdog_s=0.3)


class ContractVehicle:
    """A driver's vehicle side, as a driver writes it: the contract plus a clock."""

    def __init__(self, settings, clock, info: RobotInfo = INFO) -> None:
        self.node = Node("vehicle", settings, handle_signals=False, wait_s=10)
        self.node.__enter__()
        self.contract = VehicleContract(self.node, info, clock=clock)
        self.contract.periodic()
        self.node.ready()

    def close(self) -> None:
        self.node.__exit__(None, None, None)
