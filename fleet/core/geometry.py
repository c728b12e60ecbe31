"""Shared geometry: angles, circle constraints and the 2*R0 range filter. Pure functions.

The range filter: who hears whom, given the hearing lists and the 2*R0 range.

A link i <- j is up while agent i may hear agent j (its ``hears`` list) and their distance
is below the wireless range ``2 R0`` (Sec. II-A). Pure functions of the positions, used by
``fleet sim``, the world process and the supervisor alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # an agent process never loads the scenario's models through here
    from fleet.core.config import Scenario

TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, TWO_PI)
    if w < 0.0:
        w += TWO_PI
    w -= math.pi
    if w == -math.pi:
        return math.pi
    return w


# A circle constraint: (px, py, d, s) with s = +1 (stay out: collision) or -1 (stay in: region).
Circle = tuple[Any, Any, float, float]


def circle_c(x: float, y: float, circle: Circle) -> float:
    """The constraint value c of eq. (2) (s = +1) or eq. (5) (s = -1)."""
    px, py, d, s = circle
    dx = x - px
    dy = y - py
    return float(s * (dx * dx + dy * dy - d * d))


#: above this many allowed links the filter runs with numpy
VECTOR_THRESHOLD = 256


class RangeFilter:
    """Which allowed links are up at given positions."""

    def __init__(self, ids: Sequence[int], pairs: Sequence[tuple[int, int]], wireless_range: float):
        self.ids = tuple(ids)
        self.pairs = tuple(pairs)
        self.range = wireless_range
        index = {a: n for n, a in enumerate(self.ids)}
        self._idx = [(index[i], index[j]) for i, j in self.pairs]
        self._r2 = wireless_range * wireless_range
        import numpy as np  # here, not at the top: an agent process never needs it

        self._ii = np.array([p[0] for p in self._idx], dtype=np.intp)
        self._jj = np.array([p[1] for p in self._idx], dtype=np.intp)

    @classmethod
    def for_scenario(cls, sc: Scenario) -> RangeFilter:
        return cls(sc.ids, sc.hearing_pairs(), 2.0 * sc.region.R0)

    def up(self, positions: Sequence[Sequence[float]]) -> list[bool]:
        """For each allowed pair, in order: is the link up (distance < 2 R0)?

        ``positions[n]`` starts with the x and y of agent ``ids[n]`` (a pose will do)."""
        if len(self._idx) < VECTOR_THRESHOLD:
            r2 = self._r2
            out: list[bool] = []
            append = out.append
            for a, b in self._idx:
                pa = positions[a]
                pb = positions[b]
                dx = pa[0] - pb[0]
                dy = pa[1] - pb[1]
                append(dx * dx + dy * dy < r2)
            return out
        import numpy as np

        arr = np.asarray([(p[0], p[1]) for p in positions], dtype=np.float64)
        d = arr[self._ii] - arr[self._jj]
        flags: list[bool] = ((d * d).sum(axis=1) < self._r2).tolist()
        return flags

    def audible(self, up: Sequence[bool]) -> dict[int, list[int]]:
        """For each agent, the ids it hears now, in hearing-list order."""
        out: dict[int, list[int]] = {i: [] for i in self.ids}
        for (i, j), ok in zip(self.pairs, up, strict=True):
            if ok:
                out[i].append(j)
        return out


#: a disc that may stand between two agents: (centre x, centre y, radius)
Disc = tuple[float, float, float]


def segment_blockers(
    ax: float, ay: float, bx: float, by: float, discs: Sequence[Disc]
) -> list[int]:
    """The indices of the discs the straight segment from (ax, ay) to (bx, by) crosses: those
    whose centre is nearer to the segment than their radius (a segment that only touches a
    disc is not blocked). Used by the radio's line of sight (``[links] los``) and by the
    supervisor, which names the obstacle that cut a link."""
    out: list[int] = []
    ux = bx - ax
    uy = by - ay
    uu = ux * ux + uy * uy
    lo_x, hi_x = (ax, bx) if ax < bx else (bx, ax)
    lo_y, hi_y = (ay, by) if ay < by else (by, ay)
    for n, (cx, cy, r) in enumerate(discs):
        # a disc wholly beside the segment's bounding box is at least r from it: not crossed
        if cx + r <= lo_x or cx - r >= hi_x or cy + r <= lo_y or cy - r >= hi_y:
            continue
        wx = cx - ax
        wy = cy - ay
        t = 0.0 if uu == 0.0 else (wx * ux + wy * uy) / uu
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        dx = wx - t * ux
        dy = wy - t * uy
        if dx * dx + dy * dy < r * r:
            out.append(n)
    return out
