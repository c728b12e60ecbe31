"""``fleet sim`` over a lossy radio and with faults: what the record and the report say."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from fleet.core.config import Scenario, load_scenario, parse_scenario
from fleet.core.control import STOP
from fleet.core.wire import Hearing, Summary
from fleet.record import viewer_sinks
from fleet.record.keeping import KeepingRecorder
from fleet.record.reader import RecordData, read_record
from fleet.report import summarize
from fleet.sim import run_sim

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def record(sc: Scenario, path: Path) -> RecordData:
    with KeepingRecorder(path, sc, mode="sim", sinks=viewer_sinks(sc)) as rec:
        res = run_sim(sc, rec)
        rec.finish(Summary(steps=rec.steps, reason=res.reason, link_stats=res.link_stats))
    return read_record(path)


def paper(**top: Any) -> Scenario:
    doc = tomllib.loads((CONFIGS / "paper.toml").read_text(encoding="utf-8"))
    doc.update(top)
    return parse_scenario(doc)


def test_lost_messages_make_a_collision_whose_event_names_the_silent_link(
    tmp_path: Path,
) -> None:
    sc = load_scenario(CONFIGS / "lossy_collision.toml")
    rec = record(sc, tmp_path / "lc.mcap")
    (v,) = [e for e in rec.events if e.kind == "violation"]
    assert v.agents == [1, 2] and v.data == "missing"
    assert v.hearing is not None
    h21 = next(h for h in v.hearing if (h.hearer, h.heard) == (2, 1))
    assert h21 == Hearing(2, 1, True, True, False, None)  # in range, nothing usable of 1
    h12 = next(h for h in v.hearing if (h.hearer, h.heard) == (1, 2))
    assert not h12.allowed and h12.in_range  # the leader may not hear anyone
    assert "2 had no position of 1 (in range, messages lost)" in v.detail
    # it had lost 1 for neighbour_timeout: a link_drop of cause "loss" before the violation
    drops = [e for e in rec.events if e.kind == "link_drop" and e.step <= v.step]
    assert drops and drops[-1].cause == "loss" and drops[-1].agents == [2, 1]
    rep = summarize(rec)
    assert rep["violations_by_data"] == {"missing": 1}
    # the same scenario over a perfect radio passes clear
    doc = tomllib.loads((CONFIGS / "lossy_collision.toml").read_text(encoding="utf-8"))
    del doc["links"]
    clean = run_sim(parse_scenario(doc))
    assert clean.monitor.counts["violation"] == 0 and clean.monitor.min_c_agents > 0


def test_link_stats_measure_the_configured_loss(tmp_path: Path) -> None:
    sc = load_scenario(CONFIGS / "lossy.toml")
    rep = summarize(record(sc, tmp_path / "lossy.mcap"))
    stats = rep["link_stats"]
    assert [tuple(s["link"]) for s in stats] == list(sc.hearing_pairs())
    for s in stats:
        tried = s["delivered"] + s["lost"]
        assert s["sent"] >= tried  # the rest was in flight at the end
        assert abs(s["loss_rate"] - 0.2) < 5 * math.sqrt(0.16 / tried), s
        assert sc.links.latency <= s["mean_age"] <= s["max_age"] <= sc.network.neighbour_timeout


def test_a_killed_agent_stops_for_good_and_is_lost(tmp_path: Path) -> None:
    sc = paper(faults=[{"kind": "kill", "at": 1.0, "agent": 3}])
    rec = record(sc, tmp_path / "kill.mcap")
    n3 = rec.ids.index(3)
    before, after = rec.steps[99], rec.steps[100:]
    assert 3 not in before.stopped
    assert all(3 in s.stopped and s.cmd[n3] == STOP and s.heard[n3] == 0 for s in after)
    assert all((s.x[n3], s.y[n3]) == (after[0].x[n3], after[0].y[n3]) for s in after)
    lost = [e for e in rec.events if e.kind == "agent_lost"]
    assert [(e.step, e.agents) for e in lost] == [(100, [3])]
    # nobody hears it once its last position is neighbour_timeout old
    n4 = rec.ids.index(4)
    # (it hears 1, 2 and 3: the record keeps how many it used, and the oldest one's age)
    assert rec.steps[149].heard[n4] == 3 and rec.steps[151].heard[n4] == 2
    assert rec.steps[149].oldest[n4] == 50 and rec.steps[151].oldest[n4] == 0
    assert rec.summary is not None and rec.summary.link_stats is not None
    blocked = {tuple(s.link): s.blocked for s in rec.summary.link_stats}
    assert blocked[4, 3] == len(rec.steps) - 100 and blocked[2, 1] == 0


def test_a_frozen_agent_sends_nothing_for_its_duration_then_goes_on(tmp_path: Path) -> None:
    sc = paper(faults=[{"kind": "freeze", "at": 1.0, "agent": 2, "duration": 0.5}])
    rec = record(sc, tmp_path / "freeze.mcap")
    assert [s.k for s in rec.steps if 2 in s.stopped] == list(range(100, 150))
    kinds = [(e.step, e.kind) for e in rec.events if e.agents == [2]]
    assert (100, "fault") in kinds and (100, "command_missing") in kinds
    assert (150, "fault_end") in kinds
    assert summarize(rec)["ok"]  # it still reaches its goal


def test_a_partition_drops_the_links_across_it_with_that_cause(tmp_path: Path) -> None:
    sc = paper(
        faults=[{"kind": "partition", "at": 1.0, "duration": 1.0, "groups": [[1, 2], [3, 4]]}]
    )
    rec = record(sc, tmp_path / "part.mcap")
    drops = [e for e in rec.events if e.kind == "link_drop"]
    assert {tuple(e.agents) for e in drops} == {(3, 1), (3, 2), (4, 1), (4, 2)}
    assert all(e.cause == "partition" and e.step == 150 for e in drops)
    restored = [e for e in rec.events if e.kind == "link_restored"]
    assert {tuple(e.agents) for e in restored} == {(3, 1), (3, 2), (4, 1), (4, 2)}
    assert all(e.step == 200 for e in restored)
