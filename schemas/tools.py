"""Reports of the ``ibvs`` commands whose ``--json`` output is not a bus message itself.

``ibvs keys --json`` prints a list of :class:`KeyEntry`, ``ibvs hz --json`` ends with one
:class:`RateReport`, ``ibvs demo --json`` prints one :class:`DemoReport`. They are models here
(with JSON Schemas from ``ibvs schemas``) so that every ``--json`` output of ``ibvs`` has a schema
to validate against; every other ``--json`` output is a wire message of :mod:`schemas.messages`
as it is (docs/protocol.md, "The ibvs command: --json is the wire").
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.messages import Msg, NonNeg


class KeyEntry(Msg):
    """One live key of the namespace, as ``ibvs keys`` found it."""

    key: str = Field(description="key expression relative to ibvs/<robot> ('tags', 'alive/sim')")
    kind: Literal["stream", "queryable", "liveliness"] = Field(description=(
        "stream: samples were seen on it; queryable: a service serves it (from its diag reply); "
        "liveliness: a service's token (the service is up)"))
    type: str | None = Field(default=None, description="message model of the stream, None when unknown")
    service: str | None = Field(default=None,
                                description="the service serving the queryable / owning the token")
    count: int = Field(default=0, ge=0, description="samples seen during the listening window")
    rate_hz: NonNeg | None = Field(default=None, description="samples per wall second (None: fewer than 2)")
    last_stamp: NonNeg | None = Field(default=None,
                                      description="header.stamp (or stamp) of the last sample, sim s")


class RateReport(Msg):
    """``ibvs hz KEY --json``: the rate of one stream over the measuring window, like ``ros2 topic hz``."""

    key: str = Field(description="key relative to ibvs/<robot>")
    type: str | None = Field(default=None, description="message model of the stream, None when unknown")
    count: int = Field(ge=0, description="samples received")
    duration_s: NonNeg = Field(description="wall seconds listened")
    rate_hz: NonNeg | None = Field(description="1 / mean interval, wall clock (None: fewer than 2 samples)")
    mean_s: NonNeg | None = Field(default=None, description="mean interval between samples, wall s")
    min_s: NonNeg | None = Field(default=None, description="shortest interval, wall s")
    max_s: NonNeg | None = Field(default=None, description="longest interval, wall s")
    std_s: NonNeg | None = Field(default=None, description="standard deviation of the intervals, wall s")
    stamp_rate_hz: NonNeg | None = Field(default=None, description=(
        "1 / mean interval of header.stamp, SIM clock (differs from rate_hz in lockstep); None "
        "when the message has no stamp"))
    bytes_per_s: NonNeg = Field(default=0.0, description="payload bytes per wall second")
    malformed: int = Field(default=0, ge=0, description="samples that did not decode as the key's model")


class DemoReport(Msg):
    """``ibvs demo --json``: the flight's result and its ground-truth figures (from ``state``)."""

    scenario: str = Field(description="the thesis' initial displacement: large or small")
    status: str = Field(description="the goal's end: SUCCEEDED, ABORTED, ... (or LOST / TIMEOUT)")
    message: str = Field(default="", description="the result's message")
    duration_s: NonNeg = Field(description="sim seconds from acceptance to the result")
    iterations: int = Field(ge=0, description="control iterations (frames) served")
    settling_time_s: NonNeg | None = Field(description="sim s until the camera stays within 1 cm and 0.5 deg")
    final_position_error_mm: NonNeg | None = Field(description="camera position error at the result, mm")
    final_yaw_error_deg: NonNeg | None = Field(description="camera yaw error at the result, deg")
    rest_position_error_mm: NonNeg | None = Field(default=None, description=(
        "where the robot stays: camera position error 2 s (sim) after the result, mm"))
    rest_angle_error_deg: NonNeg | None = Field(default=None, description=(
        "camera rotation error 2 s (sim) after the result, deg"))
    rest_yaw_error_deg: NonNeg | None = Field(default=None, description=(
        "camera yaw error 2 s (sim) after the result, deg"))
    speed_at_result_m_s: NonNeg | None = Field(default=None, description="body speed at the result, m/s")
    max_tilt_deg: NonNeg = Field(description="largest body tilt, deg")
    max_speed_m_s: NonNeg = Field(description="largest body speed, m/s")
    overshoot_m: NonNeg = Field(description="largest overshoot past the goal, m")
    plot: str | None = Field(default=None, description="the figure written (--plot)")
    recording: str | None = Field(default=None, description="the MCAP recording next to the figure")


TOOL_REPORTS = (KeyEntry, RateReport, DemoReport)
