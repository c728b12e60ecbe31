"""The spatial grid gives every near pair and each agent's least c exactly as the all-pairs
loop does: the same pairs, in the same order, with the same floats."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.core.grid import Grid, close_pairs, least_c


def _brute(
    x: np.ndarray, y: np.ndarray, r: np.ndarray, near: float
) -> tuple[list[tuple[int, int, float]], list[float]]:
    n = x.shape[0]
    pairs: list[tuple[int, int, float]] = []
    least = [math.inf] * n
    for i in range(n):
        for j in range(i + 1, n):
            dx = float(x[i]) - float(x[j])
            dy = float(y[i]) - float(y[j])
            d = float(r[i]) + float(r[j])
            c = dx * dx + dy * dy - d * d
            if not c >= near:
                pairs.append((i, j, c))
            for k in (i, j):
                if c < least[k] or c != c:
                    least[k] = c
    return pairs, least


def _same(a: float, b: float) -> bool:
    return a == b or (a != a and b != b)


@pytest.mark.parametrize("seed", range(40))
def test_close_pairs_and_least_c_are_the_all_pairs_values(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 70))
    spread = float(rng.choice([0.5, 3.0, 40.0]))
    x = rng.uniform(-spread, spread, n)
    y = rng.uniform(-spread, spread, n)
    r = rng.uniform(0.05, 0.6, n) if seed % 2 else np.full(n, 0.2)
    if seed % 5 == 0 and n > 3:
        x[1] = math.nan
    if seed % 7 == 0 and n > 4:
        y[2] = math.inf
    near = float(rng.choice([0.0, 1.0, 6.0]))
    pairs, least = _brute(x, y, r, near)
    a, b, c = close_pairs(x, y, r, near)
    got = list(zip(a.tolist(), b.tolist(), c.tolist(), strict=True))
    assert [p[:2] for p in got] == [p[:2] for p in pairs]
    assert all(_same(g[2], e[2]) for g, e in zip(got, pairs, strict=True))
    lc = least_c(x, y, r, near).tolist()
    assert all(_same(g, e) for g, e in zip(lc, least, strict=True)), (lc, least)


def test_least_c_finds_a_lone_agent_far_from_the_rest() -> None:
    """An agent far from every other (no near pair) still gets its exact least c."""
    x = np.array([0.0, 0.5, 1000.0, -3.0])
    y = np.array([0.0, 0.0, 7.0, 0.0])
    r = np.array([0.2, 0.3, 0.2, 1.0])
    _, least = _brute(x, y, r, 1.0)
    assert least_c(x, y, r, 1.0).tolist() == least


def test_a_sparse_grid_looks_cells_up_by_search() -> None:
    """Points spread over far more cells than there are points use the searched table, and
    give the same pairs."""
    x = np.array([0.0, 0.1, 1e6, 1e6 + 0.1, -5e5])
    y = np.array([0.0, 0.0, 1e6, 1e6, 3.0])
    grid = Grid(x, y, 1.0)
    assert not grid._dense
    a, b = grid.pairs()
    assert sorted(zip(a.tolist(), b.tolist(), strict=True)) == [(0, 1), (2, 3)]


def test_one_agent_has_no_pair_and_an_infinite_least_c() -> None:
    x = np.array([1.0])
    a, _, _ = close_pairs(x, x, np.array([0.2]), 1.0)
    assert a.shape == (0,)
    assert least_c(x, x, np.array([0.2]), 1.0).tolist() == [math.inf]


def test_a_bad_cell_is_refused() -> None:
    with pytest.raises(ValueError, match="grid cell"):
        Grid(np.zeros(2), np.zeros(2), 0.0)
