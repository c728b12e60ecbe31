"""A small control law of one's own: go to the goal, and steer and slow around neighbours.

Not the paper's law, and not safe in general: an example of the law interface
(agent/law.py), run with ``[controller] law = "examples.controllers.gotogoal:GoToGoal"``
from the repository root (any importable module will do), in ``fleet sim`` and ``fleet up``.

Each step it heads for the goal, bent away from every neighbour and obstacle closer than
``AVOID`` metres beyond touching (a repulsion falling linearly to zero there), with the speed
k·tanh(distance to the goal) scaled down as the closest of them comes within touching distance
plus ``MARGIN``.

``step_many`` is the same law for every agent that runs it at once (agent/law.py's batched
step, which ``fleet sim`` calls once a step): the goal errors and distances across agents with
numpy, the rest per agent. It makes ``step``'s commands bit for bit, as a batched step must
(an agent process of ``fleet up`` calls ``step``, and its lockstep record equals ``fleet
sim``'s): numpy does only what it rounds as CPython does (+, -, *, / and sqrt, each correctly
rounded), and the per-agent rest (atan2, sin, cos, tanh) is ``step``'s own code.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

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
        return self._command(x, y, theta, ex, ey, math.sqrt(ex * ex + ey * ey), neighbours)

    def _command(
        self,
        x: float,
        y: float,
        theta: float,
        ex: float,
        ey: float,
        dist: float,
        neighbours: Sequence[Neighbour],
    ) -> Command:
        """The command from the goal error (ex, ey) and its length ``dist``."""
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

    @classmethod
    def step_many(
        cls,
        laws: Sequence[GoToGoal],
        t: float,
        x: npt.NDArray[np.float64],
        y: npt.NDArray[np.float64],
        theta: npt.NDArray[np.float64],
        neighbours: Sequence[Sequence[Neighbour]],
    ) -> list[Command]:
        """:meth:`step` of every agent in ``laws`` at once (arrays in, commands out)."""
        ex = np.array([w.gx for w in laws]) - x
        ey = np.array([w.gy for w in laws]) - y
        dist = np.sqrt(ex * ex + ey * ey)
        return [
            w._command(xm, ym, tm, exm, eym, dm, near)
            for w, xm, ym, tm, exm, eym, dm, near in zip(
                laws, x.tolist(), y.tolist(), theta.tolist(), ex.tolist(), ey.tolist(),
                dist.tolist(), neighbours, strict=True,
            )
        ]  # fmt: skip
