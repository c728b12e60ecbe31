"""An agent's memory of its neighbours (agent/memory.py)."""

from __future__ import annotations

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
