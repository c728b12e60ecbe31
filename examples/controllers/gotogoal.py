"""A small control law of one's own: go to the goal, and steer and slow around neighbours.

Not the paper's law, and not safe in general: an example of the law interface
(agent/law.py), run with ``[controller] law = "examples.controllers.gotogoal:GoToGoal"``
from the repository root (any importable module will do), in ``fleet sim`` and ``fleet up``.

Each step it heads for the goal, bent away from every neighbour and obstacle closer than
``AVOID`` metres beyond touching (a repulsion falling linearly to zero there), with the speed
k·tanh(distance to the goal) scaled down as the closest of them comes within touching distance
plus ``MARGIN``.

``step_many`` is the same law for every agent that runs it at once (agent/law.py's batched
step, which ``fleet sim`` calls once a step): the goal terms across agents with numpy, the
neighbours and obstacles, ragged, per agent. It makes ``step``'s commands (to the last bit or
two: numpy's hypot, atan2, sin and cos are not CPython's math).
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
        dist = math.hypot(ex, ey)
        vx, vy = (ex / dist, ey / dist) if dist > 1e-9 else (0.0, 0.0)
        px, py, scale = self._scale_and_push(x, y, neighbours)
        vx += px
        vy += py
        phi = math.atan2(vy, vx) if (vx or vy) else theta
        err = math.atan2(math.sin(phi - theta), math.cos(phi - theta))
        u = self.k * math.tanh(dist) * min(1.0, scale)
        return Command(u, self.lam * err, dist, phi, 0)

    def _scale_and_push(
        self, x: float, y: float, neighbours: Sequence[Neighbour]
    ) -> tuple[float, float, float]:
        """The repulsion (dvx, dvy) of the neighbours and obstacles near, and the speed scale."""
        vx = vy = 0.0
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
        return vx, vy, scale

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
        gx = np.array([w.gx for w in laws])
        gy = np.array([w.gy for w in laws])
        k = np.array([w.k for w in laws])
        lam = np.array([w.lam for w in laws])
        ex, ey = gx - x, gy - y
        dist = np.hypot(ex, ey)
        far = dist > 1e-9
        safe = np.where(far, dist, 1.0)
        vx = np.where(far, ex / safe, 0.0)
        vy = np.where(far, ey / safe, 0.0)
        scale = np.ones(len(laws))
        for m, (w, near) in enumerate(zip(laws, neighbours, strict=True)):
            px, py, sc = w._scale_and_push(float(x[m]), float(y[m]), near)
            vx[m] += px
            vy[m] += py
            scale[m] = sc
        moving = (vx != 0.0) | (vy != 0.0)
        phi = np.where(moving, np.arctan2(vy, vx), theta)
        err = np.arctan2(np.sin(phi - theta), np.cos(phi - theta))
        u = k * np.tanh(dist) * np.minimum(1.0, scale)
        omega = lam * err
        return [
            Command(float(u[m]), float(omega[m]), float(dist[m]), float(phi[m]), 0)
            for m in range(len(laws))
        ]
