"""The emulated radio (world/radio.py): loss, bursts, distance, delay, jitter and streams."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import pytest

from agent.memory import NeighbourMemory
from fleet.core.config import Scenario, parse_scenario
from fleet.core.faults import FaultSchedule
from fleet.core.geometry import RangeFilter
from world.radio import Radio, link_stream

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"


def scenario(links: dict[str, Any] | None = None, **top: Any) -> Scenario:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    if links is not None:
        doc["links"] = links
    doc.update(top)
    return parse_scenario(doc)


def radio(sc: Scenario) -> Radio:
    return Radio(sc, RangeFilter.for_scenario(sc).pairs, FaultSchedule.for_scenario(sc))


def starts(sc: Scenario) -> list[tuple[float, float]]:
    return [(a.start[0], a.start[1]) for a in sc.agents]


def run(r: Radio, sc: Scenario, steps: int) -> list[dict[int, list[Any]]]:
    pos = starts(sc)
    n = len(r.links)
    return [r.transmit(k, pos, [True] * n) for k in range(steps)]


def fates(r: Radio, sc: Scenario, steps: int, link: tuple[int, int]) -> list[int]:
    """For each step: the step link's message of that step arrived (-1: never)."""
    arrived: dict[int, int] = {}
    dt = sc.run.dt
    for k, got in enumerate(run(r, sc, steps)):
        for nb in got[link[0]]:
            if nb.id == link[1]:
                sent = round(k - nb.age / dt)
                arrived[sent] = k
    return [arrived.get(k, -1) for k in range(steps)]


def test_independent_loss_matches_the_configured_probability() -> None:
    sc = scenario({"loss": 0.2})
    r = radio(sc)
    run(r, sc, 5000)
    for lk, c in zip(r.links, r.counts(), strict=True):
        assert c.sent == 5000 and c.delivered + c.lost == 5000 and c.blocked == 0
        # 5 standard deviations of a binomial(5000, 0.2): about 0.028
        assert abs(c.lost / c.sent - 0.2) < 5 * math.sqrt(0.2 * 0.8 / 5000), (lk.i, lk.j)


def test_no_model_delivers_every_message_now() -> None:
    sc = scenario()
    r = radio(sc)
    assert r.perfect
    got = run(r, sc, 3)
    assert all(nb.age == 0.0 for g in got for v in g.values() for nb in v)
    assert {i: sorted(nb.id for nb in v) for i, v in got[0].items()} == {
        1: [],
        2: [1],
        3: [1, 2],
        4: [1, 2, 3],
    }


@pytest.mark.parametrize(("latency", "steps"), [(0.05, 5), (0.044, 4), (0.046, 5), (0.004, 0)])
def test_a_delay_is_the_nearest_whole_number_of_steps(latency: float, steps: int) -> None:
    sc = scenario({"latency": latency})
    r = radio(sc)
    got = run(r, sc, 20)
    for k, g in enumerate(got):
        ages = [nb.age for nb in g[4]]
        if k < steps:
            assert ages == []  # nothing has arrived yet
        else:
            assert ages == pytest.approx([steps * sc.run.dt] * 3)


def test_jitter_delays_reorder_and_the_receiver_keeps_the_newest() -> None:
    sc = scenario({"latency": 0.02, "jitter": 0.05})
    r = radio(sc)
    dt = sc.run.dt
    mem = NeighbourMemory([1, 2, 3], timeout=10.0, dt=dt)
    delays: list[float] = []
    reordered = False
    newest_sent: float = -1.0
    for k, got in enumerate(run(r, sc, 3000)):
        t = k * dt
        for nb in got[4]:
            if nb.id == 1:
                delays.append(nb.age)
                sent = t - nb.age
                reordered = reordered or sent < newest_sent
                newest_sent = max(newest_sent, sent)
        mem.receive(t, got[4])
        if newest_sent >= 0:
            _, ages = mem.usable(t)
            # what the agent uses of 1 is the newest sent, never an older one that came later
            assert ages[0] * dt == pytest.approx(t - newest_sent)
    assert reordered
    # exponential jitter of mean 0.05 on 0.02: mean delay ~0.07 (rounded to steps)
    assert sum(delays) / len(delays) == pytest.approx(0.07, abs=0.006)
    assert min(delays) == pytest.approx(0.02)


def test_bursts_have_the_configured_loss_and_mean_length() -> None:
    sc = scenario({"burst_loss": 0.3, "burst_length": 5.0})
    r = radio(sc)
    f = fates(r, sc, 20000, (4, 3))
    lost = [a < 0 for a in f]
    bursts: list[int] = []
    run_len = 0
    for x in [*lost, False]:
        if x:
            run_len += 1
        elif run_len:
            bursts.append(run_len)
            run_len = 0
    assert sum(lost) / len(lost) == pytest.approx(0.3, abs=0.05)
    assert sum(bursts) / len(bursts) == pytest.approx(5.0, rel=0.2)
    # independent loss of the same rate has bursts of ~1.4: these are bursts
    assert sum(bursts) / len(bursts) > 3.0


def test_distance_loss_is_none_near_and_rises_to_edge_loss_at_the_edge() -> None:
    sc = scenario({"edge_loss": 0.8, "edge_start": 0.5})
    r = radio(sc)
    rng = 2.0 * sc.region.R0  # 12
    n = len(r.links)
    for d, expect in ((0.4 * rng, 0.0), (0.75 * rng, 0.8 * 0.25), (0.999 * rng, 0.8 * 0.996)):
        for lk in r.links:
            lk.counts.sent = lk.counts.lost = lk.counts.delivered = 0
        # agent 1 at d from the others, which are together
        pos = [(0.0, 0.0), (d, 0.0), (d, 0.0), (d, 0.0)]
        for k in range(4000):
            r.transmit(k, pos, [True] * n)
        lk = next(lk for lk in r.links if (lk.i, lk.j) == (2, 1))
        c = lk.counts
        assert c.lost / c.sent == pytest.approx(expect, abs=0.03), d


def test_each_link_has_its_own_stream() -> None:
    base = scenario({"loss": 0.3})
    other = scenario({"loss": 0.3, "overrides": [{"link": [4, 1], "loss": 0.9}]})
    a = fates(radio(base), base, 500, (3, 2))
    b = fates(radio(other), other, 500, (3, 2))
    assert a == b  # another link's values do not change this link's fate
    assert a != fates(radio(base), base, 500, (4, 2))  # nor do links share a stream
    reseeded = scenario({"loss": 0.3}, run={**tomllib.loads(PAPER.read_text())["run"], "seed": 1})
    assert a != fates(radio(reseeded), reseeded, 500, (3, 2))
    assert link_stream(0, 3, 2).random() == link_stream(0, 3, 2).random()


def test_an_override_changes_only_its_link() -> None:
    sc = scenario({"overrides": [{"link": [4, 1], "loss": 1.0}]})
    r = radio(sc)
    run(r, sc, 200)
    counts = {(lk.i, lk.j): lk.counts for lk in r.links}
    assert counts[4, 1].lost == 200 and counts[4, 1].delivered == 0
    assert all(c.lost == 0 for pair, c in counts.items() if pair != (4, 1))


def test_radio_faults_block_and_are_counted() -> None:
    faults = [
        {"kind": "blackout", "at": 0.1, "agent": 3, "duration": 0.1},
        {"kind": "partition", "at": 0.3, "duration": 0.05, "groups": [[1, 2], [3, 4]]},
    ]
    sc = scenario(faults=faults)
    r = radio(sc)
    got = run(r, sc, 50)
    heard = [{i: sorted(nb.id for nb in v) for i, v in g.items()} for g in got]
    assert heard[5] == {1: [], 2: [1], 3: [1, 2], 4: [1, 2, 3]}
    assert heard[10] == {1: [], 2: [1], 3: [], 4: [1, 2]}  # 3 is off the air for 10 steps
    assert heard[19] == heard[10] and heard[20] == heard[5]
    assert heard[30] == {1: [], 2: [1], 3: [], 4: [3]}  # {1, 2} | {3, 4}
    assert heard[35] == heard[5]
    counts = {(lk.i, lk.j): lk.counts for lk in r.links}
    assert counts[3, 1].blocked == 10 + 5 and counts[4, 3].blocked == 10
    assert counts[2, 1].blocked == 0


def test_exact_delays_arrive_at_their_own_time_between_steps() -> None:
    """Realtime: a delay is not rounded; the world asks the radio what is due at any time."""
    sc = scenario({"latency": 0.053})
    r = Radio(sc, RangeFilter.for_scenario(sc).pairs, FaultSchedule.for_scenario(sc), exact=True)
    pos = starts(sc)
    n = len(r.links)
    dt = sc.run.dt
    for k in range(6):
        assert r.transmit(k, pos, [True] * n) == {i: [] for i in sc.ids}
    # step 0's messages are due at 0.053: not at step 5 (0.05), by 0.0531
    assert r.next_due() == pytest.approx(0.053)
    assert r.deliver_until(0.0529, 5) == {}
    got = r.deliver_until(0.0531, 5)
    assert sorted(nb.id for nb in got[4]) == [1, 2, 3]
    # ages are relative to the step they top up: sent at step 0, topping up step 5
    assert all(nb.age == pytest.approx(5 * dt) for v in got.values() for nb in v)
    assert r.next_due() == pytest.approx(0.063)
    assert sum(c.delivered for c in r.counts()) == n


# ---- the medium (world/medium.py) ------------------------------------------------------


def test_duplicates_come_at_the_configured_rate_and_leave_the_links_own_draws() -> None:
    p = 0.3
    sc = scenario({"duplicate": p, "loss": 0.1})
    r = radio(sc)
    got = run(r, sc, 4000)
    for c in r.counts():
        assert c.delivered + c.lost == c.sent
        # copies of delivered messages, within 5 standard deviations of p
        sd = math.sqrt(p * (1 - p) / c.delivered)
        assert abs(c.duplicated / c.delivered - p) < 5 * sd, c
    # no delay: each copy arrives with its original, the same position of the same step
    seen = [[(nb.id, nb.x, nb.y, nb.age) for nb in step[4]] for step in got]
    doubled = [s for s in seen if len(s) > len(set(s))]
    assert doubled and all(s.count(x) <= 2 for s in doubled for x in s)
    # a link's own loss draws are the same with and without duplicates (the copy's two draws
    # come after them): the message fates agree wherever the duplicate's draws do not move
    # the stream, i.e. the first message of each link
    plain = radio(scenario({"loss": 0.1}))
    run(plain, sc, 1)
    r2 = radio(sc)
    run(r2, sc, 1)
    assert [c.lost for c in plain.counts()] == [c.lost for c in r2.counts()]


def test_duplicates_off_change_nothing() -> None:
    base = scenario({"loss": 0.2, "jitter": 0.02})
    off = scenario({"loss": 0.2, "jitter": 0.02, "duplicate": 0.0, "line_of_sight": "off"})
    a, b = radio(base), radio(off)
    assert run(a, base, 300) == run(b, off, 300)
    assert a.counts() == b.counts()


def test_line_of_sight_blocks_the_links_the_obstacle_stands_in() -> None:
    # agent 1 at (-5, -1) and agent 4 at (-2, -4); an obstacle on the segment between them
    sc = scenario({"line_of_sight": "block"}, obstacles=[{"center": [-3.5, -2.5], "radius": 0.3}])
    r = radio(sc)
    got = run(r, sc, 20)
    by_link = {(lk.i, lk.j): lk.counts for lk in r.links}
    assert by_link[4, 1].blocked_los == by_link[4, 1].sent == 20
    assert by_link[4, 1].delivered == 0 and by_link[4, 1].lost == 0
    assert all(1 not in [nb.id for nb in step[4]] for step in got)
    # every other link has a clear line: nothing blocked, everything delivered
    for pair, c in by_link.items():
        if pair != (4, 1):
            assert c.blocked_los == 0 and c.delivered == c.sent == 20, (pair, c)


def test_path_loss_counts_the_snr_and_loses_what_is_below_the_threshold() -> None:
    sc = scenario({"pathloss": "log_distance", "exponent": 3.0, "ref_loss_db": 60.0})
    far = scenario(
        {"pathloss": "log_distance", "exponent": 3.0, "ref_loss_db": 60.0, "snr_min_db": 60.0}
    )
    r, rf = radio(sc), radio(far)
    run(r, sc, 10)
    run(rf, far, 10)
    pos = dict(zip(sc.ids, starts(sc), strict=True))
    for lk, c, cf in zip(r.links, r.counts(), rf.counts(), strict=True):
        d = math.dist(pos[lk.i], pos[lk.j])
        # no shadowing: the closed form, 27 dBm - 60 dB - 30 log10(d) over a -90 dBm floor
        assert c.mean_snr_db == pytest.approx(27.0 - 60.0 - 30.0 * math.log10(d) + 90.0)
        assert c.delivered == c.sent == 10  # all above the 10 dB threshold
        assert cf.lost == cf.sent == 10 and cf.mean_snr_db == c.mean_snr_db  # all below 60


# ---- replayed link traces ([links] trace) ----------------------------------------------


def test_a_trace_is_replayed_exactly_and_leaves_other_links_alone(tmp_path: Path) -> None:
    """Link (2, 1) loses everything from 0.5 s, then from 1 s has 50 ms of latency (5 steps)
    and no loss; before 0.5 s, and on every other link, the model's values (none) hold."""
    csv = tmp_path / "trace.csv"
    csv.write_text("t,i,j,latency,loss\n0.5,2,1,,1.0\n1.0,2,1,0.05,0\n", encoding="utf-8")
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["links"] = {"trace": csv.name}
    toml = tmp_path / "traced.toml"
    from fleet.core.config import dumps_toml, load_scenario

    toml.write_text(dumps_toml(doc), encoding="utf-8")
    sc = load_scenario(toml)
    assert [(r.t, r.link, r.latency, r.loss) for r in sc.links.trace] == [
        (0.5, [2, 1], None, 1.0),
        (1.0, [2, 1], 0.05, 0.0),
    ]
    r = radio(sc)
    got = fates(r, sc, 160, (2, 1))
    assert got[:50] == list(range(50))  # on time
    assert got[50:100] == [-1] * 50  # lost
    assert got[100:155] == [k + 5 for k in range(100, 155)]  # 5 steps late
    other = fates(radio(sc), sc, 160, (3, 1))
    assert other == list(range(160))


def test_a_bad_trace_is_a_config_error_naming_the_field(tmp_path: Path) -> None:
    from fleet.core.config import ConfigError, dumps_toml, load_scenario

    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    cases = {
        "t,i,j,loss\n0.5,2,1,lots\n": ("links.trace", "line 2"),
        "t,i,j,speed\n0.5,2,1,3\n": ("links.trace", "unknown column 'speed'"),
        "t,i,j,loss\n0.5,1,2,0.5\n": ("links.trace[0].link", "[1, 2] (t = 0.5) is not a link"),
        "t,i,j,loss\n0.5,2,1,1.5\n": ("links.trace[0].loss", "1.5"),
    }
    for n, (text, (field, words)) in enumerate(cases.items()):
        (tmp_path / f"t{n}.csv").write_text(text, encoding="utf-8")
        doc["links"] = {"trace": f"t{n}.csv"}
        toml = tmp_path / f"s{n}.toml"
        toml.write_text(dumps_toml(doc), encoding="utf-8")
        with pytest.raises(ConfigError) as err:
            load_scenario(toml)
        assert any(p == field and words in m for p, m in err.value.problems), err.value.problems
    doc["links"] = {"trace": "nowhere.csv"}
    toml = tmp_path / "missing.toml"
    toml.write_text(dumps_toml(doc), encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_scenario(toml)
    assert err.value.problems[0][0] == "links.trace" and "nowhere.csv" in str(err.value)
