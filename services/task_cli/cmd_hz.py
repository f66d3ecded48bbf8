"""``ibvs hz KEY``: the rate of a stream and the spread of its intervals, like ``ros2 topic hz``."""

from __future__ import annotations

import collections
import math
import statistics
import threading
import time
from dataclasses import dataclass, field

import click
import zenoh
from pydantic import BaseModel

from schemas import DecodeError, decode
from schemas.tools import RateReport
from services.common.bus import BusSettings
from services.common.cli_errors import EXIT_USAGE, CliError, NoServer
from services.common.cli_options import bus_options
from services.common.cli_session import cli_node
from services.task_cli.introspect import owner_hint, raw_stamp, resolve_key, to_json


@dataclass
class RateMeter:
    """Arrival times (wall, monotonic s), stamps (sim s) and sizes of one stream's samples.

    :meth:`add` runs on zenoh's thread: it only appends. Bounded (the newest ``maxlen``)."""

    model: type[BaseModel] | None = None
    maxlen: int = 100_000
    t: collections.deque = field(default_factory=collections.deque)
    stamps: collections.deque = field(default_factory=collections.deque)
    nbytes: int = 0
    count: int = 0
    malformed: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, payload: bytes, t_wall: float) -> None:
        stamp = raw_stamp(payload)
        bad = False
        if self.model is not None:
            try:
                decode(payload, self.model)
            except DecodeError:
                bad = True
        with self.lock:
            if bad:
                self.malformed += 1
                return
            self.count += 1
            self.nbytes += len(payload)
            self.t.append(t_wall)
            if stamp is not None:
                self.stamps.append(stamp)
            while len(self.t) > self.maxlen:
                self.t.popleft()
            while len(self.stamps) > self.maxlen:
                self.stamps.popleft()

    def report(self, key: str, duration_s: float) -> RateReport:
        with self.lock:
            t, stamps = list(self.t), list(self.stamps)
            count, nbytes, malformed = self.count, self.nbytes, self.malformed
        return rate_report(key, self.model.__name__ if self.model else None, t, stamps, count, nbytes,
                           malformed, duration_s)


def rate_report(key: str, type_name: str | None, t: list[float], stamps: list[float], count: int,
                nbytes: int, malformed: int, duration_s: float) -> RateReport:
    """Interval statistics of arrival times ``t`` (wall s) and of ``stamps`` (sim s)."""
    dt = [b - a for a, b in zip(t, t[1:], strict=False)]
    ds = [b - a for a, b in zip(stamps, stamps[1:], strict=False) if b > a]
    mean = statistics.fmean(dt) if dt else None
    smean = statistics.fmean(ds) if ds else None
    return RateReport(
        key=key, type=type_name, count=count, duration_s=duration_s,
        rate_hz=1.0 / mean if mean else None, mean_s=mean,
        min_s=min(dt) if dt else None, max_s=max(dt) if dt else None,
        std_s=statistics.pstdev(dt) if dt else None,
        stamp_rate_hz=1.0 / smean if smean else None,
        bytes_per_s=nbytes / duration_s if duration_s > 0 else 0.0, malformed=malformed)


def _fmt(r: RateReport) -> str:
    def s(v: float | None, fmt: str = ".4f") -> str:
        return "n/a" if v is None or not math.isfinite(v) else f"{v:{fmt}}"

    sim = f" (sim clock {s(r.stamp_rate_hz, '.3f')} Hz)" if r.stamp_rate_hz is not None else ""
    bad = f", {r.malformed} malformed" if r.malformed else ""
    return (f"average rate: {s(r.rate_hz, '.3f')} Hz{sim}\n"
            f"  min: {s(r.min_s)} s  max: {s(r.max_s)} s  mean: {s(r.mean_s)} s  "
            f"std dev: {s(r.std_s, '.5f')} s  "
            f"window: {r.count} samples, {r.duration_s:.1f} s, {r.bytes_per_s / 1e3:.1f} kB/s{bad}")


@click.command("hz")
@click.argument("key")
@click.option("--duration", type=click.FloatRange(min=0.1), default=5.0, show_default=True,
              help="Wall seconds to measure (Ctrl-C ends earlier).")
@click.option("--json", "as_json", is_flag=True, help="Print one RateReport object at the end.")
@bus_options
def command(key: str, duration: float, as_json: bool, settings: BusSettings) -> None:
    """Rate of KEY (relative to ibvs/<robot>) and mean/min/max/std of its intervals (wall clock;
    the sim clock's rate from the header stamps too). Exit 7 when nothing arrives."""
    spec = resolve_key(settings.keys, key)
    if spec.request is not None:
        raise CliError(f"{spec.rel} is read by a query, not a stream: try `ibvs echo {spec.rel}`", EXIT_USAGE)
    meter = RateMeter(model=spec.model)
    with cli_node(settings) as node:
        assert node.session is not None

        def on_sample(sample: zenoh.Sample) -> None:  # zenoh's thread: decode and append only
            meter.add(sample.payload.to_bytes(), time.monotonic())

        sub = node.session.declare_subscriber(spec.key, on_sample)
        t0 = time.monotonic()
        next_print = t0 + 1.0
        try:
            while (now := time.monotonic()) < t0 + duration:
                time.sleep(min(0.1, t0 + duration - now))
                if not as_json and time.monotonic() >= next_print:
                    next_print += 1.0
                    if meter.count:
                        click.echo(_fmt(meter.report(spec.rel, time.monotonic() - t0)))
        except KeyboardInterrupt:
            pass
        sub.undeclare()
        rep = meter.report(spec.rel, time.monotonic() - t0)
    if rep.count == 0:
        raise NoServer(f"no message on {spec.key} in {rep.duration_s:.1f} s: {owner_hint(spec.rel)}")
    click.echo(to_json(rep) if as_json else "total:\n" + _fmt(rep))
