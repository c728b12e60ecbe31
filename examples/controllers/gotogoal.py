"""A small control law of one's own: go to the goal, and steer and slow around neighbours.

Not the paper's law, and not safe in general: an example of the law interface
(agent/law.py), run with ``[controller] law = "examples.controllers.gotogoal:GoToGoal"``
from the repository root (any importable module will do), in ``fleet sim`` and ``fleet up``.

Each step it heads for the goal, bent away from every neighbour and obstacle closer than
``AVOID`` metres beyond touching (a repulsion falling linearly to zero there), with the speed
k·tanh(distance to the goal) scaled down as the closest of them comes within touching distance
plus ``MARGIN``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from agent.law import LawSpec, Neighbour
from fleet.core.control import Command

#: neighbours closer than this bend the heading away (m)
AVOID = 1.5
#: the speed falls to 0 this far beyond touching (m)
MARGIN = 0.3


class GoToGoal:
    def __init__(self, spec: LawSpec) -> None:
        p = spec.params
        self.gx, self.gy = p.goal
        self.k = p.k
        self.lam = p.lam
        self.radius = p.radius
        self.radii = dict(p.neighbour_radius)
        # the obstacles, as (centre x, centre y, the distance that touches): the static circles
        # with s = +1 (s = -1 is the disc O, which this law does not try to stay in)
        self.obstacles = [(px, py, d) for px, py, d, sgn in p.static if sgn > 0]

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command:
        ex, ey = self.gx - x, self.gy - y
        dist = math.hypot(ex, ey)
        vx, vy = (ex / dist, ey / dist) if dist > 1e-9 else (0.0, 0.0)
        scale = 1.0
        others = [(n.x, n.y, self.radius + self.radii.get(n.id, self.radius)) for n in neighbours]
        for ox, oy, touch in others + self.obstacles:
            dx, dy = x - ox, y - oy
            d = math.hypot(dx, dy)
            if d < 1e-9:
                continue
            if d < AVOID + touch:
                w = (AVOID + touch - d) / AVOID
                vx += 2.0 * w * dx / d
                vy += 2.0 * w * dy / d
            scale = min(scale, max(0.0, (d - touch) / MARGIN))
        phi = math.atan2(vy, vx) if (vx or vy) else theta
        err = math.atan2(math.sin(phi - theta), math.cos(phi - theta))
        u = self.k * math.tanh(dist) * min(1.0, scale)
        return Command(u, self.lam * err, dist, phi, 0)
