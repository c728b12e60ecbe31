"""The world's ground truth and one step of it, with no I/O.

:class:`WorldModel` holds every pose, senses what each agent may hear (the range filter and
the radio of world/radio.py, with its delays, losses and faults, and optional position noise),
and integrates eq. (1). ``fleet sim`` and the world process both
drive this one class, so both make the same floats.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fleet.core.config import Scenario
from fleet.core.faults import FaultSchedule
from fleet.core.geometry import RangeFilter
from fleet.core.wire import Nbr
from world.kinematics import Pose, step_all
from world.radio import Radio
from world.robots import Actuators

_nbr = tuple.__new__  # Nbr(...) without NamedTuple.__new__'s keyword handling


class WorldModel:
    def __init__(self, sc: Scenario, exact_delays: bool = False) -> None:
        """``exact_delays``: the radio delays messages by their exact delay, not by a whole
        number of steps (a realtime world: see world/radio.py)."""
        self.sc = sc
        self.ids = sc.ids
        self.dt = sc.run.dt
        self.poses: list[Pose] = [(a.start[0], a.start[1], a.start_heading()) for a in sc.agents]
        self.rf = RangeFilter.for_scenario(sc)
        self.noise = sc.sensing.position_noise
        self.rng = np.random.default_rng(sc.run.seed)
        self.step = 0
        self.faults = FaultSchedule.for_scenario(sc)
        self.radio = Radio(sc, self.rf.pairs, self.faults, exact=exact_delays)
        #: each agent's robot (world/robots.py): what it does with its command
        self.actuators = Actuators(sc)
        self._counts = self.radio.counts()
        index = {a: n for n, a in enumerate(self.ids)}
        #: the places of the external robots (``external = true``): their poses are placed
        #: from outside (:meth:`place`), never integrated
        self.external = [index[i] for i in sc.external]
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

    def sense(
        self, off: set[int] | frozenset[int] = frozenset()
    ) -> tuple[list[bool], dict[int, list[Nbr]]]:
        """Step ``self.step``'s links in range, and for each agent the neighbour positions its
        radio delivers now (``Nbr(id, x, y, age)``), in the radio's order (world/radio.py).

        ``off``: agents whose radio is off this step, as their process is dead or frozen (the
        scenario's faults, or a process that is gone): they neither send nor receive."""
        poses = self.poses
        up = self.rf.up(poses)
        if self.radio.perfect and self.noise <= 0.0 and not off:
            return up, self._perfect(up)
        noise = None
        if self.noise > 0.0:
            sigma = self.noise
            normal = self.rng.normal

            def noise() -> tuple[float, float]:
                nx, ny = normal(0.0, sigma, 2)
                return float(nx), float(ny)

        return up, self.radio.transmit(self.step, poses, up, noise, off)

    def air_fates(self) -> bytes:
        """What the air did to each link's last message (fleet.core.wire.AIR_FATES, one byte a
        link; empty: the air and bit errors are off): the supervisor's words for a link that
        went silent."""
        fates = self.radio.air_fates
        return b"" if fates is None else bytes(fates)

    def _perfect(self, up: list[bool]) -> dict[int, list[Nbr]]:
        """The radio with no model and no faults: every position in range, now, with age 0.
        One Nbr per agent heard, shared by every receiver (N objects a step, not N^2)."""
        poses = self.poses
        shared: dict[int, Nbr] = {}
        out: dict[int, list[Nbr]] = {}
        counts = self._counts
        for i, links in self._hearing:
            got: list[Nbr] = []
            for n, j, jj in links:
                if up[n]:
                    c = counts[n]
                    c.sent += 1
                    c.delivered += 1
                    nb = shared.get(j)
                    if nb is None:
                        p = poses[jj]
                        nb = shared[j] = _nbr(Nbr, (j, p[0], p[1], 0.0))
                    got.append(nb)
            out[i] = got
        return out

    def advance(self, commands: Sequence[Sequence[float]]) -> None:
        """Apply one command per agent (in config order) for one step: ``(u, omega, ...)``."""
        if self.actuators.identity:
            poses = step_all(self.poses, commands, self.dt)
        else:
            poses = self.actuators.step(self.poses, commands, self.dt)
        for n in self.external:  # a real robot moves by itself
            poses[n] = self.poses[n]
        self.poses = poses
        self.step += 1

    def place(self, agent_id: int, pose: Pose) -> None:
        """Put an external robot where its own pose says it is."""
        self.poses[self.ids.index(agent_id)] = pose
