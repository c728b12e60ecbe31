"""The air (world/air.py) through the radio (world/radio.py): capacity, queues, ALOHA and
CSMA, bit errors, each against its closed form."""

from __future__ import annotations

import math
from typing import Any

import pytest

from fleet.core.config import Scenario, parse_scenario
from fleet.core.faults import FaultSchedule
from fleet.core.geometry import RangeFilter
from fleet.core.wire import position_bytes
from world.air import SLOT, Air, Tx, broadcast_bits, packet_error_rate
from world.radio import Radio

DT = 0.01


def fleet(starts: list[tuple[float, float]], links: dict[str, Any], R0: float = 50.0) -> Scenario:
    """A fleet standing at ``starts``, every agent hearing every other."""
    agents = [
        {
            "id": n + 1,
            "role": "leader" if n == 0 else "follower",
            "start": list(p),
            "goal": [p[0] + 0.5, p[1]],
            "k": 1.0,
            "lambda": 5.0,
            "hears": "all",
        }
        for n, p in enumerate(starts)
    ]
    doc = {
        "run": {"name": "air", "dt": DT},
        "region": {"center": [0.0, 0.0], "R0": R0},
        "agents": agents,
        "links": links,
    }
    return parse_scenario(doc)


def ring(n: int) -> list[tuple[float, float]]:
    return [
        (3.0 * math.cos(2 * math.pi * a / n), 3.0 * math.sin(2 * math.pi * a / n)) for a in range(n)
    ]


def bitrate_for(tau_over_dt: float, agent_id: int = 1, header: int = 28) -> float:
    """The bit rate at which one broadcast takes this fraction of a step."""
    return 8 * (position_bytes(agent_id) + header) / (tau_over_dt * DT)


def run(sc: Scenario, steps: int) -> Radio:
    rf = RangeFilter.for_scenario(sc)
    r = Radio(sc, rf.pairs, FaultSchedule.for_scenario(sc))
    pos = [(a.start[0], a.start[1]) for a in sc.agents]
    up = rf.up(pos)
    for k in range(steps):
        r.transmit(k, pos, up)
    return r


def totals(r: Radio) -> dict[str, int]:
    keys = ("sent", "delivered", "lost", "collided", "corrupted", "queued_drop")
    return {k: sum(getattr(c, k) for c in r.counts()) for k in keys}


def test_a_broadcast_is_its_position_as_the_wire_encodes_it_plus_the_header() -> None:
    sc = fleet(ring(3), {"bitrate": 1e6, "header_bytes": 40})
    assert broadcast_bits(sc.links, 1) == 8 * (29 + 40)  # msgpack: 1 + 1 + 3 x 9 bytes
    assert broadcast_bits(sc.links, 300) == 8 * (31 + 40)
    assert packet_error_rate(1e-4, 1000) == pytest.approx(1 - math.exp(1000 * math.log1p(-1e-4)))


@pytest.mark.parametrize("x", [0.02, 0.05])
def test_aloha_gets_through_as_often_as_its_closed_form_for_the_offered_load(x: float) -> None:
    """Six radios all in range of each other, each ready at a uniform time in its step:
    a broadcast reaches a receiver when none of the 5 others (the receiver included: half
    duplex) starts within tau of it, (1 - 2 tau/dt)^5 (to O(x^3), below the tolerance)."""
    n = 6
    sc = fleet(ring(n), {"bitrate": bitrate_for(x), "mac": "aloha"})
    r = run(sc, 3000)
    t = totals(r)
    assert t["queued_drop"] == 0 and t["lost"] == 0 and t["corrupted"] == 0
    assert t["sent"] == t["delivered"] + t["collided"]
    want = (1.0 - 2.0 * x) ** (n - 1)
    got = t["delivered"] / t["sent"]
    # about 3,000 x 6 broadcasts, each seen by 5 correlated receivers: 4 sigma of 18,000
    sigma = math.sqrt(want * (1 - want) / (3000 * n))
    assert abs(got - want) < 4 * sigma + 2e-3, (got, want)
    g = n * x  # the offered load, in broadcasts per air time: exp(-2G) per the others
    assert got == pytest.approx(math.exp(-2 * g * (n - 1) / n), abs=0.02)


def test_no_mac_never_collides_and_csma_collides_far_less_than_aloha() -> None:
    load = 0.08  # six radios: 48 % of the air
    out = {}
    for mac in ("none", "aloha", "csma"):
        sc = fleet(ring(6), {"bitrate": bitrate_for(load), "mac": mac})
        out[mac] = totals(run(sc, 2000))
    assert out["none"]["collided"] == 0 and out["none"]["delivered"] == out["none"]["sent"]
    aloha = out["aloha"]["collided"] / out["aloha"]["sent"]
    csma = out["csma"]["collided"] / out["csma"]["sent"]
    assert aloha > 0.4
    assert csma < aloha / 4, (csma, aloha)


def test_csma_radios_in_range_overlap_only_when_they_start_within_a_slot() -> None:
    """Every pair of overlapping broadcasts of two radios that hear each other started less
    than a slot apart (the other's was not yet sensed); all of them are settled once."""
    sc = fleet(ring(5), {"bitrate": bitrate_for(0.15), "mac": "csma"})
    air = Air(sc.links, sc.ids, sc.run.seed, DT, 2 * sc.region.R0)
    pos = [(a.start[0], a.start[1]) for a in sc.agents]
    every: list[Tx] = []
    for k in range(600):
        settled, hit, _dropped = air.step(k, pos, [True] * 5)
        assert hit is not None and hit.shape == (len(settled), 5)
        every += settled
    assert len({id(tx) for tx in every}) == len(every) == sum(air.on_air)
    every.sort(key=lambda tx: tx.start)
    overlaps = 0
    for a, tx in enumerate(every):
        for other in every[a + 1 :]:
            if other.start >= tx.end:
                break
            overlaps += 1
            assert other.start - tx.start < SLOT, (tx, other)
    assert overlaps > 0  # the load is high enough that some do


def test_a_hidden_terminal_still_collides_under_csma() -> None:
    """1 and 3 are out of each other's range, 2 between them: CSMA cannot see the other
    sender, so at 2 their broadcasts collide as ALOHA's do; 1 and 3 lose nothing to it."""
    starts = [(-6.0, 0.0), (0.0, 0.0), (6.0, 0.0)]  # 2 R0 = 8
    x = 0.1
    got = {}
    for mac in ("aloha", "csma"):
        sc = fleet(starts, {"bitrate": bitrate_for(x), "mac": mac}, R0=4.0)
        r = run(sc, 3000)
        c = {(lk.i, lk.j): lk.counts for lk in r.links}
        got[mac] = c
    aloha, csma = got["aloha"], got["csma"]

    def rate(c: Any, link: tuple[int, int]) -> float:
        return float(c[link].collided / c[link].sent)

    # at 2, ALOHA loses 1's broadcast to 3's or to 2's own (half duplex); CSMA, with 2 and 1
    # hearing each other, only to 3's: the hidden terminal
    assert rate(aloha, (2, 1)) == pytest.approx(1 - (1 - 2 * x) ** 2, abs=0.03)
    assert rate(csma, (2, 1)) == pytest.approx(2 * x, abs=0.03)
    # at 1, in range of 2 alone: ALOHA loses 2's to 1's own; CSMA (almost) nothing
    assert rate(aloha, (1, 2)) == pytest.approx(2 * x, abs=0.03)
    assert rate(csma, (1, 2)) < 0.02


def test_no_radio_puts_more_bits_on_the_air_than_its_bitrate_and_a_full_queue_drops() -> None:
    """A broadcast takes 2.5 steps: each radio sends one in 2.5 steps whatever is queued;
    the bits it puts on the air stay within bitrate x time (plus the one on the air), the
    queue of 3 drops the rest, and what is delivered waited about the full queue."""
    tau_steps = 2.5
    steps = 1000
    sc = fleet(ring(4), {"bitrate": bitrate_for(tau_steps), "queue": 3})
    r = run(sc, steps)
    assert r.air is not None
    for a, bits in enumerate(r.air.bits):
        assert r.air.on_air[a] * bits <= sc.links.bitrate * steps * DT + bits
        assert r.air.on_air[a] >= steps / tau_steps - 2
    t = totals(r)
    per_link = steps - steps / tau_steps  # dropped: every broadcast not sent
    assert t["queued_drop"] == pytest.approx(12 * per_link, rel=0.02)
    assert t["delivered"] == t["sent"]
    delays = [c.mean_delay for c in r.counts()]
    # the queue keeps the newest 3: the one sent next is 2 to 3 steps old when it starts,
    # then 2.5 steps on the air
    assert all(d is not None and 4.0 * DT < d < 6.0 * DT for d in delays), delays


def test_bit_errors_corrupt_as_the_packet_error_rate_says() -> None:
    ber = 2e-4
    sc = fleet(ring(4), {"ber": ber})
    r = run(sc, 4000)
    t = totals(r)
    per = packet_error_rate(ber, broadcast_bits(sc.links, 1))
    assert 0.05 < per < 0.2
    sigma = math.sqrt(per * (1 - per) / t["sent"])
    assert abs(t["corrupted"] / t["sent"] - per) < 4 * sigma
    assert t["delivered"] + t["corrupted"] == t["sent"]


def test_a_run_is_reproducible_and_the_air_off_changes_nothing() -> None:
    links = {"bitrate": bitrate_for(0.1), "mac": "csma", "ber": 1e-4, "loss": 0.1}
    a, b = run(fleet(ring(5), links), 300), run(fleet(ring(5), links), 300)
    assert a.counts() == b.counts()
    plain = {"loss": 0.1, "jitter": 0.01}
    same = {**plain, "bitrate": 0.0, "mac": "none", "ber": 0.0, "queue": 4, "header_bytes": 9}
    c, d = run(fleet(ring(5), plain), 300), run(fleet(ring(5), same), 300)
    assert c.counts() == d.counts()
    assert all(x.mean_delay is None for x in c.counts())


def test_a_mac_without_a_bitrate_is_refused_naming_the_field() -> None:
    from fleet.core.errors import ConfigError

    with pytest.raises(ConfigError) as err:
        fleet(ring(3), {"mac": "aloha"})
    assert "links.mac" in str(err.value) and "links.bitrate = 0" in str(err.value)
