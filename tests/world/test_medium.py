"""The radio's medium (world/medium.py) against its closed forms: the line of sight's geometry,
the log-distance path loss's reach, the shadowing's distribution and its correlation over
movement, and the obstacle loss."""

from __future__ import annotations

import math
import statistics

import pytest

from fleet.core.config import LinksConfig
from fleet.core.geometry import segment_blockers
from world.medium import Medium, Shadowing, pair_stream, received_dbm, snr_range, std_normal


def test_a_segment_is_blocked_by_the_discs_it_crosses_and_not_by_one_it_only_touches() -> None:
    discs = [(0.0, 0.0, 1.0), (5.0, 1.0, 1.0), (10.0, 0.0, 0.5), (-3.0, 0.0, 1.0)]
    # from (-2, 0) to (8, 0): through disc 0's centre; disc 1's centre is at distance 1
    # (touching, not crossing); disc 2 lies beyond the end (2 away), disc 3 behind the start
    assert segment_blockers(-2.0, 0.0, 8.0, 0.0, discs) == [0]
    # the end inside a disc blocks; the far side of disc 2 from (10, 2) to (10, 0.4)
    assert segment_blockers(10.0, 2.0, 10.0, 0.4, discs) == [2]
    # a diagonal that passes at sqrt(2)/2 from (0, 0): inside the unit disc
    assert segment_blockers(-1.0, 0.0, 0.0, 1.0, discs) == [0]
    # a zero-length segment: blocked only from inside a disc
    assert segment_blockers(0.2, 0.2, 0.2, 0.2, discs) == [0]
    assert segment_blockers(3.0, 3.0, 3.0, 3.0, discs) == []
    # both directions see the same discs
    assert segment_blockers(8.0, 0.0, -2.0, 0.0, discs) == [0]


def links(**kw: object) -> LinksConfig:
    return LinksConfig.model_validate({"pathloss": "log_distance", **kw})


def test_the_path_loss_reaches_exactly_its_closed_form_distance() -> None:
    lk = links(tx_power_dbm=20.0, noise_floor_dbm=-95.0, exponent=3.0, ref_loss_db=50.0)
    lk = lk.model_copy(update={"snr_min_db": 15.0})
    # 20 - 50 - 30 log10(d) + 95 = 15  <=>  d = 10^(50/30)
    reach = snr_range(lk)
    assert reach == pytest.approx(10 ** (50 / 30), rel=1e-12)
    assert received_dbm(reach, lk, 0.0, 0) - lk.noise_floor_dbm == pytest.approx(15.0, abs=1e-9)
    med = Medium(lk, [], seed=0)
    for d, ok in ((0.5, True), (reach * 0.999, True), (reach * 1.001, False), (80.0, False)):
        cause, snr, _ = med.judge(1, (0.0, 0.0), 2, (d, 0.0), 0)
        assert cause == ("" if ok else "snr"), (d, cause)
        assert snr == pytest.approx(received_dbm(d, lk, 0.0, 0) - lk.noise_floor_dbm, abs=1e-9)
    # nearer than the reference distance: the reference loss, no gain
    assert received_dbm(0.1, lk, 0.0, 0) == received_dbm(1.0, lk, 0.0, 0) == 20.0 - 50.0


def test_each_obstacle_crossed_costs_its_loss_or_blocks() -> None:
    discs = [(5.0, 0.0, 1.0), (10.0, 0.0, 1.0)]
    att = Medium(links(line_of_sight="attenuate", obstacle_loss_db=7.5), discs, seed=0)
    free = Medium(links(), discs, seed=0)
    a, b = (0.0, 0.0), (15.0, 0.0)
    (_, snr_att, _), (_, snr_free, _) = att.judge(1, a, 2, b, 0), free.judge(1, a, 2, b, 0)
    assert snr_free is not None and snr_att is not None
    assert snr_free - snr_att == pytest.approx(2 * 7.5, abs=1e-9)
    block = Medium(LinksConfig.model_validate({"line_of_sight": "block"}), discs, seed=0)
    assert block.judge(1, a, 2, b, 0) == ("los", None, 0)  # the first crossed, in file order
    assert block.judge(1, (0.0, 3.0), 2, (15.0, 3.0), 0) == ("", None, None)  # above both
    # with no obstacle in the scenario, line of sight is off
    assert not Medium(LinksConfig.model_validate({"line_of_sight": "block"}), [], seed=0).on


def test_std_normal_is_standard_normal() -> None:
    rng = pair_stream(0, 1, 2)
    z = [std_normal(rng) for _ in range(40_000)]
    # mean within 5 standard errors, variance within 5 % (its standard error is ~0.7 %)
    assert abs(statistics.fmean(z)) < 5 / math.sqrt(len(z))
    assert statistics.pvariance(z) == pytest.approx(1.0, rel=0.05)
    assert sum(abs(v) < 1.0 for v in z) / len(z) == pytest.approx(0.6827, abs=0.015)


def test_shadowing_is_normal_with_sigma_across_pairs_and_one_value_for_both_directions() -> None:
    sigma = 6.0
    sh = Shadowing(seed=3, sigma_db=sigma, distance=2.0)
    vals = [sh.value(a, (0.0, 0.0), a + 1000, (1.0, 0.0), 0) for a in range(4000)]
    assert abs(statistics.fmean(vals)) < 5 * sigma / math.sqrt(len(vals))
    assert statistics.pstdev(vals) == pytest.approx(sigma, rel=0.05)
    # the pair's other direction, at the same step, is the same value; the seed changes it
    assert sh.value(1001, (1.0, 0.0), 1, (0.0, 0.0), 0) == vals[1]
    assert Shadowing(4, sigma, 2.0).value(1, (0.0, 0.0), 1001, (1.0, 0.0), 0) != vals[1]
    assert Shadowing(3, 0.0, 2.0).value(1, (0.0, 0.0), 2, (1.0, 0.0), 0) == 0.0


def test_shadowing_decorrelates_over_movement_as_gudmundson_says() -> None:
    sigma, dist, step = 5.0, 2.0, 0.5
    sh = Shadowing(seed=1, sigma_db=sigma, distance=dist)
    # agent 1 moves `step` a step, agent 2 stands still: rho = exp(-step / dist) a step
    xs = [sh.value(1, (k * step, 0.0), 2, (0.0, 50.0), k) for k in range(30_000)]
    rho = math.exp(-step / dist)
    lag1 = statistics.correlation(xs[:-1], xs[1:])
    lag4 = statistics.correlation(xs[:-4], xs[4:])
    assert lag1 == pytest.approx(rho, abs=0.02)
    assert lag4 == pytest.approx(rho**4, abs=0.03)
    assert statistics.pstdev(xs) == pytest.approx(sigma, rel=0.06)  # stationary
    # standing still, the value stays; a second call in the same step is the same value
    still = [sh.value(1, (0.0, 0.0), 3, (1.0, 1.0), k) for k in range(5)]
    assert len(set(still)) == 1
    assert sh.value(1, (9.0, 9.0), 3, (1.0, 1.0), 4) == still[-1]
