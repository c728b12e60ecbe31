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
from fleet.record.reader import RecordData

FLEET50 = CONFIGS / "fleet50.toml"
FLEET100 = CONFIGS / "fleet100.toml"
#: starting 100 Python processes on two cores takes a while; the runs themselves are short
RUN_DEADLINE_S = 400.0


def run_big(
    tmp_path: Path, procs: Procs, run_id: str, config: Path, n: int, horizon: float
) -> tuple[Path, RecordData]:
    """``fleet up`` on a copy of ``config`` cut to ``horizon``: a complete record, every step,
    exit 0 or 1 (goals are not reached in so short a run), nothing left running."""
    cfg = config_copy(
        config, tmp_path / "big.toml", run={"horizon": horizon, "stop_when_done": False}
    )
    sc = load_scenario(cfg)
    assert len(sc.agents) == n
    out = tmp_path / "big.mcap"
    up = procs.fleet("fleet up", "up", cfg, "--out", out, "--run-id", run_id, "--quiet")
    rc = up.wait(RUN_DEADLINE_S)
    rec = try_read(out)
    assert rec is not None, up.output()
    assert rc in (0, 1), f"fleet up exited {rc}\n{up.output()}"
    assert rec.complete and [s.k for s in rec.steps] == list(range(sc.steps + 1))
    assert rec.summary is not None and rec.summary.world_k == sc.steps
    assert not up.left_over(), f"processes left: {up.left_over()}"
    return cfg, rec


@pytest.mark.timeout(600)
def test_fifty_agent_processes_make_the_same_run_as_sim(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    cfg, rec = run_big(tmp_path, procs, run_id, FLEET50, 50, 2.0)
    assert_same_run(rec, sim_record(cfg))
    # O(N) wire: one observation per agent and step (and the End), whoever hears whom
    obs = [n for t, n in rec.raw_counts.items() if t.endswith("/obs")]
    assert obs == [len(rec.steps) + 1] * 50, obs


@pytest.mark.timeout(900)
def test_a_hundred_agent_processes_complete_a_run(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    _cfg, rec = run_big(tmp_path, procs, run_id, FLEET100, 100, 1.0)
    # every agent answered every step: none was stopped for a missing command
    assert all(s.stopped == [] for s in rec.steps), [s.stopped for s in rec.steps if s.stopped]
