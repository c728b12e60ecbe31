"""An agent's memory of its neighbours (agent/memory.py)."""

from __future__ import annotations

import pytest

from agent.memory import NeighbourMemory


def test_the_newest_by_send_time_wins_whatever_the_arrival_order() -> None:
    m = NeighbourMemory([1, 2], timeout=0.5, dt=0.1)
    m.receive(1.0, [(1, 10.0, 0.0, 0.1)])  # sent at 0.9
    m.receive(1.1, [(1, 20.0, 0.0, 0.3)])  # sent at 0.8: older, arrives later
    nbrs, ages = m.usable(1.1)
    assert nbrs == {1: (10.0, 0.0)}
    assert ages == [2]  # in steps: 0.2 s
    m.receive(1.2, [(1, 30.0, 0.0, 0.0)])
    assert m.usable(1.2)[0] == {1: (30.0, 0.0)}


def test_a_position_older_than_the_timeout_is_dropped() -> None:
    m = NeighbourMemory([1], timeout=0.5, dt=0.01)
    m.receive(0.0, [(1, 1.0, 2.0, 0.0)])
    assert m.usable(0.5) == ({1: (1.0, 2.0)}, [50])  # exactly the timeout: still used
    assert m.usable(0.51) == ({}, [])


def test_neighbours_come_in_hearing_order_whatever_the_delivery_order() -> None:
    m = NeighbourMemory([3, 1, 2], timeout=1.0, dt=0.01)
    m.receive(0.0, [(2, 2.0, 0.0, 0.0), (1, 1.0, 0.0, 0.0), (3, 3.0, 0.0, 0.0)])
    nbrs, ages = m.usable(0.0)
    assert list(nbrs) == [3, 1, 2] and ages == [0, 0, 0]


def test_skewed_clocks_age_each_position_by_the_two_clocks_difference() -> None:
    """Agent 1's clock is 0.2 s ahead and runs 1000 ppm fast; 2's is 0.05 s behind; 3's is
    right. A position of j measured at ts, held by 1 at t, is aged
    clock_1(t) - clock_j(ts), never below 0."""
    clocks = {1: (0.2, 1000.0), 2: (-0.05, 0.0), 3: (0.0, 0.0)}
    m = NeighbourMemory([2, 3], timeout=0.5, dt=0.01, clocks=clocks, me=1)
    m.receive(10.0, [(2, 1.0, 2.0, 0.1), (3, 3.0, 4.0, 0.0)])
    nbrs, ages = m.usable(10.0)
    now = 10.0 + 0.2 + 1000e-6 * 10.0  # 10.21
    want2 = now - (9.9 - 0.05)  # 0.36 s
    want3 = now - 10.0  # 0.21 s
    assert nbrs == {2: (1.0, 2.0), 3: (3.0, 4.0)}
    assert ages == [round(want2 / 0.01), round(want3 / 0.01)]
    # 0.15 s later, 2's position is 0.51 s old by 1's clock: past the timeout, dropped
    nbrs, ages = m.usable(10.15)
    assert list(nbrs) == [3]
    # a clock behind: everything looks newer, a future stamp is new (age 0)
    behind = NeighbourMemory([2], 0.5, 0.01, clocks={4: (-0.3, 0.0), 2: (0.0, 0.0)}, me=4)
    behind.receive(5.0, [(2, 0.0, 0.0, 0.1)])
    assert behind.usable(5.0)[1] == [0]
    assert behind.usable(5.6)[1] == [round((5.3 - 4.9) / 0.01)]


def test_unskewed_clocks_change_no_float() -> None:
    plain = NeighbourMemory([2, 3], 0.5, 0.01)
    none = NeighbourMemory([2, 3], 0.5, 0.01, clocks={}, me=1)
    for m in (plain, none):
        m.receive(1.23, [(2, 1.0, 2.0, 0.07), (3, 5.0, 6.0, 0.31)])
    assert plain.usable(1.4) == none.usable(1.4)
    with pytest.raises(ValueError, match="its own clock"):
        NeighbourMemory([2], 0.5, 0.01, clocks={2: (0.0, 0.0)}, me=1)
