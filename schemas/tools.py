"""Reports of the ``ibvs`` introspection commands that are not a bus message themselves.

``ibvs keys --json`` prints a list of :class:`KeyEntry`, ``ibvs hz --json`` ends with one
:class:`RateReport`. They are models here (and JSON Schemas from ``ibvs schemas``) so that every
``--json`` output of ``ibvs`` has a schema to validate against; every other ``--json`` output is a
wire message of :mod:`schemas.messages` as it is (see docs/protocol.md, "The CLI's --json").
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


TOOL_REPORTS = (KeyEntry, RateReport)
