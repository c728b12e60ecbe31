"""What an agent knows of its neighbours: the newest position of each, and its age. No I/O.

The radio delivers positions late, out of order or not at all (world/radio.py). An agent keeps,
for each neighbour, the newest position it has by send time, and gives its controller those
that are at most ``neighbour_timeout`` old, in its hearing-list order (the order the sums of
the LBF run in, so ``fleet sim`` and the agent process make the same floats). The agent
process and ``fleet sim`` both use this one class.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence


def clock_time(t: float, clock: tuple[float, float]) -> float:
    """What a clock of (offset s, drift ppm) reads at sim time t."""
    offset, drift_ppm = clock
    return t + offset + drift_ppm * 1e-6 * t


class NeighbourMemory:
    """``clocks`` (``Scenario.clocks``: this agent's and its neighbours' (offset, drift_ppm),
    keyed by id, ``me`` its own): with skewed clocks, each position is stamped by its
    sender's clock and aged by this agent's, as a real robot ages a stamped message, so an
    age is off by the two clocks' difference (a position stamped in this agent's future is
    taken as new: age 0). Without, stamps and ages are sim time's."""

    def __init__(
        self,
        hears: Sequence[int],
        timeout: float,
        dt: float,
        clocks: Mapping[int, tuple[float, float]] | None = None,
        me: int | None = None,
    ) -> None:
        self.order = tuple(hears)
        self.timeout = timeout
        self.dt = dt
        #: neighbour id -> (x, y, its stamp: the sim time it was measured, or with skewed
        #: clocks the sender's clock then)
        self.latest: dict[int, tuple[float, float, float]] = {}
        self._clocks = dict(clocks or {})
        if self._clocks and me not in self._clocks:
            raise ValueError(f"clocks for agent {me}: its own clock is not among them")
        self._mine = self._clocks.get(me) if me is not None else None

    def receive(self, t: float, nbrs: Iterable[tuple[int, float, float, float]]) -> None:
        """Take the positions of an observation at time ``t``: ``(id, x, y, age)`` each."""
        latest = self.latest
        clocks = self._clocks
        for j, x, y, age in nbrs:
            ts = t - age
            if clocks:
                ts = clock_time(ts, clocks.get(j, (0.0, 0.0)))
            old = latest.get(j)
            if old is None or ts > old[2]:
                latest[j] = (x, y, ts)

    def usable(self, t: float) -> tuple[dict[int, tuple[float, float]], list[int]]:
        """The positions the controller may use at time ``t`` and their ages in steps of dt,
        in hearing order: each neighbour's newest, if it is no older than the timeout. (Every
        position is of a step, so an age is a whole number of steps.)"""
        latest = self.latest
        timeout = self.timeout
        dt = self.dt
        floor = math.floor
        nbrs: dict[int, tuple[float, float]] = {}
        ages: list[int] = []
        skewed = self._mine is not None
        now = clock_time(t, self._mine) if self._mine is not None else t
        for j in self.order:
            e = latest.get(j)
            if e is not None:
                age = now - e[2]
                if skewed and age < 0.0:
                    age = 0.0  # stamped in this agent's future
                if age <= timeout:
                    nbrs[j] = (e[0], e[1])
                    ages.append(floor(age / dt + 0.5))
        return nbrs, ages
