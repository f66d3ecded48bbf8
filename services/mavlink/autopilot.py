"""What differs between autopilots: modes, the limits' parameters, the setpoint's type mask.

PX4 packs its flight mode in HEARTBEAT.custom_mode as ``main_mode << 16 | sub_mode << 24``
(px4_custom_mode.h; https://docs.px4.io/main/en/flight_modes/); a mode change is
MAV_CMD_DO_SET_MODE with param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = main mode,
param3 = sub mode. ArduPilot Copter's custom_mode is its mode number (GUIDED = 4, LAND = 9;
https://ardupilot.org/copter/docs/parameters.html#fltmode1), set the same way with param2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# PX4 main modes and AUTO sub modes (px4_custom_mode.h)
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED",
            8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW_TARGET",
                9: "PRECLAND"}
PX4_POSCTL, PX4_AUTO, PX4_OFFBOARD = 3, 4, 6
PX4_AUTO_LOITER, PX4_AUTO_LAND = 3, 6

ARDU_COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                     9: "LAND", 16: "POSHOLD", 17: "BRAKE"}
ARDU_GUIDED = 4

# SET_POSITION_TARGET_LOCAL_NED type_mask: the bits say what to IGNORE
# (https://mavlink.io/en/messages/common.html#POSITION_TARGET_TYPEMASK). Velocity + yaw rate:
# ignore x y z (1 2 4), ax ay az (64 128 256), yaw (1024).
PX4_VELOCITY_YAWRATE_MASK = 0x5C7  # 1479
# ArduPilot Copter's guided-mode velocity example uses 0x0DC7, which also ignores the yaw rate
# (bit 11; https://ardupilot.org/dev/docs/copter-commands-in-guided-mode.html); the servo needs the
# yaw rate, so bit 11 is clear here too: the same 0x05C7.
ARDU_VELOCITY_YAWRATE_MASK = 0x05C7


def px4_mode(custom_mode: int) -> str:
    """PX4 custom_mode -> 'OFFBOARD', 'POSCTL', 'AUTO.LOITER', ..."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = PX4_MAIN.get(main, f"MAIN{main}")
    if main == PX4_AUTO:
        return f"AUTO.{PX4_AUTO_SUB.get(sub, sub)}"
    return name


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Flavour:
    """One autopilot family: how it names its modes and where it keeps its limits."""

    name: str  # "px4" | "ardupilot"
    offboard_action: str  # the `ibvs vehicle` command that enters its velocity mode
    offboard_mode: str  # that mode's name, as :meth:`mode_name` says it
    params: tuple[str, ...]  # parameters read at connection
    loss_param: str  # the setpoint-loss timeout's parameter

    def mode_name(self, custom_mode: int) -> str:
        if self.name == "px4":
            return px4_mode(custom_mode)
        return ARDU_COPTER_MODES.get(custom_mode, f"MODE{custom_mode}")

    def offboard_params(self) -> tuple[float, float, float]:
        """DO_SET_MODE param1..3 of the velocity mode."""
        if self.name == "px4":
            return 1.0, float(PX4_OFFBOARD), 0.0
        return 1.0, float(ARDU_GUIDED), 0.0

    @property
    def type_mask(self) -> int:
        return PX4_VELOCITY_YAWRATE_MASK if self.name == "px4" else ARDU_VELOCITY_YAWRATE_MASK

    def limits(self, p: dict[str, float]) -> tuple[float | None, float | None]:
        """(max speed m/s, max yaw rate rad/s) the autopilot allows, from its parameters (None
        where it has none, or it has not said yet). The speed is a bound on the NORM, so the
        smallest of the horizontal and vertical limits."""
        if self.name == "px4":  # https://docs.px4.io/main/en/advanced_config/parameter_reference.html
            keys = ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN")  # m/s
            speed = min(p[k] for k in keys) if all(k in p for k in keys) else None
            yaw = math.radians(p["MC_YAWRATE_MAX"]) if "MC_YAWRATE_MAX" in p else None  # deg/s
            return speed, yaw
        # https://ardupilot.org/copter/docs/parameters.html: WPNAV_SPEED*, cm/s; ATC_RATE_Y_MAX deg/s
        keys = ("WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN")
        speed = min(p[k] for k in keys) / 100.0 if all(k in p for k in keys) else None
        y = p.get("ATC_RATE_Y_MAX")
        return speed, (math.radians(y) if y else None)  # 0 = unlimited: no limit to take


PX4 = Flavour("px4", "offboard", "OFFBOARD",
              ("MPC_XY_VEL_MAX", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MC_YAWRATE_MAX", "COM_OF_LOSS_T"),
              "COM_OF_LOSS_T")
ARDUPILOT = Flavour("ardupilot", "guided", "GUIDED",
                    ("WPNAV_SPEED", "WPNAV_SPEED_UP", "WPNAV_SPEED_DN", "ATC_RATE_Y_MAX", "GUID_TIMEOUT"),
                    "GUID_TIMEOUT")
