"""The range filter (fleet.core.geometry.RangeFilter) and what the world model senses."""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.core import geometry as links
from fleet.core.config import parse_scenario
from fleet.core.geometry import RangeFilter

SETTINGS = settings(max_examples=100, derandomize=True, deadline=None, database=None)


def exact_within(pa: tuple[float, float], pb: tuple[float, float], rng: float) -> bool:
    """distance < rng, in exact rational arithmetic."""
    dx = Fraction(pa[0]) - Fraction(pb[0])
    dy = Fraction(pa[1]) - Fraction(pb[1])
    return dx * dx + dy * dy < Fraction(rng) ** 2


def scenario(
    hears: dict[int, list[int] | str], R0: float = 6.0, noise: float = 0.0, seed: int = 0
) -> Any:
    ids = sorted(hears)
    agents = [
        {
            "id": i,
            "role": "leader" if n == 0 else "follower",
            "start": [0.5 * n - 2.0, 0.3 * n],
            "goal": [0.5 * n - 2.0, -0.3 * n - 1.0],
            "k": 1.0,
            "lambda": 5.0,
            "hears": hears[i],
        }
        for n, i in enumerate(ids)
    ]
    return parse_scenario(
        {
            "run": {"seed": seed},
            "region": {"center": [0.0, 0.0], "R0": R0},
            "agents": agents,
            "sensing": {"position_noise": noise},
        }
    )


point = st.tuples(st.floats(-30, 30), st.floats(-30, 30))


@SETTINGS
@given(
    positions=st.lists(point, min_size=2, max_size=8),
    rng=st.floats(0.1, 40.0),
    data=st.data(),
)
def test_up_iff_distance_below_range_for_allowed_pairs(
    positions: list[tuple[float, float]], rng: float, data: st.DataObject
) -> None:
    n = len(positions)
    ids = [10 + 3 * k for k in range(n)]  # ids need not be 0..n-1
    all_pairs = [(i, j) for i in ids for j in ids if i != j]
    pairs = data.draw(st.lists(st.sampled_from(all_pairs), unique=True, max_size=len(all_pairs)))
    rf = RangeFilter(ids, pairs, rng)
    up = rf.up(positions)
    assert len(up) == len(pairs)
    pos = dict(zip(ids, positions, strict=True))
    for (i, j), ok in zip(pairs, up, strict=True):
        assert isinstance(ok, bool)
        ax, ay = pos[i]
        bx, by = pos[j]
        if abs(math.hypot(ax - bx, ay - by) - rng) > 1e-9 * rng:  # clear of the boundary
            assert ok == exact_within(pos[i], pos[j], rng)
    # audible: every id present; exactly the up pairs, in hearing-list order
    heard = rf.audible(up)
    assert set(heard) == set(ids)
    for i in ids:
        assert heard[i] == [j for (a, j), ok in zip(pairs, up, strict=True) if a == i and ok]


def test_range_boundary_is_exclusive() -> None:
    rf = RangeFilter([1, 2], [(2, 1)], 12.0)
    assert rf.up([(0.0, 0.0), (12.0, 0.0)]) == [False]  # exactly 2 R0: down
    assert rf.up([(0.0, 0.0), (math.nextafter(12.0, 0.0), 0.0)]) == [True]
    assert rf.up([(0.0, 0.0), (math.nextafter(12.0, 13.0), 0.0)]) == [False]
    assert rf.up([(3.0, 4.0), (3.0 + 7.2, 4.0 + 9.6)]) == [False]  # 3-4-5: distance 12
    assert rf.up([(0.0, 0.0), (0.0, 0.0)]) == [True]


def test_only_allowed_pairs_and_direction_matters() -> None:
    # 2 hears 1, 1 hears nobody: all within range
    rf = RangeFilter([1, 2, 3], [(2, 1), (3, 1), (3, 2)], 5.0)
    pos = [(0.0, 0.0), (1.0, 0.0), (0.0, 4.0)]
    up = rf.up(pos)
    assert up == [True, True, exact_within(pos[2], pos[1], 5.0)]
    heard = rf.audible(up)
    assert heard[1] == []  # 1 hears nobody, however close
    assert heard[2] == [1]
    assert heard[3] == [1, 2]
    far = rf.up([(0.0, 0.0), (1.0, 0.0), (0.0, 5.5)])
    assert rf.audible(far) == {1: [], 2: [1], 3: []}


def test_audible_keeps_hearing_list_order() -> None:
    rf = RangeFilter([1, 2, 3, 4], [(4, 3), (4, 1), (4, 2)], 10.0)
    assert rf.audible(rf.up([(0, 0), (1, 0), (2, 0), (3, 0)])) == {
        1: [],
        2: [],
        3: [],
        4: [3, 1, 2],
    }


def test_audible_needs_one_flag_per_pair() -> None:
    rf = RangeFilter([1, 2], [(2, 1)], 10.0)
    with pytest.raises(ValueError):
        rf.audible([True, False])


@pytest.mark.parametrize("n_agents", [17, 40])
def test_numpy_path_agrees_with_scalar_path(n_agents: int) -> None:
    """Above VECTOR_THRESHOLD allowed pairs the filter uses numpy; it must give the same flags
    as the scalar path (evaluated here on chunks below the threshold), including pairs at
    exactly, just inside and just outside the range."""
    rng = np.random.default_rng(n_agents)
    ids = list(range(100, 100 + n_agents))
    pairs = [(i, j) for i in ids for j in ids if i != j]
    assert len(pairs) >= links.VECTOR_THRESHOLD
    R = 7.5
    pos = [(float(a), float(b)) for a, b in rng.uniform(-10, 10, (n_agents, 2))]
    # boundary cases relative to agent 0
    x0, y0 = pos[0]
    pos[1] = (x0 + R, y0)
    pos[2] = (x0, math.nextafter(y0 + R, -math.inf))
    pos[3] = (math.nextafter(x0 + R, math.inf), y0)
    pos[4] = (x0 + 0.6 * R, y0 + 0.8 * R)
    full = RangeFilter(ids, pairs, R)
    up = full.up(pos)
    chunk = links.VECTOR_THRESHOLD // 2
    scalar: list[bool] = []
    for k in range(0, len(pairs), chunk):
        part = RangeFilter(ids, pairs[k : k + chunk], R)
        assert len(part.pairs) < links.VECTOR_THRESHOLD
        scalar.extend(part.up(pos))
    assert up == scalar
    assert all(type(v) is bool for v in up)
    # and both are "distance < R" (clear of rounding at the boundary)
    index = {a: n for n, a in enumerate(ids)}
    for (i, j), ok in zip(pairs, up, strict=True):
        a, b = pos[index[i]], pos[index[j]]
        if abs(math.hypot(a[0] - b[0], a[1] - b[1]) - R) > 1e-9:
            assert ok == exact_within(a, b, R)
    assert full.audible(up) == {
        i: [j for (a, j), ok in zip(pairs, up, strict=True) if a == i and ok] for i in ids
    }
    # positions given as a numpy array work the same
    assert full.up(np.array(pos)) == up


def test_for_scenario_uses_hearing_lists_and_twice_R0() -> None:
    sc = scenario({1: [], 2: [1], 3: [1, 2], 4: "all"}, R0=2.5)
    rf = RangeFilter.for_scenario(sc)
    assert rf.range == 5.0
    assert rf.ids == (1, 2, 3, 4)
    assert set(rf.pairs) == {(2, 1), (3, 1), (3, 2), (4, 1), (4, 2), (4, 3)}
    # 2-1: 4.9 (up); 3-1: 4.99 (up); 3-2: 6.99 (down); 4-1, 4-2, 4-3: < 4 (up)
    pos = [(0.0, 0.0), (4.9, 0.0), (0.0, 4.99), (2.0, 2.0)]
    assert rf.audible(rf.up(pos)) == {1: [], 2: [1], 3: [1], 4: [1, 2, 3]}
    # 2 R0 exactly is out of range
    assert rf.audible(rf.up([(0.0, 0.0), (5.0, 0.0), (0.0, -5.0), (9.0, 9.0)])) == {
        1: [],
        2: [],
        3: [],
        4: [],
    }


# --- the world model's sensing -----------------------------------------------------------------


def test_world_model_senses_exact_positions_of_audible_agents() -> None:
    from world.model import WorldModel

    sc = scenario({1: [], 2: [1], 3: [1, 2], 4: [1, 2, 3]}, R0=1.0)
    wm = WorldModel(sc)
    wm.poses = [(0.0, 0.0, 0.0), (1.5, 0.0, 0.0), (0.0, 2.5, 1.0), (-1.0, 0.0, 2.0)]
    up, got = wm.sense()
    assert up == RangeFilter.for_scenario(sc).up(wm.positions)
    obs = {i: {n.id: (n.x, n.y) for n in v} for i, v in got.items()}
    assert obs == {1: {}, 2: {1: (0.0, 0.0)}, 3: {}, 4: {1: (0.0, 0.0)}}
    assert all(n.age == 0.0 for v in got.values() for n in v)


def test_world_model_noise_is_seeded_and_only_on_heard_positions() -> None:
    from world.model import WorldModel

    sc = scenario({1: [], 2: [1], 3: [1, 2]}, R0=5.0, noise=0.1, seed=42)
    a, b = WorldModel(sc), WorldModel(sc)

    def sensed(wm: WorldModel) -> dict[int, dict[int, tuple[float, float]]]:
        return {i: {n.id: (n.x, n.y) for n in v} for i, v in wm.sense()[1].items()}

    oa, ob = sensed(a), sensed(b)
    assert oa == ob  # same seed, same noise
    assert oa[1] == {}
    assert set(oa[3]) == {1, 2}
    truth = dict(zip(sc.ids, a.positions, strict=True))
    errs = [
        math.hypot(p[0] - truth[j][0], p[1] - truth[j][1])
        for o in oa.values()
        for j, p in o.items()
    ]
    assert all(0.0 < e < 1.0 for e in errs)  # perturbed, but by ~0.1, not wildly
    later = sensed(a)
    assert later != oa  # fresh noise on each sensing
    other = WorldModel(scenario({1: [], 2: [1], 3: [1, 2]}, R0=5.0, noise=0.1, seed=43))
    assert sensed(other) != oa
