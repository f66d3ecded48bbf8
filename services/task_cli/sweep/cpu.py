"""What a flight cost in CPU time, per process: the worker itself and each service of its stack.

A lockstep flight is a chain (sim renders frame k -> detector -> controller -> cmd_vel k -> sim
steps), so its processes mostly take turns; their CPU seconds over the flight's wall seconds say
how many cores one flight keeps busy, and the same CPU seconds per flight with 1 and with 2
workers say that the work did not change, only the cores it got (``bench/sweep.py``).

Linux ``/proc/<pid>/stat`` (utime + stime of every thread, in clock ticks); elsewhere nothing is
measured (an empty dict).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

TICK_HZ = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process ``pid`` (all its threads), None when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / TICK_HZ  # fields 14, 15 of proc(5): utime, stime


def snapshot(named_pids: Iterable[tuple[str, int]]) -> dict[str, float]:
    """name -> CPU seconds so far, of the processes that still run."""
    out = {}
    for name, pid in named_pids:
        s = cpu_s(pid)
        if s is not None:
            out[name] = s
    return out


def delta(before: dict[str, float], after: dict[str, float]) -> dict[str, float]:
    """CPU seconds each process spent between two snapshots (processes in both only)."""
    return {k: round(after[k] - before[k], 3) for k in after if k in before}


def machine_cpu_s() -> tuple[float, float]:
    """(busy, total) CPU seconds of the whole machine so far, every core (``/proc/stat``): over an
    interval, busy minus our own processes' seconds is what the other jobs on the cores took."""
    f = [float(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    idle = f[3] + (f[4] if len(f) > 4 else 0.0)  # idle + iowait
    return (sum(f) - idle) / TICK_HZ, sum(f) / TICK_HZ
