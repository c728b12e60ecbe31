"""The world's ground truth and one step of it, with no I/O.

:class:`WorldModel` holds every pose, senses what each agent may hear (the range filter and
optional position noise), and integrates eq. (1). ``fleet sim`` and the world process both
drive this one class, so both make the same floats.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fleet.config import Scenario
from world.kinematics import Pose, step_all
from world.links import RangeFilter

Obs = dict[int, tuple[float, float]]


class WorldModel:
    def __init__(self, sc: Scenario) -> None:
        self.sc = sc
        self.ids = sc.ids
        self.dt = sc.run.dt
        self.poses: list[Pose] = [(a.start[0], a.start[1], a.start_heading()) for a in sc.agents]
        self.rf = RangeFilter.for_scenario(sc)
        self.noise = sc.sensing.position_noise
        self.rng = np.random.default_rng(sc.run.seed)
        self.step = 0

    @property
    def t(self) -> float:
        return self.step * self.dt

    @property
    def positions(self) -> list[tuple[float, float]]:
        return [(p[0], p[1]) for p in self.poses]

    def sense(self) -> tuple[list[bool], dict[int, list[int]], dict[int, Obs]]:
        """Links up, who hears whom now, and for each agent the positions it receives."""
        pos = self.positions
        up = self.rf.up(pos)
        audible = self.rf.audible(up)
        index = {a: n for n, a in enumerate(self.ids)}
        obs: dict[int, Obs] = {}
        for i in self.ids:
            heard: Obs = {}
            for j in audible[i]:
                px, py = pos[index[j]]
                if self.noise > 0.0:
                    nx, ny = self.rng.normal(0.0, self.noise, 2)
                    px, py = px + float(nx), py + float(ny)
                heard[j] = (px, py)
            obs[i] = heard
        return up, audible, obs

    def advance(self, commands: Sequence[tuple[float, float]]) -> None:
        """Apply one command per agent (in config order) for one step."""
        self.poses = step_all(self.poses, commands, self.dt)
        self.step += 1
