"""What an agent knows of its neighbours: the newest position of each, and its age. No I/O.

The radio delivers positions late, out of order or not at all (world/radio.py). An agent keeps,
for each neighbour, the newest position it has by send time, and gives its controller those
that are at most ``neighbour_timeout`` old, in its hearing-list order (the order the sums of
the LBF run in, so ``fleet sim`` and the agent process make the same floats). The agent
process and ``fleet sim`` both use this one class.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence


class NeighbourMemory:
    def __init__(self, hears: Sequence[int], timeout: float, dt: float) -> None:
        self.order = tuple(hears)
        self.timeout = timeout
        self.dt = dt
        #: neighbour id -> (x, y, sim time it was measured)
        self.latest: dict[int, tuple[float, float, float]] = {}

    def receive(self, t: float, nbrs: Iterable[tuple[int, float, float, float]]) -> None:
        """Take the positions of an observation at time ``t``: ``(id, x, y, age)`` each."""
        latest = self.latest
        for j, x, y, age in nbrs:
            ts = t - age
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
        for j in self.order:
            e = latest.get(j)
            if e is not None:
                age = t - e[2]
                if age <= timeout:
                    nbrs[j] = (e[0], e[1])
                    ages.append(floor(age / dt + 0.5))
        return nbrs, ages
