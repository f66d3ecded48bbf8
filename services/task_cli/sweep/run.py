"""``ibvs sweep``'s driver: flights onto the Ray pool, one JSON line per finished flight.

The JSONL file is the sweep's state: each line is written and flushed as its flight ends, so
Ctrl-C (or a crash) keeps every finished flight, and ``resume`` skips the ids already in it (a
last line cut short is dropped and flown again).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from services.task_cli.sweep.spec import Flight

log = logging.getLogger("ibvs.sweep")

JSONL = "flights.jsonl"


class SweepError(RuntimeError):
    """The sweep cannot start (e.g. results exist and ``resume`` was not asked)."""


@dataclass
class Outcome:
    records: list[dict[str, Any]]  # every flight in the file: the earlier ones first
    flown: int = 0  # this run
    skipped: int = 0  # already in the file (resume)
    interrupted: bool = False
    workers: int = 0
    replaced_workers: int = 0
    wall_s: float = 0.0
    faults: list[dict[str, Any]] = field(default_factory=list)


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """The records of a JSONL file; a line that does not parse (cut short) is dropped."""
    out = []
    if not path.exists():
        return out
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            log.warning("%s:%d: not a complete JSON line, dropped (the flight is flown again)", path, n)
    return out


def run_flights(
    flights: list[Flight],
    out_dir: Path,
    *,
    workers: int | None = None,
    address: str | None = None,
    resume: bool = False,
    progress: bool = True,
    log_dir: Path | None = None,
    on_record: Callable[[dict[str, Any]], None] | None = None,
    on_dispatch: Callable[[int, int, Flight], None] | None = None,
    pool: Any = None,
) -> Outcome:
    """Fly ``flights`` on Ray workers, appending to ``out_dir/flights.jsonl``; Ctrl-C stops every
    worker and returns what finished (``interrupted``). ``pool``: a running :class:`Pool` to use
    (its workers keep their stacks; it stays open), else one of ``workers`` is made and closed."""
    from services.task_cli.sweep.pool import Pool, init_ray

    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / JSONL
    old = read_jsonl(path)
    if old and not resume:
        raise SweepError(f"{path} has {len(old)} flights already: --resume to continue it, or another --out")
    done_ids = {r.get("id") for r in old}
    todo = [f for f in flights if f.id not in done_ids]
    path.write_text("".join(json.dumps(r) + "\n" for r in old))  # drops a line cut short
    outcome = Outcome(records=list(old), skipped=len(flights) - len(todo))
    t0 = time.monotonic()
    if not todo:
        return outcome
    own = pool is None
    if pool is None:
        n = min(init_ray(workers, address), len(todo))
        pool = Pool(n, str(log_dir) if log_dir else None)
    pool.on_dispatch = on_dispatch
    outcome.workers = len(pool.slots)
    replaced0 = pool.replaced
    for f in todo:
        pool.submit(f)
    bar = progress_bar() if progress else None
    graceful = True
    try:
        if bar is not None:
            bar.start()
            task = bar.add_task("flights", total=len(todo), status="")
        with path.open("a") as fh:
            for rec in pool.results():
                fh.write(json.dumps(rec) + "\n")
                fh.flush()
                outcome.records.append(rec)
                outcome.flown += 1
                outcome.faults += [{"id": rec["id"], **f} for f in rec.get("faults", [])]
                if on_record is not None:
                    on_record(rec)
                if bar is not None:
                    bar.update(task, advance=1, status=f"{rec['id']} {rec['status']}")
    except KeyboardInterrupt:
        outcome.interrupted, graceful = True, False
        log.warning("interrupted: stopping every worker; %d flights kept in %s", len(outcome.records), path)
    finally:
        if bar is not None:
            bar.stop()
        outcome.replaced_workers = pool.replaced - replaced0
        pool.on_dispatch = None
        if own or not graceful:
            pool.close(graceful=graceful)
        outcome.wall_s = time.monotonic() - t0
    return outcome


def progress_bar(console: Any = None) -> Any:
    """A rich progress bar (stderr by default): done/total, elapsed, ETA, a ``status`` field."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        TextColumn("{task.fields[status]}"),
        console=console or Console(stderr=True),
    )
