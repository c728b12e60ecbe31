"""Faults on purpose and a lossy radio, through ``fleet up`` (real processes, real signals).

Each lockstep run must be the very run ``fleet sim`` makes of the same scenario: the world
carries out radio faults at their exact step, and asks the launcher for the signals of process
faults and waits until they are sent, so those fall on their exact step too.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from syshelp import (
    CONFIGS,
    LOSSY,
    MEDIUM,
    PAPER,
    WAREHOUSE,
    Procs,
    assert_same_run,
    config_copy,
    events,
    log_tails,
    raw_topic,
    try_read,
)

from fleet.core.config import dumps_toml, load_scenario
from fleet.core.wire import Cmd, decode
from fleet.record.reader import RecordData, iter_messages

RUN_DEADLINE_S = 150.0


def with_faults(dst: Path, *faults: dict[str, Any], **sections: dict[str, Any]) -> Path:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["faults"] = list(faults)
    for name, values in sections.items():
        doc.setdefault(name, {}).update(values)
    dst.write_text(dumps_toml(doc), encoding="utf-8")
    return dst


def up(procs: Procs, config: Path, out: Path, run_id: str, *extra: str) -> tuple[int, str]:
    logs = out.parent / f"{out.stem}-logs"
    p = procs.fleet(
        "fleet up", "up", config, "--out", out, "--run-id", run_id, "--logs", logs, *extra
    )
    rc = p.wait(RUN_DEADLINE_S)
    # every process of the run is gone: the launcher ended them all, the killed one included
    assert p.left_over() == [], p.left_over()
    return rc, f"{p.output()}\n{log_tails(logs)}"


FAULTS: dict[str, tuple[dict[str, Any], int]] = {
    # fault, and fleet up's exit code: 1 when the fault keeps an agent from its goal
    "kill": ({"kind": "kill", "at": 2.0, "agent": 4}, 1),
    "freeze": ({"kind": "freeze", "at": 1.0, "agent": 2, "duration": 0.8}, 0),
    "blackout": ({"kind": "blackout", "at": 1.0, "agent": 3, "duration": 1.5}, 0),
    "partition": (
        {"kind": "partition", "at": 0.5, "duration": 1.5, "groups": [[1, 2], [3, 4]]},
        0,
    ),
}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("kind", list(FAULTS))
def test_a_fault_falls_on_its_step_and_up_equals_sim(
    kind: str,
    tmp_path: Path,
    procs: Procs,
    run_id: str,
    sim_record: Callable[[Path], RecordData],
) -> None:
    fault, want_rc = FAULTS[kind]
    config = with_faults(tmp_path / f"{kind}.toml", fault)
    sc = load_scenario(config)
    out = tmp_path / "up.mcap"
    rc, output = up(procs, config, out, run_id)
    assert rc == want_rc, f"fleet up exited {rc}\n{output}"
    rec = try_read(out)
    assert rec is not None and rec.complete, output
    sim = sim_record(config)
    assert_same_run(rec, sim)
    start = round(fault["at"] / sc.run.dt)
    (f,) = events(rec, "fault")
    assert (f.step, f.cause) == (start, kind)
    assert [(e.step, e.kind, e.agents) for e in rec.events] == [
        (e.step, e.kind, e.agents) for e in sim.events
    ]
    if kind == "kill":
        (lost,) = events(rec, "agent_lost")
        assert (lost.step, lost.agents) == (start, [4]) and "on purpose" in lost.detail
        n4 = rec.ids.index(4)
        assert all(4 in s.stopped and s.cmd[n4][:2] == (0.0, 0.0) for s in rec.steps[start:])
        # the launcher sent a real SIGKILL, and its death was no failure
        assert re.search(r"faults\[0\]: kill agent 4 at step \d+", output), output
        assert "did not kill" not in output
        assert rec.summary is not None and rec.summary.agents_lost == [4]
    elif kind == "freeze":
        end = start + round(fault["duration"] / sc.run.dt)
        n2 = rec.ids.index(2)
        frozen = [s.k for s in rec.steps if 2 in s.stopped]
        assert frozen == list(range(start, end))
        assert all(rec.steps[k].heard[n2] == 0 for k in frozen)  # it used no position
        (missing,) = events(rec, "command_missing")
        assert (missing.step, missing.agents) == (start, [2])
        (over,) = events(rec, "fault_end")
        assert over.step == end
        assert re.search(r"faults\[0\]: stop agent 2", output), output
        assert re.search(r"faults\[0\]: cont agent 2", output), output
        assert events(rec, "agent_lost") == []  # it went on after its thaw
    else:
        drops = events(rec, "link_drop")
        assert drops and all(d.cause == kind for d in drops), drops
        timeout = round(sc.network.neighbour_timeout / sc.run.dt)
        assert all(d.step == start + timeout for d in drops), drops
        cut = {(2, 1)} if kind == "blackout" else set()
        for d in drops:
            pair = (d.agents[0], d.agents[1])
            if kind == "blackout":
                assert 3 in pair
            else:
                assert {pair[0] in (1, 2), pair[1] in (1, 2)} == {True, False}
            assert pair not in cut
        stats = {tuple(s.link): s for s in rec.summary.link_stats or []} if rec.summary else {}
        assert stats and any(s.blocked > 0 for s in stats.values())


@pytest.mark.timeout(240)
def test_the_lossy_scenario_through_up_equals_sim_and_its_loss_is_measured(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    out = tmp_path / "lossy.mcap"
    rc, output = up(procs, LOSSY, out, run_id)
    assert rc == 0, output
    rec = try_read(out)
    assert rec is not None and rec.complete
    sim = sim_record(LOSSY)
    assert_same_run(rec, sim)
    assert rec.summary is not None and sim.summary is not None
    assert rec.summary.link_stats == sim.summary.link_stats
    sc = load_scenario(LOSSY)
    for st in rec.summary.link_stats or []:
        tried = st.delivered + st.lost
        # within 5 standard deviations of the configured loss
        assert abs(st.lost / tried - sc.links.loss) < 5 * math.sqrt(0.2 * 0.8 / tried), st
        # delayed by latency + jitter, so never younger than the latency
        assert st.mean_age is not None and st.mean_age >= sc.links.latency - 1e-12
        assert st.max_age is not None and st.max_age <= sc.network.neighbour_timeout


@pytest.mark.timeout(240)
def test_the_medium_through_up_equals_sim_and_names_the_obstacle_in_the_way(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    """configs/medium.toml: line of sight, path loss with shadowing, duplicates (the medium,
    world/medium.py): a lockstep ``fleet up`` is ``fleet sim``'s run, counts included, and the
    record says which obstacle cut which link."""
    out = tmp_path / "medium.mcap"
    rc, output = up(procs, MEDIUM, out, run_id)
    assert rc == 0, output
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None
    sim = sim_record(MEDIUM)
    assert_same_run(rec, sim)
    assert sim.summary is not None and rec.summary.link_stats == sim.summary.link_stats
    stats = {tuple(st.link): st for st in rec.summary.link_stats or []}
    # the obstacle stands between agent 2 and agents 3 and 4 for a while; copies and SNRs
    assert stats[3, 2].blocked_los > 0 and stats[4, 2].blocked_los > 0, stats
    assert all(st.duplicated > 0 and st.mean_snr_db is not None for st in stats.values())
    for st in stats.values():
        assert st.delivered + st.lost + st.blocked_los == st.sent, st
    drops = [e for e in events(rec, "link_drop") if e.cause == "los"]
    assert {tuple(e.agents) for e in drops} == {(3, 2), (4, 2)}, events(rec, "link_drop")
    assert all("line of sight blocked by obstacles[0]" in e.detail for e in drops)
    assert "line of sight blocked by obstacles[0]" in output  # fleet up's report says so too


@pytest.mark.timeout(240)
def test_the_medium_works_in_real_time(tmp_path: Path, procs: Procs, run_id: str) -> None:
    cfg = config_copy(
        MEDIUM, tmp_path / "medium-rt.toml", run={"horizon": 6.0, "stop_when_done": False}
    )
    out = tmp_path / "medium-rt.mcap"
    rc, output = up(procs, cfg, out, run_id, "--clock", "realtime")
    assert rc in (0, 1), output  # 6 s may be short of the goals
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None, output
    assert rec.config.clock == "realtime"
    stats = {tuple(st.link): st for st in rec.summary.link_stats or []}
    assert stats[4, 2].blocked_los > 0, stats
    assert sum(st.duplicated for st in stats.values()) > 0, stats
    assert any(e.cause == "los" for e in events(rec, "link_drop")), rec.events


def test_the_air_through_up_equals_sim_and_names_collisions(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[..., RecordData]
) -> None:
    """configs/warehouse.toml, 8 s: 30 radios on a 250 kbit/s ALOHA air among shelves (the
    air, world/air.py; the medium, world/medium.py). A lockstep ``fleet up`` is ``fleet sim``'s
    run, counts included; each message sent is delivered or lost for one named cause; and the
    record says which links went silent for collisions, and which for a shelf."""
    cfg = config_copy(WAREHOUSE, tmp_path / "warehouse.toml", run={"horizon": 8.0})
    out = tmp_path / "warehouse.mcap"
    rc, output = up(procs, cfg, out, run_id)
    assert rc in (0, 1), output  # 8 s is short of the goals
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None
    # the scalar engine: the world's radio is its code (world/radio.py, world/air.py); the
    # fast engine's air equals it in tests/fleet/test_fastsim.py, and compiling its loop
    # cold is not this test's subject
    sim = sim_record(cfg, "scalar")
    assert_same_run(rec, sim)
    assert sim.summary is not None and rec.summary.link_stats == sim.summary.link_stats
    stats = rec.summary.link_stats or []
    for st in stats:
        parts = st.delivered + st.lost + st.blocked_los + st.collided + st.corrupted
        assert st.sent - 2 <= parts <= st.sent, st  # the last step's may still be in flight
        assert (st.mean_delay is not None and st.mean_delay >= 0.0) == (st.delivered > 0)
    assert sum(st.collided for st in stats) > sum(st.delivered for st in stats)  # 1.09 x
    assert sum(st.blocked_los for st in stats) > 0
    drops = events(rec, "link_drop")
    collided = [e for e in drops if e.cause == "collided"]
    assert collided and all("collided on the air" in e.detail for e in collided)
    assert any(e.cause == "los" for e in drops)
    assert "collided on the air" in output


def test_a_replayed_trace_through_up_equals_sim(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    """A link trace (a CSV next to the scenario: link 3 <- 2 lost from 1 s to 3 s, then 80 ms
    late) replays the same in every process of a lockstep ``fleet up`` as in ``fleet sim``,
    and the record holds its rows."""
    (tmp_path / "trace.csv").write_text(
        "t,i,j,latency,loss\n1.0,3,2,,1.0\n3.0,3,2,0.08,0.0\n", encoding="utf-8"
    )
    cfg = config_copy(PAPER, tmp_path / "traced.toml", links={"trace": "trace.csv"})
    out = tmp_path / "traced.mcap"
    rc, output = up(procs, cfg, out, run_id)
    assert rc == 0, output
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None
    sim = sim_record(cfg)
    assert_same_run(rec, sim)
    assert sim.summary is not None and rec.summary.link_stats == sim.summary.link_stats
    assert [r.t for r in rec.scenario.links.trace] == [1.0, 3.0]
    stats = {tuple(st.link): st for st in rec.summary.link_stats or []}
    assert stats[3, 2].lost == 200  # 2 s at 100 Hz
    assert stats[3, 2].max_age is not None and stats[3, 2].max_age >= 0.5  # stale by then
    assert stats[4, 2].lost == 0


def test_skewed_clocks_through_up_equal_sim_and_blind_an_agent_whose_clock_is_ahead(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    """Agent 3's clock is 0.6 s ahead (every position it gets looks older than the 0.5 s
    neighbour_timeout: it uses none), agent 4's drifts 3000 ppm and starts 50 ms behind. A
    lockstep ``fleet up`` is ``fleet sim``'s run; 3 reports no neighbour at any step."""
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    by = {a["id"]: a for a in doc["agents"]}
    by[3]["clock_offset"] = 0.6
    by[4]["clock_offset"] = -0.05
    by[4]["clock_drift_ppm"] = 3000.0
    doc["run"]["horizon"] = 5.0
    cfg = tmp_path / "skewed.toml"
    cfg.write_text(dumps_toml(doc), encoding="utf-8")
    out = tmp_path / "skewed.mcap"
    rc, output = up(procs, cfg, out, run_id)
    assert rc in (0, 1), output
    rec = try_read(out)
    assert rec is not None and rec.complete
    assert_same_run(rec, sim_record(cfg))
    ids = list(rec.config.layout.ids)
    three, four = ids.index(3), ids.index(4)
    assert all(not st.heard[three] for st in rec.steps)
    assert any(st.heard[four] for st in rec.steps)


def test_a_mixed_fleet_through_up_equals_sim(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    """configs/paper.toml with agents 2 and 4 differential-drive GRITSbots (0.2 m/s at most,
    world/robots.py): a lockstep ``fleet up`` is ``fleet sim``'s run, and those two are
    slowed to their wheels' limit while 1 and 3 move as the paper's unicycles."""
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    for a in doc["agents"]:
        if a["id"] in (2, 4):
            a["model"] = "diff_drive"
    doc["run"]["horizon"] = 4.0
    cfg = tmp_path / "mixed.toml"
    cfg.write_text(dumps_toml(doc), encoding="utf-8")
    out = tmp_path / "mixed.mcap"
    rc, output = up(procs, cfg, out, run_id)
    assert rc in (0, 1), output  # the GRITSbots are too slow for 4 s
    rec = try_read(out)
    assert rec is not None and rec.complete
    assert_same_run(rec, sim_record(cfg))
    ids = list(rec.config.layout.ids)
    dt = rec.scenario.run.dt
    for i in ids:
        a = ids.index(i)
        xs, ys = rec.steps.x[:, a], rec.steps.y[:, a]
        fastest = float(max(((xs[1:] - xs[:-1]) ** 2 + (ys[1:] - ys[:-1]) ** 2) ** 0.5)) / dt
        if i in (2, 4):
            assert fastest <= 0.2 * (1 + 1e-9), (i, fastest)
        else:
            assert fastest > 0.3, (i, fastest)  # the paper's law asks for more


def test_every_robot_model_under_cbf_qp_through_up_equals_sim(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    """configs/mixed.toml under law = "cbf_qp" with agent 2 a point mass (double_integrator,
    commanded by its acceleration) and agent 4's wheels ramped (wheel_accel_max): a lockstep
    ``fleet up`` is ``fleet sim``'s run, float for float, and the point mass never goes past
    its accel_max or its speed_max."""
    doc = tomllib.loads((CONFIGS / "mixed.toml").read_text(encoding="utf-8"))
    doc["controller"]["law"] = "cbf_qp"
    doc["agents"][1].update(model="double_integrator", accel_max=1.5, speed_max=0.8)
    doc["agents"][3]["wheel_accel_max"] = 40.0
    doc["run"]["horizon"] = 6.0
    cfg = tmp_path / "models.toml"
    cfg.write_text(dumps_toml(doc), encoding="utf-8")
    out = tmp_path / "models.mcap"
    rc, output = up(procs, cfg, out, run_id)
    assert rc in (0, 1), output
    rec = try_read(out)
    assert rec is not None and rec.complete
    assert_same_run(rec, sim_record(cfg))
    a = list(rec.config.layout.ids).index(2)
    dt = rec.scenario.run.dt
    vx = (rec.steps.x[1:, a] - rec.steps.x[:-1, a]) / dt
    vy = (rec.steps.y[1:, a] - rec.steps.y[:-1, a]) / dt
    speed = (vx**2 + vy**2) ** 0.5
    assert 0.7 < float(speed.max()) <= 0.8 * (1 + 1e-9)  # it gets up to its top speed
    # the mean velocity of a step moves by at most accel_max dt from one step to the next
    dv = ((vx[1:] - vx[:-1]) ** 2 + (vy[1:] - vy[:-1]) ** 2) ** 0.5
    assert float(dv.max()) <= 1.5 * dt * (1 + 1e-9)


@pytest.mark.timeout(240)
def test_the_air_works_in_real_time(tmp_path: Path, procs: Procs, run_id: str) -> None:
    """The warehouse's 30 radios in real time, 4 s: broadcasts wait, collide and arrive at
    their own wall-clock time."""
    cfg = config_copy(
        WAREHOUSE, tmp_path / "warehouse-rt.toml", run={"horizon": 4.0, "stop_when_done": False}
    )
    out = tmp_path / "warehouse-rt.mcap"
    rc, output = up(procs, cfg, out, run_id, "--clock", "realtime")
    assert rc in (0, 1), output
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None, output
    assert rec.config.clock == "realtime"
    stats = rec.summary.link_stats or []
    assert sum(st.collided for st in stats) > 0 and sum(st.delivered for st in stats) > 0
    assert all(st.mean_delay is not None for st in stats if st.delivered)
    assert any(e.cause == "collided" for e in events(rec, "link_drop")), output


@pytest.mark.timeout(240)
def test_a_realtime_kill_is_a_real_sigkill_and_no_failure(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    config = with_faults(
        tmp_path / "rt-kill.toml",
        {"kind": "kill", "at": 1.0, "agent": 3},
        run={"horizon": 3.0},
    )
    out = tmp_path / "rt.mcap"
    rc, output = up(procs, config, out, run_id, "--clock", "realtime")
    assert rc == 1, output  # agent 3 never reaches its goal; nothing else went wrong
    rec = try_read(out)
    assert rec is not None and rec.complete
    (lost,) = events(rec, "agent_lost")
    assert lost.agents == [3] and "on purpose" in lost.detail
    assert abs(lost.step - 100) <= 1
    assert "did not kill" not in output


@pytest.mark.timeout(240)
def test_realtime_delays_are_exact_wall_clock_delays(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    """A 53 ms latency is 5 steps of 10 ms in lockstep and ``fleet sim`` (rounded), but on the
    wall clock it is 53 ms: a position sent at step k arrives 3 ms after step k + 5's
    observation went out, so the world delivers it between steps, in an observation of its own
    (a top-up of step k + 5), and an agent answering at once uses it first at step k + 6.

    What holds whatever the machine's load: the top-ups exist (in lockstep there are none:
    one observation a step), and no position is ever used younger than its delay allows. How
    many are used at exactly 6 steps depends on how fast the agents answer: that share is
    ``bench/realtime_delay.py``'s to measure, not a test's."""
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["run"]["horizon"] = 3.0
    doc["links"] = {"latency": 0.053}
    doc["network"]["control_rate"] = 1000.0  # agents answer each observation as it comes
    config = tmp_path / "late.toml"
    config.write_text(dumps_toml(doc), encoding="utf-8")
    out = tmp_path / "rt.mcap"
    rc, output = up(procs, config, out, run_id, "--clock", "realtime")
    assert rc in (0, 1), output
    rec = try_read(out)
    assert rec is not None and rec.complete
    n4 = rec.ids.index(4)
    # every age agent 4 used, as its commands on the wire say (the record keeps the oldest)
    cmd4 = raw_topic(run_id, "agent/4/cmd")
    cmds = [c for t, m in iter_messages(out) if t == cmd4 for c in [decode(m.data)]]
    ages = [a for c in cmds if isinstance(c, Cmd) and c.k >= 20 for a in c.age_steps]
    assert ages, "agent 4 used no position"
    assert max(ages) == max(s.oldest[n4] for s in rec.steps[20:])
    assert min(ages) >= 5, sorted(set(ages))
    # the delayed positions came between the steps: agent 4 got more observations than steps
    # (each step's own, the End, and the top-ups)
    obs4 = rec.raw_counts[raw_topic(run_id, "agent/4/obs")]
    assert obs4 > len(rec.steps) + 1, (obs4, len(rec.steps))
    sim = sim_run(config)
    assert {s.oldest[n4] for s in sim.steps[20:]} == {5}


def sim_run(config: Path) -> RecordData:
    from fleet.record import viewer_sinks
    from fleet.record.keeping import KeepingRecorder
    from fleet.record.reader import read_record
    from fleet.sim import run_sim

    sc = load_scenario(config)
    out = config.with_suffix(".sim.mcap")
    with KeepingRecorder(out, sc, mode="sim", sinks=viewer_sinks(sc)) as rec:
        res = run_sim(sc, rec)
        rec.finish(reason=res.reason)
    return read_record(out)
