"""MAVLink: the vehicle driver for PX4 / ArduPilot autopilots (docs/mavlink.md).

- :mod:`.link`: connection URLs -> pymavlink connections (MAVLink 2, common dialect);
- :mod:`.frames`: the project's frames (world ENU-like z up, body FLU) <-> MAVLink's (NED, FRD);
- :mod:`.clock`: the autopilot's ``time_boot_ms`` -> the companion's CLOCK_MONOTONIC;
- :mod:`.autopilot`: PX4 custom modes, ArduPilot modes, parameters, type masks;
- :mod:`.vehicle`: what the driver knows of the vehicle (pure: fed messages, asked questions);
- :mod:`.driver`: the bus wiring (``ibvs vehicle mavlink``), :mod:`.cli`: ``ibvs vehicle ...``.
"""
