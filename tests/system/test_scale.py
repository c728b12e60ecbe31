"""Big fleets through ``fleet up``: 50 agent processes that make the very run ``fleet sim``
makes, and 100 agent processes that complete a run.

Each agent is its own OS process, a Zenoh client of the world (the hub); the world sends each
one observation a step, so the wire carries O(N) messages a step whoever hears whom. Short
horizons keep the runs to seconds once every process is up.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from syshelp import CONFIGS, Procs, assert_same_run, config_copy, try_read

from fleet.core.config import load_scenario
from fleet.core.record import RecordData

FLEET50 = CONFIGS / "fleet50.toml"
FLEET100 = CONFIGS / "fleet100.toml"
#: starting 100 Python processes on two cores takes a while; the runs themselves are short
RUN_DEADLINE_S = 400.0


@pytest.mark.timeout(600)
def test_fifty_agent_processes_make_the_same_run_as_sim(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    cfg = config_copy(
        FLEET50, tmp_path / "f50.toml", run={"horizon": 2.0, "stop_when_done": False}
    )
    sc = load_scenario(cfg)
    assert len(sc.agents) == 50
    out = tmp_path / "f50.mcap"
    up = procs.fleet("fleet up", "up", cfg, "--out", out, "--run-id", run_id, "--quiet")
    rc = up.wait(RUN_DEADLINE_S)
    rec = try_read(out)
    assert rec is not None, up.output()
    assert rc in (0, 1), f"fleet up exited {rc}\n{up.output()}"  # 1: goals not reached in 2 s
    assert rec.complete and len(rec.steps) == sc.steps + 1
    assert_same_run(rec, sim_record(cfg))
    # O(N) wire: one observation per agent and step (and the End), whoever hears whom
    obs = [n for t, n in rec.raw_counts.items() if t.endswith("/obs")]
    assert obs == [sc.steps + 2] * 50, obs
    assert not up.left_over(), f"processes left: {up.left_over()}"


@pytest.mark.timeout(900)
def test_a_hundred_agent_processes_complete_a_run(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    cfg = config_copy(
        FLEET100, tmp_path / "f100.toml", run={"horizon": 1.0, "stop_when_done": False}
    )
    sc = load_scenario(cfg)
    assert len(sc.agents) == 100
    out = tmp_path / "f100.mcap"
    up = procs.fleet("fleet up", "up", cfg, "--out", out, "--run-id", run_id, "--quiet")
    rc = up.wait(RUN_DEADLINE_S)
    rec = try_read(out)
    assert rec is not None, up.output()
    assert rc in (0, 1), f"fleet up exited {rc}\n{up.output()}"
    assert rec.complete and [s.k for s in rec.steps] == list(range(sc.steps + 1))
    assert rec.summary is not None and rec.summary.world_k == sc.steps
    # every agent answered every step: none was stopped for a missing command
    assert all(s.stopped == [] for s in rec.steps), [s.stopped for s in rec.steps if s.stopped]
    assert not up.left_over(), f"processes left: {up.left_over()}"
