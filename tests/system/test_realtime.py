"""The realtime clock: the world steps on the wall clock, agents run their own loops, the world
applies each agent's latest command (zero-order hold), and the record shows the real-time
factor and the late commands. Nothing here asserts on how fast anything ran."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from syshelp import PAPER, Procs, config_copy, events, log_tails

from fleet.core.config import load_scenario
from fleet.record.reader import read_record

HORIZON_S = 3.0


@pytest.mark.timeout(120)
def test_a_realtime_run_steps_on_the_clock_and_records_rtf_and_late(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    cfg = config_copy(
        PAPER, tmp_path / "rt.toml", run={"horizon": HORIZON_S, "stop_when_done": False}
    )
    sc = load_scenario(cfg)
    out, logs = tmp_path / "rt.mcap", tmp_path / "logs"
    up = procs.fleet(
        "fleet up",
        "up",
        cfg,
        "--clock",
        "realtime",
        "--out",
        out,
        "--run-id",
        run_id,
        "--logs",
        logs,
        "--quiet",
    )
    rc = up.wait(90.0)
    # the agents are still on their way at 3 s: a missed goal (1), not a failure (3)
    assert rc == 1, f"fleet up exited {rc}\n{up.output()}\n{log_tails(logs)}"
    rec = read_record(out)
    assert rec.complete and rec.config.clock == "realtime"
    steps = rec.steps
    assert [s.k for s in steps] == list(range(sc.steps + 1)), "a step is missing"
    # every realtime step carries the real-time factor and the late count
    assert all(s.rtf is not None and s.late is not None for s in steps)
    assert all(s.rtf is not None and math.isfinite(s.rtf) and s.rtf >= 0.0 for s in steps)
    assert (steps[-1].rtf or 0.0) > 0.0
    lates = [s.late or 0 for s in steps]
    assert lates == sorted(lates), "late is a running count"
    assert rec.summary is not None and rec.summary.late == lates[-1]
    # zero-order hold: every agent was driven (its command applied) on some steps, and moved;
    # how many steps depends on the machine's load, so no share is asserted
    for n, i in enumerate(sc.ids):
        driven = [s.k for s in steps if i not in s.stopped and s.cmd[n].u > 0.0]
        assert driven, f"agent {i} was never driven"
    start, end = steps[0], steps[-1]
    for n in range(len(sc.ids)):
        assert math.hypot(end.x[n] - start.x[n], end.y[n] - start.y[n]) > 0.0
    # a stopped agent is recorded with u = omega = 0 for that step
    for s in steps:
        for i in s.stopped:
            n = sc.ids.index(i)
            assert s.cmd[n].u == 0.0 and s.cmd[n].omega == 0.0
    assert not events(rec, "violation")
    assert not events(rec, "agent_lost")
