"""The fault schedule (fleet.core.faults): steps, kinds, cuts and the launcher's actions."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from fleet.core.config import parse_scenario
from fleet.core.faults import Action, FaultSchedule, to_steps

ROOT = Path(__file__).resolve().parents[3]


def schedule(*faults: dict[str, Any]) -> FaultSchedule:
    doc = tomllib.loads((ROOT / "configs" / "paper.toml").read_text(encoding="utf-8"))
    doc["faults"] = list(faults)
    return FaultSchedule.for_scenario(parse_scenario(doc))


def test_times_round_to_the_nearest_step() -> None:
    assert [to_steps(t, 0.01) for t in (0.0, 0.004, 0.006, 1.0, 0.29)] == [0, 0, 1, 100, 29]


def test_kill_is_for_good_and_freeze_lasts_its_duration() -> None:
    s = schedule(
        {"kind": "kill", "at": 1.0, "agent": 4},
        {"kind": "freeze", "at": 0.5, "agent": 2, "duration": 0.2},
    )
    assert s.dead(99) == set() and s.dead(100) == {4} and s.dead(10**6) == {4}
    assert s.frozen(49) == set() and s.frozen(50) == {2} and s.frozen(69) == {2}
    assert s.frozen(70) == set()
    assert s.actions(50) == [Action(1, "stop", 2)]
    assert s.actions(70) == [Action(1, "cont", 2)]
    assert s.actions(100) == [Action(0, "kill", 4)]
    assert s.actions(51) == []
    # a killed or frozen agent's radio is off both ways
    assert s.cut(100, 1, 4) is not None and s.cut(100, 4, 1) is not None
    assert s.cut(60, 3, 2) is not None and s.cut(70, 3, 2) is None
    assert s.silent(60) == {2} and s.silent(100) == {4}


def test_blackout_and_partition_cut_links_while_on() -> None:
    s = schedule(
        {"kind": "blackout", "at": 0.1, "agent": 3, "duration": 0.1},
        {"kind": "partition", "at": 1.0, "duration": 0.5, "groups": [[1, 2], [3]]},
    )
    assert s.cut(10, 4, 3) is not None and s.cut(10, 3, 1) is not None
    assert s.cut(10, 4, 2) is None and s.cut(20, 4, 3) is None
    f = s.cut(100, 3, 1)
    assert f is not None and f.kind == "partition"
    assert s.cut(100, 2, 1) is None  # the same group
    assert s.cut(100, 4, 1) is None  # agent 4 is in no group: unaffected
    assert s.actions(10) == []  # radio faults need no signal
    assert s.changes_at(10) and s.changes_at(20) and s.changes_at(150) and not s.changes_at(11)
