"""The in-process run: deterministic, and each agent hears exactly what the radio allows."""

from __future__ import annotations

import math
from pathlib import Path

from fleet.core.config import Scenario, load_scenario, loads_scenario
from fleet.core.wire import Step
from fleet.record import open_recorder
from fleet.record.reader import read_record
from fleet.sim import run_sim

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"
OUT_OF_RANGE = ROOT / "configs" / "out_of_range.toml"


def _record(sc: Scenario, path: Path) -> list[Step]:
    with open_recorder(path, sc) as rec:
        run_sim(sc, rec)
    return read_record(path).steps


def _noisy(seed: int) -> Scenario:
    text = PAPER.read_text(encoding="utf-8")
    text = text.replace("seed = 0", f"seed = {seed}").replace("horizon = 60.0", "horizon = 2.0")
    return loads_scenario(text + "\n[sensing]\nposition_noise = 0.01\n")


def test_the_same_config_and_seed_give_the_same_record(tmp_path: Path) -> None:
    sc = load_scenario(PAPER)
    assert _record(sc, tmp_path / "a.mcap") == _record(sc, tmp_path / "b.mcap")
    a = _record(_noisy(7), tmp_path / "c.mcap")
    assert a == _record(_noisy(7), tmp_path / "d.mcap")
    # the seed is what the noise comes from: another seed, another run
    assert a != _record(_noisy(8), tmp_path / "e.mcap")


def test_each_agent_uses_its_list_in_range_and_holds_a_lost_one_for_the_timeout(
    tmp_path: Path,
) -> None:
    sc = load_scenario(OUT_OF_RANGE)
    steps = _record(sc, tmp_path / "oor.mcap")
    ids = list(sc.ids)
    wireless = 2.0 * sc.region.R0
    timeout = sc.network.neighbour_timeout
    last_in_range: dict[tuple[int, int], float] = {}
    dropped = held = False
    for s in steps:
        for n, i in enumerate(ids):
            expect: list[int] = []
            ages: list[int] = []
            for j in sc.hears(i):
                m = ids.index(j)
                d = math.hypot(s.x[n] - s.x[m], s.y[n] - s.y[m])
                if d < wireless:
                    last_in_range[i, j] = s.t
                else:
                    dropped = True
                seen = last_in_range.get((i, j))
                if seen is not None and s.t - seen <= timeout:
                    expect.append(j)
                    ages.append(round((s.t - seen) / sc.run.dt))
                    held = held or s.t > seen
            # out of range, a neighbour's last position is used until it is timeout old: the
            # record keeps how many were used and the oldest one's age
            assert s.heard[n] == len(expect)
            assert s.oldest[n] == (max(ages) if ages else -1)
        assert s.stopped == [] and len(s.cmd) == len(ids)
    assert dropped, "the scenario must actually take a neighbour out of range"
    assert held, "and an agent must have used a position it no longer receives"


def test_a_run_stops_when_every_agent_is_within_tolerance() -> None:
    sc = load_scenario(PAPER)
    res = run_sim(sc)
    assert res.reason == "all_reached" and res.ok
    assert all(e <= sc.run.goal_tolerance for e in res.final_errors)
    assert res.steps < sc.steps
    full = loads_scenario(
        PAPER.read_text(encoding="utf-8")
        .replace("stop_when_done = true", "stop_when_done = false")
        .replace("horizon = 60.0", "horizon = 20.0")
    )
    res = run_sim(full)
    assert res.reason == "horizon" and res.steps == full.steps + 1
