"""Today's msgpack recordings keep working, and a full disk stops `ibvs record` cleanly.

``data/msgpack-v1.mcap`` was written by the recorder as it was before the Foxglove channels
(``git show 81198c9:services/task_cli/record.py``) from the synthetic flight of
``tests/cli/test_record_plot.py`` (120 frames, images every-20): it must still read, export and
plot with every panel.
"""

from __future__ import annotations

import os
import resource
import subprocess
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from schemas import GoalAccepted
from services.common.bus import Node
from services.task_cli.cli import main as ibvs_main
from services.task_cli.plot import PANELS
from services.task_cli.record import read_recording

DATA = Path(__file__).parent / "data"
V1 = DATA / "msgpack-v1.mcap"


def test_msgpack_v1_recording_still_reads_exports_and_plots(tmp_path: Path) -> None:
    rec = read_recording(V1)
    assert rec.kind == "raw" and not rec.truncated and not rec.undecodable
    counts = {rec.suffix(t): n for t, n in rec.counts().items()}
    assert counts == {"camera/image": 6, "camera/info": 1, "imu": 120, "state": 120, "tags": 120,
                      "cmd_vel": 100, "servo/feedback": 100, "servo/result": 1, "servo/status": 2,
                      "sim/world": 1, "servo/accepted": 1}
    assert rec.messages("servo/accepted") == [GoalAccepted(goal_id="g-synthetic", stamp=1.0)]
    assert rec.messages("servo/feedback")[0].s_star_corners == []  # a field added since: default
    png = tmp_path / "v1.png"
    r = CliRunner().invoke(ibvs_main, ["plot", str(V1), "-o", str(png)])
    assert r.exit_code == 0, r.output
    for p in PANELS:
        assert p in r.output
    assert png.stat().st_size > 50_000
    r = CliRunner().invoke(ibvs_main, ["export", str(V1), "--csv", str(tmp_path / "csv")])
    assert r.exit_code == 0, r.output
    assert len((tmp_path / "csv" / "servo_feedback.csv").read_text().splitlines()) == 101


DISK = 2 * 1024 * 1024


@pytest.fixture
def small_disk(tmp_path: Path):  # type: ignore[no-untyped-def]
    """(directory, message, preexec): a 2 MiB tmpfs when we may mount one (root), else a 2 MiB
    file-size limit (RLIMIT_FSIZE: writes fail with EFBIG; Python ignores SIGXFSZ). Both make the
    recorder's write fail mid-file; the tmpfs is the real full disk."""
    d = tmp_path / "disk"
    d.mkdir()
    mounted = os.geteuid() == 0 and subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK}", "tmpfs", str(d)], capture_output=True).returncode == 0
    if mounted:
        try:
            yield d, "No space left on device", None
        finally:
            subprocess.run(["umount", "-l", str(d)], check=False)
        return
    print(f"no tmpfs (uid {os.geteuid()}): a {DISK} byte file-size limit stands in for the full disk")

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (DISK, DISK))

    yield d, "File too large", limit


def test_record_full_disk_stops_with_one_line(node: Node, spawn, small_disk) -> None:  # type: ignore[no-untyped-def]
    """The first failed write ends `ibvs record`: one error line, exit 1, the summary printed,
    no traceback; the part written reads back (salvage)."""
    from ibvs_testing import REPO, ibvs_cmd
    from record_testing import publish_flight, wait_line

    disk, reason, preexec = small_disk
    out = disk / "full.mcap"
    log_path = disk.parent / "record.log"
    env = {**os.environ, "IBVS_ENDPOINT": node.settings.endpoint, "IBVS_ROBOT": node.settings.robot}
    with log_path.open("w") as log_f:
        proc = subprocess.Popen(ibvs_cmd("record", str(out), "--duration", "60", "--images", "all"),
                                stdout=log_f, stderr=subprocess.STDOUT, cwd=REPO, env=env, preexec_fn=preexec)
    spawn.procs.append((proc, log_path))  # stopped by the fixture whatever happens
    wait_line(spawn, proc, "recording ")
    time.sleep(0.3)
    t0 = time.monotonic()
    # random pixels do not compress: 160 x 120 x 200 frames = 3.8 MB for a 2 MiB disk
    frames = 0
    while proc.poll() is None and frames < 2000:
        publish_flight(node, 20, image_px=(160, 120), noise=True)
        frames += 20
    assert proc.wait(20) == 1, spawn.log_of(proc)
    assert time.monotonic() - t0 < 30  # not the --duration
    log = spawn.log_of(proc)
    assert "Traceback" not in log and "internal error" not in log, log
    err = [ln for ln in log.splitlines() if ln.startswith("ibvs: error: ")]
    assert len(err) == 1 and reason in err[0], log
    assert "messages in" in log  # the summary
    rec = read_recording(out)
    assert rec.truncated and len(rec.messages("state")) > 10, rec.counts()
    assert [s.header.seq for s in rec.messages("state")][:20] == list(range(20))
