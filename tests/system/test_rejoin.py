"""Out of touch, and back, through ``fleet up`` in real time (real processes, real signals).

* ``configs/hiccups.toml`` (a lossy radio, a partition, a freeze as long as the lease, a kill):
  a realtime ``fleet up`` brings the same agents to their goals as ``fleet sim`` and a lockstep
  ``fleet up`` (1, 2 and 3; agent 4 is killed), and only the killed agent is lost.
* An agent frozen (SIGSTOP) for three times its lease, then thawed (SIGCONT), in real time: its
  session drops and Zenoh's client reconnects it by itself; the world takes it back
  (``agent_rejoined``), it is driven again and reaches its goal, as in lockstep, and no one is
  lost.

What the realtime runs cannot promise is the step of anything: the machine's load moves the wall
clock under them. So these tests compare outcomes (who reached its goal, who was lost), never
times.
"""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest
from syshelp import CONFIGS, PAPER, Procs, events, log_tails, try_read

from fleet.core.config import dumps_toml, load_scenario
from fleet.record.reader import RecordData

HICCUPS = CONFIGS / "hiccups.toml"
RUN_DEADLINE_S = 200.0
#: the realtime freeze: agent 2, three leases long (configs/paper.toml's lease is 1 s)
FREEZE_AT_S, FREEZE_S = 1.0, 3.0


def up(
    procs: Procs, config: Path, out: Path, run_id: str, *extra: str
) -> tuple[int, RecordData, str]:
    logs = out.parent / f"{out.stem}-logs"
    p = procs.fleet(
        "fleet up", "up", config, "--out", out, "--run-id", run_id, "--logs", logs, *extra
    )
    rc = p.wait(RUN_DEADLINE_S)
    assert p.left_over() == [], p.left_over()  # the launcher ended all it started
    output = f"{p.output()}\n{log_tails(logs, 30)}"
    rec = try_read(out)
    assert rec is not None and rec.complete, output
    assert rec.summary is not None and rec.summary.world_k is not None, output
    # every step the world ran is in the record: no stall, no gap
    assert [s.k for s in rec.steps] == list(range(rec.summary.world_k + 1)), output
    assert rec.summary.missing_steps is None, output
    return rc, rec, output


def reached(rec: RecordData) -> set[int]:
    return {e.agents[0] for e in events(rec, "goal_reached")}


def lost(rec: RecordData) -> set[int]:
    return {e.agents[0] for e in events(rec, "agent_lost")}


@pytest.mark.timeout(400)
def test_the_hiccups_scenario_reaches_the_same_goals_in_real_time_as_in_lockstep(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    sim = sim_record(HICCUPS)
    rc_ls, lockstep, out_ls = up(procs, HICCUPS, tmp_path / "lockstep.mcap", f"{run_id}-ls")
    rc_rt, realtime, out_rt = up(
        procs, HICCUPS, tmp_path / "realtime.mcap", f"{run_id}-rt", "--clock", "realtime"
    )
    assert reached(sim) == {1, 2, 3} and lost(sim) == {4}  # the scenario, as fleet sim runs it
    assert (reached(lockstep), lost(lockstep)) == ({1, 2, 3}, {4}), out_ls
    assert (reached(realtime), lost(realtime)) == ({1, 2, 3}, {4}), out_rt
    # agent 4 missed its goal, killed on purpose: a plain goal miss (1), nothing failed (3)
    assert (rc_ls, rc_rt) == (1, 1), f"{out_ls}\n{out_rt}"
    (kill,) = events(realtime, "agent_lost")
    assert "killed on purpose" in kill.detail
    assert realtime.config.clock == "realtime" and lockstep.config.clock == "lockstep"
    # agent 2's hang was a hang: its commands came again after the thaw
    thaw = round(7.0 / realtime.scenario.run.dt)
    assert any(2 not in s.stopped for s in realtime.steps[thaw:]), out_rt


def frozen_scenario(dst: Path) -> Path:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["faults"] = [{"kind": "freeze", "agent": 2, "at": FREEZE_AT_S, "duration": FREEZE_S}]
    dst.write_text(dumps_toml(doc), encoding="utf-8")
    return dst


@pytest.mark.timeout(400)
def test_an_agent_frozen_past_its_lease_rejoins_in_real_time_and_reaches_its_goal(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    config = frozen_scenario(tmp_path / "frozen.toml")
    sc = load_scenario(config)
    assert sc.network.lease_ms < FREEZE_S * 1000  # long enough for its session to drop
    sim = sim_record(config)
    rc_ls, lockstep, out_ls = up(procs, config, tmp_path / "lockstep.mcap", f"{run_id}-ls")
    rc, rec, output = up(
        procs, config, tmp_path / "realtime.mcap", f"{run_id}-rt", "--clock", "realtime"
    )
    assert reached(sim) == reached(lockstep) == reached(rec) == set(sc.ids), output
    assert (rc_ls, rc) == (0, 0), f"{out_ls}\n{output}"
    assert lost(rec) == set() and rec.summary is not None and rec.summary.agents_lost == []
    # its session dropped while it was frozen (its token went), and it came back
    (back,) = events(rec, "agent_rejoined")
    assert back.agents == [2], rec.events
    away = [s.k for s in rec.steps if 2 in s.away]
    start = round(FREEZE_AT_S / sc.run.dt)
    thaw = start + round(FREEZE_S / sc.run.dt)
    assert away and start < away[0] < thaw and back.step == away[-1] + 1, (away[:3], back)
    # frozen from the start of the freeze, then driven again once back
    assert all(2 in s.stopped for s in rec.steps[start + 1 : thaw])
    assert any(2 not in s.stopped for s in rec.steps[back.step :]), output
    # the gap shows in its links' counts: positions to and from it were not sent meanwhile
    stats = {tuple(st.link): st for st in rec.summary.link_stats or []}
    assert stats[(2, 1)].blocked >= thaw - start - 1, stats[(2, 1)]
    assert "agent 2 is back after" in output and "stopped for good" not in output
