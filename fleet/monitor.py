"""Safety monitor: the constraint values of every step, and the events they imply.

Pure bookkeeping over ground-truth positions, shared by ``fleet sim`` and the supervisor so
that both derive the same numbers and events from the same trajectory.

Constraints (all evaluated on ground truth, whoever hears whom):
  * ``c_ij`` for every unordered agent pair, eq. (2), with d = r_i + r_j;
  * ``c_im`` for every agent and obstacle, with d = r_i + r_obstacle (Remark 2);
  * ``c_i0`` for every agent, eq. (5), with the disc O.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

from agent.lbf import Circle, circle_c
from fleet.config import Scenario
from world.links import RangeFilter

VIOLATION = "violation"
LINK_DROP = "link_drop"
LINK_RESTORED = "link_restored"
GOAL_REACHED = "goal_reached"
COMMAND_MISSING = "command_missing"
AGENT_LOST = "agent_lost"
EVENT_KINDS = (VIOLATION, LINK_DROP, LINK_RESTORED, GOAL_REACHED, COMMAND_MISSING, AGENT_LOST)


@dataclass(frozen=True)
class Event:
    step: int
    t: float
    kind: str
    agents: tuple[int, ...]
    detail: str
    value: float | None = None
    obstacle: int | None = None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["agents"] = list(self.agents)
        return d

    def line(self) -> str:
        who = "-".join(str(a) for a in self.agents)
        ob = f" obstacle {self.obstacle}" if self.obstacle is not None else ""
        return f"step {self.step} t={self.t:.3f}s {self.kind}: agents {who}{ob}: {self.detail}"


@dataclass(frozen=True)
class Layout:
    """The order of the arrays in every constraints message."""

    ids: tuple[int, ...]
    agent_pairs: tuple[tuple[int, int], ...]
    obstacle_pairs: tuple[tuple[int, int], ...]  # (agent id, obstacle index)
    links: tuple[tuple[int, int], ...]  # (i, j): i may hear j

    @classmethod
    def for_scenario(cls, sc: Scenario) -> Layout:
        ids = sc.ids
        return cls(
            ids=ids,
            agent_pairs=tuple((ids[a], ids[b]) for a in range(len(ids)) for b in range(a + 1, len(ids))),
            obstacle_pairs=tuple((i, m) for i in ids for m in range(len(sc.obstacles))),
            links=sc.hearing_pairs(),
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "ids": list(self.ids),
            "agent_pairs": [list(p) for p in self.agent_pairs],
            "obstacle_pairs": [list(p) for p in self.obstacle_pairs],
            "links": [list(p) for p in self.links],
        }


@dataclass
class StepCheck:
    c_agents: list[float]
    c_obstacles: list[float]
    c_region: list[float]
    links: list[bool]
    events: list[Event]


@dataclass
class Monitor:
    """Feed it every step; it returns the constraint values and the new events."""

    sc: Scenario
    layout: Layout = field(init=False)
    rf: RangeFilter = field(init=False)
    _violated: set[tuple[str, int, int]] = field(default_factory=set)
    _link_state: list[str] = field(default_factory=list)  # "up" | "out_of_range" | "silent"
    _reached: set[int] = field(default_factory=set)
    min_c_agents: float = math.inf
    min_c_obstacles: float = math.inf
    min_c_region: float = math.inf
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sc = self.sc
        self.layout = Layout.for_scenario(sc)
        self.rf = RangeFilter.for_scenario(sc)
        index = {a: n for n, a in enumerate(sc.ids)}
        rad = [a.radius for a in sc.agents]
        self._pairs = [(index[i], index[j], rad[index[i]] + rad[index[j]]) for i, j in self.layout.agent_pairs]
        self._obs: list[tuple[int, Circle]] = [
            (index[i], (sc.obstacles[m].center[0], sc.obstacles[m].center[1],
                        rad[index[i]] + sc.obstacles[m].radius, 1.0))
            for i, m in self.layout.obstacle_pairs
        ]
        cx, cy = sc.region.center
        self._region: list[Circle] = [(cx, cy, sc.region.R0 - r, -1.0) for r in rad]
        self._goals = [(a.goal[0], a.goal[1]) for a in sc.agents]
        self._tol = sc.run.goal_tolerance
        self._link_state = ["up"] * len(self.layout.links)
        self.counts = dict.fromkeys(EVENT_KINDS, 0)
        self._all_within = False

    def emit(self, ev: Event, out: list[Event]) -> None:
        self.counts[ev.kind] = self.counts.get(ev.kind, 0) + 1
        out.append(ev)

    def _check(self, key: tuple[str, int, int], c: float, ev: Event, out: list[Event]) -> None:
        if c < 0.0:
            if key not in self._violated:
                self._violated.add(key)
                self.emit(ev, out)
        elif key in self._violated:
            self._violated.discard(key)

    def observe(
        self,
        step: int,
        t: float,
        positions: Sequence[tuple[float, float]],
        received: Mapping[int, Sequence[int]] | None = None,
        up: list[bool] | None = None,
    ) -> StepCheck:
        """Check one step. ``received``: what each agent reports it heard (None: as sent)."""
        events: list[Event] = []
        ids = self.layout.ids
        c_agents = []
        for a, b, d in self._pairs:
            pa = positions[a]
            pb = positions[b]
            dx = pa[0] - pb[0]
            dy = pa[1] - pb[1]
            c = dx * dx + dy * dy - d * d
            c_agents.append(c)
            if c < 0.0 or ("a", a, b) in self._violated:
                self._check(("a", a, b), c,
                            Event(step, t, VIOLATION, (ids[a], ids[b]), f"collision: c_ij = {c:.6g} < 0", c),
                            events)
        c_obstacles = []
        for n, (a, circ) in enumerate(self._obs):
            c = circle_c(positions[a][0], positions[a][1], circ)
            c_obstacles.append(c)
            if c < 0.0 or ("o", a, n) in self._violated:
                m = self.layout.obstacle_pairs[n][1]
                self._check(("o", a, n), c,
                            Event(step, t, VIOLATION, (ids[a],), f"obstacle: c = {c:.6g} < 0", c, m),
                            events)
        c_region = []
        for a, circ in enumerate(self._region):
            c = circle_c(positions[a][0], positions[a][1], circ)
            c_region.append(c)
            if c < 0.0 or ("r", a, 0) in self._violated:
                self._check(("r", a, 0), c,
                            Event(step, t, VIOLATION, (ids[a],), f"left the disc O: c_i0 = {c:.6g} < 0", c),
                            events)
        if c_agents:
            self.min_c_agents = min(self.min_c_agents, min(c_agents))
        if c_obstacles:
            self.min_c_obstacles = min(self.min_c_obstacles, min(c_obstacles))
        if c_region:
            self.min_c_region = min(self.min_c_region, min(c_region))

        if up is None:
            up = self.rf.up(positions)
        for n, ((i, j), ok) in enumerate(zip(self.layout.links, up, strict=True)):
            if not ok:
                state = "out_of_range"
            elif received is not None and j not in received.get(i, ()):
                state = "silent"
            else:
                state = "up"
            prev = self._link_state[n]
            if state != prev:
                self._link_state[n] = state
                if state == "out_of_range":
                    pi, pj = positions[ids.index(i)], positions[ids.index(j)]
                    dist = math.hypot(pi[0] - pj[0], pi[1] - pj[1])
                    self.emit(Event(step, t, LINK_DROP, (i, j),
                                    f"agent {i} no longer hears {j}: out of range "
                                    f"(distance {dist:.4g} >= 2 R0 = {self.rf.range:g})", dist), events)
                elif state == "silent":
                    self.emit(Event(step, t, LINK_DROP, (i, j),
                                    f"agent {i} no longer hears {j}: its messages stopped arriving"),
                              events)
                else:
                    self.emit(Event(step, t, LINK_RESTORED, (i, j), f"agent {i} hears {j} again"),
                              events)

        within = 0
        for a, (gx, gy) in enumerate(self._goals):
            p = positions[a]
            err = math.hypot(p[0] - gx, p[1] - gy)
            if err <= self._tol:
                within += 1
            if ids[a] in self._reached:
                continue
            if err <= self._tol:
                self._reached.add(ids[a])
                self.emit(Event(step, t, GOAL_REACHED, (ids[a],), f"within {self._tol:g} of its goal",
                                err), events)
        self._all_within = within == len(ids)
        return StepCheck(c_agents, c_obstacles, c_region, up, events)

    def all_reached(self) -> bool:
        """Is every agent within the goal tolerance at the last observed step?"""
        return self._all_within

    def errors(self, positions: Sequence[tuple[float, float]]) -> list[float]:
        return [math.hypot(p[0] - g[0], p[1] - g[1]) for p, g in zip(positions, self._goals, strict=True)]
