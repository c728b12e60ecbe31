"""Safety monitor: the constraint values of every step, and the events they imply.

Pure bookkeeping over ground-truth positions, shared by ``fleet sim`` and the supervisor so
that both derive the same numbers and events from the same trajectory.

Constraints (all evaluated on ground truth, whoever hears whom):
  * ``c_ij`` for every unordered agent pair, eq. (2), with d = r_i + r_j;
  * ``c_im`` for every agent and obstacle, with d = r_i + r_obstacle (Remark 2);
  * ``c_i0`` for every agent, eq. (5), with the disc O.

What a step yields is O(N): per agent its least c_ij (over every other agent), its least c_im
and its c_i0, and the *near* pairs, whose c is below ``[record] near_c`` (every violation is
one). From :data:`GRID_AGENTS` agents on, the pairs are found with the spatial grid of
:mod:`fleet.core.grid` (O(N x neighbours)); below, every pair is looked at: the same floats.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from fleet.core.config import Scenario
from fleet.core.faults import FaultSchedule
from fleet.core.geometry import RangeFilter, segment_blockers
from fleet.core.grid import close_pairs, least_c
from fleet.core.wire import Event, Hearing, Layout, LinkCount, LinkStat, layout_for

VIOLATION = "violation"
LINK_DROP = "link_drop"
LINK_RESTORED = "link_restored"
GOAL_REACHED = "goal_reached"
COMMAND_MISSING = "command_missing"
AGENT_LOST = "agent_lost"
AGENT_REJOINED = "agent_rejoined"
STEPS_MISSED = "steps_missed"
FAULT = "fault"
FAULT_END = "fault_end"
CONTROLLER_ERROR = "controller_error"
#: from this many agents on, the pair checks use the spatial grid and numpy (the same floats)
GRID_AGENTS = 32

EVENT_KINDS = (
    VIOLATION,
    LINK_DROP,
    LINK_RESTORED,
    GOAL_REACHED,
    COMMAND_MISSING,
    AGENT_LOST,
    AGENT_REJOINED,
    FAULT,
    FAULT_END,
    CONTROLLER_ERROR,
    STEPS_MISSED,
)
#: what a violation between agents was seen with (Event.data): each agent that may hear the
#: other used a position of it at most one step old / one older / none at all; "unheard":
#: neither may hear the other; "static": an obstacle or the disc O, which every agent knows
DATA_KINDS = ("fresh", "stale", "missing", "unheard", "static")


def violation_kind(ev: Event) -> str:
    """What a violation event is of: ``agents`` (a pair), ``obstacles`` or ``region``."""
    if ev.obstacle is not None:
        return "obstacles"
    return "agents" if len(ev.agents) == 2 else "region"


#: who avoids whom in a pair: both hear each other, one hears the other, or neither
PAIR_HEARINGS = ("mutual", "one_way", "unheard")


def pair_hearing(sc: Scenario, i: int, j: int) -> str:
    """``mutual``, ``one_way`` or ``unheard``: which of agents i and j may hear the other."""
    n = (i in sc.hears(j)) + (j in sc.hears(i))
    return PAIR_HEARINGS[2 - n]


def _knew(h: Hearing) -> str:
    if not h.used:
        why = "in range, messages lost" if h.in_range else "out of range"
        if h.in_range and h.los is not None:
            why = f"in range, {h.los}"
        return f"{h.hearer} had no position of {h.heard} ({why})"
    age = "" if h.age is None else f" {h.age:.3g} s old"
    return f"{h.hearer} used a position of {h.heard}{age}"


Near = list[tuple[int, int, float]]


@dataclass
class StepCheck:
    """What :meth:`Monitor.observe` found at a step: per agent (layout order) the least c
    over the other agents, over the obstacles, and c_i0; the near pairs (agent indices, c);
    the links' up flags and the new events."""

    min_c_agents: list[float]
    min_c_obstacles: list[float]
    c_region: list[float]
    near: Near
    near_obstacles: Near
    links: list[bool]
    events: list[Event]


def _least(values: Sequence[float], keep: Sequence[bool] | None = None) -> float:
    """The least of ``values`` that is not NaN (inf if none), over ``keep`` only if given."""
    lo = math.inf
    for n, v in enumerate(values):
        if v < lo and (keep is None or keep[n]):
            lo = v
    return lo


def _unsafe(values: Sequence[float]) -> bool:
    """Is any value negative or NaN (not known to be safe)?"""
    return not all(v >= 0.0 for v in values)


@dataclass
class Monitor:
    """Feed it every step; it returns the constraint values and the new events."""

    sc: Scenario
    layout: Layout = field(init=False)
    rf: RangeFilter = field(init=False)
    _violated: set[tuple[str, int, int]] = field(default_factory=set)
    _link_state: list[str] = field(default_factory=list)  # "up" | "out_of_range" | "silent"
    min_c_agents: float = math.inf
    min_c_obstacles: float = math.inf
    min_c_region: float = math.inf
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        sc = self.sc
        self.layout = layout_for(sc)
        self.rf = RangeFilter.for_scenario(sc)
        #: the allowed links (i, j), i may hear j: the order of every ``up`` list
        self.links = list(self.rf.pairs)
        ids = list(sc.ids)
        n = len(ids)
        index = {a: k for k, a in enumerate(ids)}
        self._index = index
        rad = [a.radius for a in sc.agents]
        self._near = sc.record.near_c
        self._grid = n >= GRID_AGENTS
        self._rad = np.array(rad, dtype=np.float64)
        # every pair (a < b) with d*d, for the plain loop (small fleets only)
        self._pair_dd = (
            []
            if self._grid
            else [
                (a, b, (rad[a] + rad[b]) * (rad[a] + rad[b]))
                for a in range(n)
                for b in range(a + 1, n)
            ]
        )
        obs = sc.obstacles
        self._ob_x = np.array([o.center[0] for o in obs], dtype=np.float64)
        self._ob_y = np.array([o.center[1] for o in obs], dtype=np.float64)
        ob_d = np.array([[r + o.radius for o in obs] for r in rad], dtype=np.float64)
        self._ob_dd = (ob_d * ob_d).reshape(n, len(obs))
        # (agent, m, px, py, d*d) for the plain loop
        self._circ_obs = [
            (a, m, o.center[0], o.center[1], (rad[a] + o.radius) * (rad[a] + o.radius))
            for a in range(n)
            for m, o in enumerate(obs)
        ]
        self._proximity = [a.proximity for a in sc.agents]
        self._all_proximity = all(self._proximity)
        cx, cy = sc.region.center
        self._cx, self._cy = cx, cy
        self._rg_dd = [(sc.region.R0 - r) * (sc.region.R0 - r) for r in rad]
        self._rg_dd_arr = np.array(self._rg_dd, dtype=np.float64)
        self._goals = [(a.goal[0], a.goal[1]) for a in sc.agents]
        self._tol = sc.run.goal_tolerance
        nl = len(self.links)
        self._link_state = ["up"] * nl
        self.counts = dict.fromkeys(EVENT_KINDS, 0)
        #: violations by what was violated: between agents, with an obstacle, of the disc O
        self.violation_kinds = {"agents": 0, "obstacles": 0, "region": 0}
        #: violations between agents by the pair's hearing (:func:`pair_hearing`)
        self.violation_pairs = dict.fromkeys(PAIR_HEARINGS, 0)
        #: the first step at which every agent was within tolerance of its goal (None: never)
        self.reached_step: int | None = None
        self._all_within = False
        # the links' up flags when every state is "up" or "out_of_range" (None otherwise,
        # and before the first step, whose links are always looked at)
        self._link_up: list[bool] | None = None
        self._ever_up = [False] * nl  # was the link in range at some step observed?
        self._reached_at = [False] * n
        self.faults = FaultSchedule.for_scenario(sc)
        self._link_index = {pair: k for k, pair in enumerate(self.links)}
        # who may hear whom, without expanding hears = "all" into sets
        self._hears_all = {a.id for a in sc.agents if a.hears == "all"}
        self._hears = {a.id: frozenset(a.hears) for a in sc.agents if a.hears != "all"}
        self._dt = sc.run.dt
        self._grace = sc.network.neighbour_timeout
        self._age_sum = [0] * nl  # in steps
        self._age_n = [0] * nl
        self._age_max = [0] * nl
        self._stopped_prev: set[int] = set()
        self._gone: set[int] = set()
        #: agents out of touch now, with the step and time their token went
        self._away: dict[int, tuple[int, float]] = {}
        self._rejoin_timeout = sc.network.rejoin_timeout
        #: this step's heard lists and ages, by agent id (None: as sent)
        self._received: Mapping[int, Sequence[int]] | None = None
        self._ages: Mapping[int, Sequence[int]] | None = None
        self._up: list[bool] = []
        self._positions: Sequence[Sequence[float]] = []
        #: [links] line_of_sight: the obstacles that can stand in a link's line of sight (none: off)
        self._los = sc.links.line_of_sight
        self._los_discs = (
            [(o.center[0], o.center[1], o.radius) for o in obs]
            if sc.links.line_of_sight != "off"
            else []
        )

    def los_blocker(self, i: int, j: int, positions: Sequence[Sequence[float]]) -> int | None:
        """The first obstacle (its index in ``obstacles``) in the line of sight from j to i
        at these positions, when ``[links] line_of_sight`` is on; else None."""
        if not self._los_discs:
            return None
        pi, pj = positions[self._index[i]], positions[self._index[j]]
        hit = segment_blockers(pj[0], pj[1], pi[0], pi[1], self._los_discs)
        return hit[0] if hit else None

    def may_hear(self, i: int, j: int) -> bool:
        """May agent i hear agent j (its ``hears``)?"""
        if i in self._hears_all:
            return i != j and j in self._index
        return j in self._hears.get(i, ())

    def pair_hearing(self, i: int, j: int) -> str:
        """``mutual``, ``one_way`` or ``unheard``: which of agents i and j may hear the other."""
        return PAIR_HEARINGS[2 - self.may_hear(i, j) - self.may_hear(j, i)]

    def emit(self, ev: Event, out: list[Event]) -> None:
        self.counts[ev.kind] = self.counts.get(ev.kind, 0) + 1
        if ev.kind == VIOLATION:
            kind = violation_kind(ev)
            self.violation_kinds[kind] += 1
            if kind == "agents":
                self.violation_pairs[self.pair_hearing(ev.agents[0], ev.agents[1])] += 1
        out.append(ev)

    def _pairs_plain(self, positions: Sequence[Sequence[float]]) -> tuple[list[float], Near]:
        """Every agent pair, in plain Python: the least c_ij per agent and the near pairs."""
        m = [math.inf] * len(self._index)
        near: Near = []
        lim = self._near
        for a, b, dd in self._pair_dd:
            pa = positions[a]
            pb = positions[b]
            dx = pa[0] - pb[0]
            dy = pa[1] - pb[1]
            c = dx * dx + dy * dy - dd
            if c < m[a] or c != c:  # a NaN stays
                m[a] = c
            if c < m[b] or c != c:
                m[b] = c
            if not c >= lim:
                near.append((a, b, c))
        return m, near

    def _obstacles_plain(self, positions: Sequence[Sequence[float]]) -> tuple[list[float], Near]:
        m = [math.inf] * len(self._index)
        near: Near = []
        lim = self._near
        for a, k, px, py, dd in self._circ_obs:
            p = positions[a]
            dx = p[0] - px
            dy = p[1] - py
            c = dx * dx + dy * dy - dd
            if c < m[a] or c != c:
                m[a] = c
            if not c >= lim:
                near.append((a, k, c))
        return m, near

    def constraints(
        self, positions: Sequence[Sequence[float]]
    ) -> tuple[list[float], list[float], list[float], Near, Near]:
        """Per agent its least c_ij, least c_im and c_i0, and the near agent and obstacle
        pairs (sorted, agent indices), at these positions."""
        cx, cy = self._cx, self._cy
        if not self._grid:
            m_a, near = self._pairs_plain(positions)
            m_o, near_o = self._obstacles_plain(positions)
            region: list[float] = []
            for p, dd in zip(positions, self._rg_dd, strict=True):
                dx = p[0] - cx
                dy = p[1] - cy
                region.append(-(dx * dx + dy * dy - dd))
            return m_a, m_o, region, near, near_o
        return self._constraints_grid(positions)

    def _constraints_grid(
        self, positions: Sequence[Sequence[float]]
    ) -> tuple[list[float], list[float], list[float], Near, Near]:
        """:meth:`constraints` with the spatial grid and numpy: the same floats."""
        cx, cy = self._cx, self._cy
        arr = np.array([(p[0], p[1]) for p in positions], dtype=np.float64).reshape(-1, 2)
        x = np.ascontiguousarray(arr[:, 0])
        y = np.ascontiguousarray(arr[:, 1])
        close = close_pairs(x, y, self._rad, self._near)
        mins = least_c(x, y, self._rad, self._near, close)
        near = list(zip(close[0].tolist(), close[1].tolist(), close[2].tolist(), strict=True))
        with np.errstate(invalid="ignore", over="ignore"):
            dx = x[:, None] - self._ob_x[None, :]
            dy = y[:, None] - self._ob_y[None, :]
            co = dx * dx + dy * dy - self._ob_dd
            rx = x - cx
            ry = y - cy
            rg = -(rx * rx + ry * ry - self._rg_dd_arr)
        near_o: Near = []
        if co.shape[1]:
            least_o = co.min(axis=1)  # a NaN stays
            hit_a, hit_m = np.nonzero(~(co >= self._near))
            near_o = list(
                zip(hit_a.tolist(), hit_m.tolist(), co[hit_a, hit_m].tolist(), strict=True)
            )
        else:
            least_o = np.full(x.shape[0], math.inf)
        return mins.tolist(), least_o.tolist(), rg.tolist(), near, near_o

    def observe(
        self,
        step: int,
        t: float,
        positions: Sequence[Sequence[float]],
        received: Mapping[int, Sequence[int]] | None = None,
        up: list[bool] | None = None,
        *,
        age_steps: Mapping[int, Sequence[int]] | None = None,
        stopped: Sequence[int] = (),
        dead: Sequence[int] = (),
        errors: Sequence[tuple[int, str]] = (),
        away: Sequence[int] = (),
        lost: Mapping[int, str] | None = None,
    ) -> StepCheck:
        """Check one step. ``received``: what each agent reports it heard (None: as sent), and
        ``age_steps`` the age of each of those positions, in steps; ``stopped``: agents with
        no command this step; ``dead``: agents whose process is gone for good (``lost``: why,
        in the world's words, for those lost at this step); ``away``: agents out of touch
        (their liveliness token went), which may come back.

        ``positions[n]`` starts with the x and y of agent ``ids[n]`` (a pose will do)."""
        events: list[Event] = []
        ids = self.layout.ids
        if up is None:
            up = self.rf.up(positions)
        self._up = up
        self._positions = positions
        if self.faults and self.faults.changes_at(step):
            self._fault_events(step, t, events)
        if stopped or dead or away or self._stopped_prev or self._away:
            self._processes(step, t, stopped, dead, events, away, lost or {})
        for i, why in errors:
            detail = f"agent {i}'s control law raised: {why}; it is stopped for good"
            self.emit(
                Event(step=step, t=t, kind=CONTROLLER_ERROR, agents=[i], detail=detail), events
            )
        if received is not None and stopped:
            # a stopped agent reported nothing this step: judge its links by range alone
            audible = self.rf.audible(up)
            received = {i: (audible[i] if i in stopped else v) for i, v in received.items()}
        self._received = received
        self._ages = age_steps
        if age_steps is not None and received is not None:
            self._count_ages(received, age_steps)
        m_a, m_o, region, near, near_o = self.constraints(positions)
        # the running minima (NaN skipped), and whether any constraint is negative or NaN:
        # look closer then
        lo = _least(m_a)
        if lo < self.min_c_agents:
            self.min_c_agents = lo
        lo = _least(m_o)
        if lo < self.min_c_obstacles:
            self.min_c_obstacles = lo
        lo = _least(region, None if self._all_proximity else self._proximity)
        if lo < self.min_c_region:
            self.min_c_region = lo
        if self._violated or _unsafe(m_a) or _unsafe(m_o) or _unsafe(region):
            self._violations(step, t, near, near_o, region, events)

        if received is not None or up != self._link_up:
            self._links(step, t, positions, received, up, events)

        within = 0
        tol = self._tol
        hypot = math.hypot
        reached = self._reached_at
        for a, (p, (gx, gy)) in enumerate(zip(positions, self._goals, strict=False)):
            err = hypot(p[0] - gx, p[1] - gy)
            if err <= tol:
                within += 1
                if not reached[a]:
                    reached[a] = True
                    self.emit(
                        Event(
                            step=step,
                            t=t,
                            kind=GOAL_REACHED,
                            agents=[ids[a]],
                            detail=f"within {tol:g} of its goal",
                            value=err,
                        ),
                        events,
                    )
        self._all_within = within == len(ids)
        if self._all_within and self.reached_step is None:
            self.reached_step = step
        return StepCheck(m_a, m_o, region, near, near_o, up, events)

    def _violations(
        self,
        step: int,
        t: float,
        near: Near,
        near_o: Near,
        c_region: list[float],
        events: list[Event],
    ) -> None:
        """Violation events (new) and recoveries: agent pairs, then (agent, obstacle) pairs,
        then the disc O, each in layout order. Every violated pair is a near one."""
        ids = self.layout.ids
        now: set[tuple[str, int, int]] = set()
        was = self._violated
        for a, b, c in near:
            if c >= 0.0:
                continue
            key = ("a", a, b)
            now.add(key)
            if key in was:
                continue
            data, hearing = self._hearing(ids[a], ids[b], self._positions)
            detail = f"collision: c_ij = {c:.6g} < 0 ({data} data"
            detail += "".join(f"; {_knew(h)}" for h in hearing if h.allowed)
            ev = Event(
                step=step,
                t=t,
                kind=VIOLATION,
                agents=[ids[a], ids[b]],
                detail=detail + ")",
                value=c,
                data=data,
                hearing=hearing,
            )
            self.emit(ev, events)
        for a, m, c in near_o:
            if c >= 0.0:
                continue
            key = ("o", a, m)
            now.add(key)
            if key in was:
                continue
            ev = Event(
                step=step,
                t=t,
                kind=VIOLATION,
                agents=[ids[a]],
                detail=f"obstacle: c = {c:.6g} < 0",
                value=c,
                obstacle=m,
                data="static",
            )
            self.emit(ev, events)
        for a, c in enumerate(c_region):
            if c >= 0.0 or not self._proximity[a]:
                continue  # one without proximity does not try to stay in O: links drop, no more
            key = ("r", a, 0)
            now.add(key)
            if key in was:
                continue
            ev = Event(
                step=step,
                t=t,
                kind=VIOLATION,
                agents=[ids[a]],
                detail=f"left the disc O: c_i0 = {c:.6g} < 0",
                value=c,
                data="static",
            )
            self.emit(ev, events)
        self._violated = now  # the rest recovered

    def _links(
        self,
        step: int,
        t: float,
        positions: Sequence[Sequence[float]],
        received: Mapping[int, Sequence[int]] | None,
        up: list[bool],
        events: list[Event],
    ) -> None:
        """Link state changes: drops (out of range, or silent) and restorations."""
        index = self._index
        # sets, once a step: a membership test per link is then O(1), not O(N)
        heard = None if received is None else {i: set(v) for i, v in received.items()}
        nobody: set[int] = set()
        for n, ((i, j), ok) in enumerate(zip(self.links, up, strict=True)):
            if ok:
                self._ever_up[n] = True
            if not ok:
                state = "out_of_range"
            elif heard is not None and j not in heard.get(i, nobody):
                # in range but not used: its messages stopped for neighbour_timeout (or none
                # has come yet: not a drop while the first could still be on its way)
                state = "silent" if t >= self._grace else self._link_state[n]
            else:
                state = "up"
            prev = self._link_state[n]
            if state != prev:
                self._link_state[n] = state
                if prev != "up" and state != "up":
                    continue  # down either way (silent <-> out of range): still one drop
                if state == "out_of_range":
                    pi, pj = positions[index[i]], positions[index[j]]
                    dist = math.hypot(pi[0] - pj[0], pi[1] - pj[1])
                    detail = (
                        f"agent {i} no longer hears {j}: out of range "
                        f"(distance {dist:.4g} >= 2 R0 = {self.rf.range:g})"
                    )
                    self.emit(
                        Event(
                            step=step,
                            t=t,
                            kind=LINK_DROP,
                            agents=[i, j],
                            detail=detail,
                            value=dist,
                            cause="range",
                        ),
                        events,
                    )
                elif state == "silent":
                    fault = self.faults.cut(step, i, j) if self.faults else None
                    out = [a for a in (i, j) if a in self._away]
                    blocker = None if fault or out else self.los_blocker(i, j, positions)
                    if fault is not None:
                        cause, why = fault.kind, f"cut by faults[{fault.index}] ({fault.kind})"
                    elif out:
                        cause, why = "away", f"agent {out[0]} is out of touch"
                    elif blocker is not None:
                        cause, why = "los", self._los_words(blocker)
                    else:
                        cause, why = "loss", "lost"
                    detail = (
                        f"agent {i} no longer hears {j}: in range, but its messages stopped "
                        f"arriving ({why})"
                    )
                    self.emit(
                        Event(
                            step=step,
                            t=t,
                            kind=LINK_DROP,
                            agents=[i, j],
                            detail=detail,
                            cause=cause,
                        ),
                        events,
                    )
                else:
                    detail = f"agent {i} hears {j} again"
                    self.emit(
                        Event(step=step, t=t, kind=LINK_RESTORED, agents=[i, j], detail=detail),
                        events,
                    )
        # with nothing "silent", the states are a function of up alone
        self._link_up = None if "silent" in self._link_state else list(up)

    def _los_words(self, m: int) -> str:
        if self._los == "block":
            return f"line of sight blocked by obstacles[{m}]"
        return f"line of sight through obstacles[{m}], attenuated"

    def _hearing(
        self, a: int, b: int, positions: Sequence[Sequence[float]]
    ) -> tuple[str, list[Hearing]]:
        """What agents a and b knew of each other at this step, and the data kind of it."""
        out: list[Hearing] = []
        received = self._received
        ages = self._ages
        data = "fresh"
        any_allowed = False
        for i, j in ((a, b), (b, a)):
            allowed = self.may_hear(i, j)
            n = self._link_index.get((i, j))
            if n is not None:
                in_range = self._up[n]
            else:  # not a link of the layout: in range is a matter of distance
                pi, pj = positions[self._index[i]], positions[self._index[j]]
                in_range = math.hypot(pi[0] - pj[0], pi[1] - pj[1]) < self.rf.range
            if received is None:
                used = in_range
                age: float | None = 0.0 if used else None
            else:
                heard = list(received.get(i, ()))
                used = j in heard
                age = None
                if used and ages is not None:
                    got = ages.get(i, ())
                    pos = heard.index(j)
                    age = got[pos] * self._dt if pos < len(got) else None
            los = None
            if in_range and not used and allowed:
                blocker = self.los_blocker(i, j, positions)
                los = None if blocker is None else self._los_words(blocker)
            out.append(Hearing(i, j, allowed, in_range, used, age, los))
            if allowed:
                any_allowed = True
                if not used:
                    data = "missing"
                elif data == "fresh" and age is not None and age > self._dt * (1.0 + 1e-9):
                    data = "stale"
        return (data if any_allowed else "unheard"), out

    def _count_ages(
        self, received: Mapping[int, Sequence[int]], ages: Mapping[int, Sequence[int]]
    ) -> None:
        index = self._link_index
        s, c, m = self._age_sum, self._age_n, self._age_max
        for i, heard in received.items():
            got = ages.get(i)
            if not got:
                continue
            for j, age in zip(heard, got, strict=False):
                n = index.get((i, j))
                if n is None:
                    continue
                s[n] += age
                c[n] += 1
                if age > m[n]:
                    m[n] = age

    def _fault_events(self, step: int, t: float, events: list[Event]) -> None:
        for f in self.faults.starting(step):
            until = "" if f.kind == "kill" else f" until step {f.end}"
            detail = f"faults[{f.index}]: {f.describe()}{until}"
            ev = Event(step=step, t=t, kind=FAULT, agents=f.agents, detail=detail, cause=f.kind)
            self.emit(ev, events)
        for f in self.faults.ending(step):
            detail = f"faults[{f.index}] is over: {f.describe()}"
            ev = Event(step=step, t=t, kind=FAULT_END, agents=f.agents, detail=detail, cause=f.kind)
            self.emit(ev, events)

    def _processes(
        self,
        step: int,
        t: float,
        stopped: Sequence[int],
        dead: Sequence[int],
        events: list[Event],
        away: Sequence[int] = (),
        lost: Mapping[int, str] | None = None,
    ) -> None:
        """command_missing for an agent newly stopped (not dead), agent_lost for one newly
        dead, agent_rejoined for one no longer away (and not dead)."""
        gone = set(dead)
        now = set(stopped) - gone
        for i in sorted(now - self._stopped_prev):
            detail = f"no fresh command from agent {i}: stopped (u = omega = 0)"
            self.emit(
                Event(step=step, t=t, kind=COMMAND_MISSING, agents=[i], detail=detail), events
            )
        self._stopped_prev = now
        out = set(away) - gone
        for i in sorted(out - self._away.keys()):
            self._away[i] = (step, t)
        for i in sorted(self._away.keys() - out - gone):
            k0, t0 = self._away.pop(i)
            detail = (
                f"agent {i} is back: out of touch from step {k0} (t = {t0:.3f} s), "
                f"{step - k0} step{'s' if step - k0 != 1 else ''}; driven again"
            )
            self.emit(
                Event(step=step, t=t, kind=AGENT_REJOINED, agents=[i], detail=detail, value=t - t0),
                events,
            )
        killed = self.faults.dead(step) if self.faults else set()
        for i in sorted(gone - self._gone):
            self._gone.add(i)
            since = self._away.pop(i, None)
            why = (lost or {}).get(i)
            if i in killed:
                detail = f"agent {i} was killed on purpose ([[faults]]): stopped for good"
            elif why is not None:
                detail = f"agent {i} {why}: stopped for good"
            elif since is not None:
                detail = (
                    f"agent {i} did not come back within network.rejoin_timeout = "
                    f"{self._rejoin_timeout:g} s of its liveliness token going (step {since[0]}): "
                    "stopped for good"
                )
            else:
                detail = (
                    f"agent {i}'s process disappeared (liveliness token gone): stopped for good"
                )
            self.emit(Event(step=step, t=t, kind=AGENT_LOST, agents=[i], detail=detail), events)

    def steps_missed(self, first: int, last: int, at: int) -> Event:
        """The event of a gap in a networked record: steps ``first`` to ``last`` never came
        (the supervisor was out of touch with the world); dated at step ``at``, the first one
        received after the gap (or the run's last, when the gap ends the run)."""
        n = last - first + 1
        detail = (
            f"steps {first} to {last} ({n} step{'s' if n != 1 else ''}) are not in the record: "
            "the supervisor was out of touch with the world"
        )
        ev = Event(step=at, t=at * self._dt, kind=STEPS_MISSED, agents=[], detail=detail, value=n)
        self.emit(ev, [])
        return ev

    def set_link_ages(self, sums: list[int], counts: list[int], maxima: list[int]) -> None:
        """Per link, the sum, count and maximum of the ages used (in steps), kept by someone who
        saw every step (the fast engine, which calls :meth:`observe` on eventful steps only)."""
        n = len(self.links)
        if not len(sums) == len(counts) == len(maxima) == n:
            raise ValueError(f"link ages for {len(sums)} links; the layout has {n}")
        self._age_sum, self._age_n, self._age_max = list(sums), list(counts), list(maxima)

    @property
    def lost(self) -> list[int]:
        return sorted(self._gone)

    @property
    def away(self) -> list[int]:
        """The agents out of touch at the last step observed."""
        return sorted(self._away)

    def link_stats(self, counts: Sequence[LinkCount] | None) -> list[LinkStat]:
        """The statistics of each link that was in range at some step (seen by this monitor,
        or sent on by the radio): the radio's counts (None: unknown, zeros) and the ages of
        the positions its hearer used. A link never in range has none: at N = 1,000 all
        hearing all, most of the 999,000 links of a spread-out fleet."""
        out: list[LinkStat] = []
        for n, pair in enumerate(self.links):
            c = counts[n] if counts is not None and n < len(counts) else LinkCount(0, 0, 0, 0)
            if not (self._ever_up[n] or c.sent or self._age_n[n]):
                continue
            used = self._age_n[n]
            out.append(
                LinkStat(
                    link=pair,
                    sent=c.sent,
                    delivered=c.delivered,
                    lost=c.lost,
                    blocked=c.blocked,
                    mean_age=self._age_sum[n] * self._dt / used if used else None,
                    max_age=self._age_max[n] * self._dt if used else None,
                    blocked_los=c.blocked_los,
                    duplicated=c.duplicated,
                    mean_snr_db=c.mean_snr_db,
                )
            )
        return out

    def all_reached(self) -> bool:
        """Is every agent within the goal tolerance at the last observed step?"""
        return self._all_within

    def errors(self, positions: Sequence[Sequence[float]]) -> list[float]:
        return [
            math.hypot(p[0] - g[0], p[1] - g[1])
            for p, g in zip(positions, self._goals, strict=True)
        ]
