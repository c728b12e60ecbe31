"""The world's ground truth and one step of it, with no I/O.

:class:`WorldModel` holds every pose, senses what each agent may hear (the range filter and
optional position noise), and integrates eq. (1). ``fleet sim`` and the world process both
drive this one class, so both make the same floats.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fleet.core.config import Scenario
from fleet.core.geometry import RangeFilter
from world.kinematics import Pose, step_all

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
        index = {a: n for n, a in enumerate(self.ids)}
        # for each agent (config order): its links as (link number, id heard, its index), in
        # link order (the order RangeFilter.audible lists them)
        self._hearing: list[tuple[int, list[tuple[int, int, int]]]] = [
            (i, [(n, j, index[j]) for n, (h, j) in enumerate(self.rf.pairs) if h == i])
            for i in self.ids
        ]

    @property
    def t(self) -> float:
        return self.step * self.dt

    @property
    def positions(self) -> list[tuple[float, float]]:
        return [(p[0], p[1]) for p in self.poses]

    def sense(self) -> tuple[list[bool], dict[int, list[int]], dict[int, Obs]]:
        """Links up, who hears whom now, and for each agent the positions it receives.

        The same as ``RangeFilter.audible`` plus a lookup per heard agent: each agent's heard
        ids in hearing-list order, the noise (if any) drawn in that order too.
        """
        poses = self.poses
        up = self.rf.up(poses)
        audible: dict[int, list[int]] = {}
        obs: dict[int, Obs] = {}
        if self.noise > 0.0:
            noise = self.noise
            normal = self.rng.normal
            for i, links in self._hearing:
                heard_ids: list[int] = []
                heard: Obs = {}
                for n, j, jj in links:
                    if up[n]:
                        heard_ids.append(j)
                        p = poses[jj]
                        nx, ny = normal(0.0, noise, 2)
                        heard[j] = (p[0] + float(nx), p[1] + float(ny))
                audible[i] = heard_ids
                obs[i] = heard
            return up, audible, obs
        pos = [(p[0], p[1]) for p in poses]
        for i, links in self._hearing:
            heard_ids = []
            heard = {}
            for n, j, jj in links:
                if up[n]:
                    heard_ids.append(j)
                    heard[j] = pos[jj]
            audible[i] = heard_ids
            obs[i] = heard
        return up, audible, obs

    def advance(self, commands: Sequence[Sequence[float]]) -> None:
        """Apply one command per agent (in config order) for one step: ``(u, omega, ...)``."""
        self.poses = step_all(self.poses, commands, self.dt)
        self.step += 1
