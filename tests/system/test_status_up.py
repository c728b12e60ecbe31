"""``fleet up``'s live status: with its output a pipe, plain lines on stderr from the
supervisor's progress, the last one the record's; and the run it records is still, float for
float, ``fleet sim``'s (the status only reads)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from syshelp import PAPER, Procs, assert_same_run, try_read

from fleet.record.reader import RecordData

#: seconds a whole paper run may take on a busy 2-core machine (it takes ~4-6 s idle)
RUN_DEADLINE_S = 120.0


@pytest.mark.timeout(180)
def test_up_prints_plain_status_lines_and_records_the_sim_run(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    out = tmp_path / "up.mcap"
    up = procs.fleet("fleet up", "up", PAPER, "--out", out, "--run-id", run_id)
    rc = up.wait(RUN_DEADLINE_S)
    assert rc == 0, up.output()
    rec = try_read(out)
    assert rec is not None, up.output()
    assert_same_run(rec, sim_record(PAPER))
    lines = [ln for ln in up.stderr.splitlines() if ln.startswith("fleet up: t = ")]
    assert len(lines) >= 2, up.output()
    assert "step 0/" in lines[0] and "0/4 at goal, links 6/6 up" in lines[0]
    last = rec.steps[-1]
    assert f"t = {last.t:.2f} s, step {last.k}/" in lines[-1], lines[-1]
    assert "4/4 at goal, links 6/6 up, 0 violations" in lines[-1], lines[-1]
    assert "steps/s" in lines[-1] and "x real time" in lines[-1]
    assert "fleet up: t =" not in up.stdout  # stdout: the report
    assert "\x1b[" not in up.stderr and "\r" not in up.stderr  # no terminal controls
    assert not up.left_over(), f"processes left: {up.left_over()}"


@pytest.mark.timeout(180)
def test_up_quiet_prints_no_status(tmp_path: Path, procs: Procs, run_id: str) -> None:
    out = tmp_path / "up.mcap"
    up = procs.fleet("fleet up", "up", PAPER, "--out", out, "--run-id", run_id, "--quiet")
    assert up.wait(RUN_DEADLINE_S) == 0, up.output()
    assert "fleet up: t =" not in up.stderr + up.stdout, up.output()
