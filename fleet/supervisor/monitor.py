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
from itertools import chain

import numpy as np

from fleet.core.config import Scenario
from fleet.core.faults import FaultSchedule
from fleet.core.geometry import RangeFilter, segment_blockers
from fleet.core.grid import close_pairs, least_c
from fleet.core.wire import AIR_FATES, Event, Hearing, Layout, LinkCount, LinkStat, layout_for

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
POSE_LOST = "pose_lost"
POSE_BACK = "pose_back"
#: from this many agents on, the pair checks use the spatial grid and numpy (the same floats)
GRID_AGENTS = 32
#: a link's state, as :class:`Monitor` keeps it per link in an int8 array
LINK_UP, LINK_OUT_OF_RANGE, LINK_SILENT = 0, 1, 2
#: up to this many agents, a heard (i, j) finds its link in an N x N table (16 MB at most)
DENSE_LINKS = 2048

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
    POSE_LOST,
    POSE_BACK,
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
        if h.in_range and h.air is not None:
            why = f"in range, {h.air}"
        elif h.in_range and h.los is not None:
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
    #: per link, LINK_UP, LINK_OUT_OF_RANGE or LINK_SILENT
    _link_state: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int8))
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
        self._link_state = np.zeros(nl, dtype=np.int8)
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
        self._ever_up = np.zeros(nl, dtype=np.bool_)  # was the link in range at some step?
        self._reached_at = [False] * n
        self.faults = FaultSchedule.for_scenario(sc)
        self._link_index = {pair: k for k, pair in enumerate(self.links)}
        # a heard (i, j) to its link number, vectorised: ids by value (with their layout
        # index), and the links' keys i_index * n + j_index in order (with their numbers)
        id_arr = np.array(ids, dtype=np.int64).reshape(-1)
        self._id_order = np.argsort(id_arr, kind="stable")
        self._id_sorted = id_arr[self._id_order]
        # (up to DENSE_LINKS agents: a table of every (i, j); beyond, a sorted search)
        keys = np.array([index[i] * n + index[j] for i, j in self.links], dtype=np.int64)
        self._key_order = np.argsort(keys, kind="stable")
        self._key_sorted = keys[self._key_order]
        self._link_of: np.ndarray | None = None
        if n <= DENSE_LINKS:
            self._link_of = np.full(n * n, -1, dtype=np.int32)
            self._link_of[keys] = np.arange(nl, dtype=np.int32)
        # who may hear whom, without expanding hears = "all" into sets
        self._hears_all = {a.id for a in sc.agents if a.hears == "all"}
        self._hears = {a.id: frozenset(a.hears) for a in sc.agents if a.hears != "all"}
        self._dt = sc.run.dt
        self._grace = sc.network.neighbour_timeout
        self._age_sum = np.zeros(nl, dtype=np.int64)  # in steps
        self._age_n = np.zeros(nl, dtype=np.int64)
        self._age_max = np.zeros(nl, dtype=np.int64)
        self._stopped_prev: set[int] = set()
        self._gone: set[int] = set()
        #: agents out of touch now, with the step and time their token went
        self._away: dict[int, tuple[int, float]] = {}
        self._rejoin_timeout = sc.network.rejoin_timeout
        self._held: dict[int, tuple[int, float]] = {}  # external robots held: step, time
        #: this step's heard lists and ages, by agent id (None: as sent)
        self._received: Mapping[int, Sequence[int]] | None = None
        self._ages: Mapping[int, Sequence[int]] | None = None
        self._air: bytes | None = None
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
        air: bytes | None = None,
        held: Sequence[int] = (),
    ) -> StepCheck:
        """Check one step. ``received``: what each agent reports it heard (None: as sent), and
        ``age_steps`` the age of each of those positions, in steps; ``stopped``: agents with
        no command this step; ``dead``: agents whose process is gone for good (``lost``: why,
        in the world's words, for those lost at this step); ``away``: agents out of touch
        (their liveliness token went), which may come back; ``air``: per link, what the air
        did to its last message (``State.air``), for the words of a silent link; ``held``:
        external robots whose pose stopped coming (``State.held``).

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
        if held or self._held:
            self._poses(step, t, held, dead, events)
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
        self._air = air
        heard: np.ndarray | None = None
        if received is not None:
            nums, lens = self._heard_numbers(received)
            heard = np.zeros(len(self.links), dtype=np.bool_)
            heard[nums[nums >= 0]] = True
            if age_steps is not None:
                self._count_ages(received, age_steps, nums, lens)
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
            self._links(step, t, positions, heard, up, events)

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
        heard: np.ndarray | None,
        up: list[bool],
        events: list[Event],
    ) -> None:
        """Link state changes: drops (out of range, or silent) and restorations. ``heard``:
        per link, did its hearer use a position of the other this step (None: as sent).

        The states of every link are one array operation; only the links that change state
        (few, at most steps none) are looked at one by one, in link order."""
        index = self._index
        up_a = np.fromiter(up, dtype=np.bool_, count=len(up))
        self._ever_up |= up_a
        prev = self._link_state
        if heard is None:
            state = np.where(up_a, LINK_UP, LINK_OUT_OF_RANGE)
        else:
            # in range but not used: its messages stopped for neighbour_timeout (or none has
            # come yet: not a drop while the first could still be on its way)
            quiet = LINK_SILENT if t >= self._grace else prev
            state = np.where(up_a, np.where(heard, LINK_UP, quiet), LINK_OUT_OF_RANGE)
        state = state.astype(np.int8, copy=False)
        self._link_state = state
        changed = np.flatnonzero(state != prev).tolist()
        for n in changed:
            i, j = self.links[n]
            was, now = int(prev[n]), int(state[n])
            if was != LINK_UP and now != LINK_UP:
                continue  # down either way (silent <-> out of range): still one drop
            if now == LINK_UP:
                detail = f"agent {i} hears {j} again"
                self.emit(
                    Event(step=step, t=t, kind=LINK_RESTORED, agents=[i, j], detail=detail),
                    events,
                )
                continue
            value: float | None = None
            if now == LINK_OUT_OF_RANGE:
                pi, pj = positions[index[i]], positions[index[j]]
                value = math.hypot(pi[0] - pj[0], pi[1] - pj[1])
                cause = "range"
                detail = (
                    f"agent {i} no longer hears {j}: out of range "
                    f"(distance {value:.4g} >= 2 R0 = {self.rf.range:g})"
                )
            else:
                cause, why = self._silence(step, n, i, j, positions)
                detail = (
                    f"agent {i} no longer hears {j}: in range, but its messages stopped "
                    f"arriving ({why})"
                )
            ev = Event(
                step=step,
                t=t,
                kind=LINK_DROP,
                agents=[i, j],
                detail=detail,
                value=value,
                cause=cause,
            )
            self.emit(ev, events)
        # with nothing "silent", the states are a function of up alone
        self._link_up = None if bool((state == LINK_SILENT).any()) else list(up)

    def _silence(
        self, step: int, n: int, i: int, j: int, positions: Sequence[Sequence[float]]
    ) -> tuple[str, str]:
        """Why link n (i hears j) went silent, as a cause and in words: a fault, an agent out
        of touch, the air, an obstacle in the line of sight, or plain loss."""
        fault = self.faults.cut(step, i, j) if self.faults else None
        if fault is not None:
            return fault.kind, f"cut by faults[{fault.index}] ({fault.kind})"
        out = [a for a in (i, j) if a in self._away]
        if out:
            return "away", f"agent {out[0]} is out of touch"
        out = [a for a in (i, j) if a in self._held]
        if out:
            return "held", f"external robot {out[0]} sent no pose (held)"
        fate = self._air_fate(n)
        if fate:
            return fate, self._air_words(fate, j)
        blocker = self.los_blocker(i, j, positions)
        if blocker is not None:
            return "los", self._los_words(blocker)
        return "loss", "lost"

    def _air_fate(self, n: int) -> str:
        """What the air did to link n's last message (an AIR_FATES name; "": nothing)."""
        air = self._air
        if not air or n >= len(air) or air[n] >= len(AIR_FATES):
            return ""
        return AIR_FATES[air[n]]

    @staticmethod
    def _air_words(fate: str, sender: int) -> str:
        if fate == "collided":
            return "its last message collided on the air"
        if fate == "corrupted":
            return "its last message was corrupted by bit errors"
        return f"its last message was dropped from {sender}'s full queue"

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
            los = air = None
            if in_range and not used and allowed:
                blocker = self.los_blocker(i, j, positions)
                los = None if blocker is None else self._los_words(blocker)
                fate = "" if n is None else self._air_fate(n)
                air = self._air_words(fate, j) if fate else None
            out.append(Hearing(i, j, allowed, in_range, used, age, los, air))
            if allowed:
                any_allowed = True
                if not used:
                    data = "missing"
                elif data == "fresh" and age is not None and age > self._dt * (1.0 + 1e-9):
                    data = "stale"
        return (data if any_allowed else "unheard"), out

    def _heard_numbers(self, received: Mapping[int, Sequence[int]]) -> tuple[np.ndarray, list[int]]:
        """Every (hearer, heard) of ``received``, flattened in its order, as link numbers (-1:
        not a link of the layout), and the length of each hearer's list."""
        lens = [len(v) for v in received.values()]
        total = sum(lens)
        nums = np.full(total, -1, dtype=np.int64)
        if not total or not len(self._key_sorted):
            return nums, lens
        heard = np.fromiter(chain.from_iterable(received.values()), dtype=np.int64, count=total)
        hearers = np.fromiter(received.keys(), dtype=np.int64, count=len(lens))
        ri = np.repeat(self._ix(hearers), lens)
        ci = self._ix(heard)
        key = ri * len(self._index) + ci
        hit = (ri >= 0) & (ci >= 0)
        if self._link_of is not None:
            nums[hit] = self._link_of[key[hit]]
            return nums, lens
        at = np.minimum(np.searchsorted(self._key_sorted, key), len(self._key_sorted) - 1)
        hit &= self._key_sorted[at] == key
        nums[hit] = self._key_order[at[hit]]
        return nums, lens

    def _ix(self, agent_ids: np.ndarray) -> np.ndarray:
        """The layout index of each agent id (-1: not an agent of the scenario)."""
        at = np.minimum(np.searchsorted(self._id_sorted, agent_ids), len(self._id_sorted) - 1)
        return np.where(self._id_sorted[at] == agent_ids, self._id_order[at], -1)

    def _count_ages(
        self,
        received: Mapping[int, Sequence[int]],
        ages: Mapping[int, Sequence[int]],
        nums: np.ndarray,
        lens: list[int],
    ) -> None:
        """Add this step's ages (in steps) to each link's sum, count and maximum: the age of
        each heard position pairs with it in order, up to the shorter of the two lists."""
        keep = np.zeros(len(nums), dtype=np.bool_)
        parts: list[Sequence[int]] = []
        off = 0
        for i, n in zip(received, lens, strict=True):
            got = ages.get(i) or ()
            k = min(n, len(got))
            keep[off : off + k] = True
            parts.append(got if k == len(got) else got[:k])
            off += n
        vals = np.fromiter(chain.from_iterable(parts), dtype=np.int64, count=int(keep.sum()))
        links = nums[keep]
        ok = links >= 0
        links, vals = links[ok], vals[ok]
        nl = len(self.links)
        self._age_sum += np.bincount(links, weights=vals, minlength=nl).astype(np.int64)
        self._age_n += np.bincount(links, minlength=nl)
        np.maximum.at(self._age_max, links, vals)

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
            went = self._away.pop(i)
            self._back(AGENT_REJOINED, i, f"agent {i} is back: out of touch", went, step, t, events)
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

    def _poses(
        self, step: int, t: float, held: Sequence[int], dead: Sequence[int], events: list[Event]
    ) -> None:
        """pose_lost for an external robot newly held, pose_back for one no longer held (and
        not lost for good: that is its agent_lost)."""
        now = set(held)
        for i in sorted(now - self._held.keys()):
            self._held[i] = (step, t)
            detail = (
                f"external robot {i} sent no pose for network.pose_timeout = "
                f"{self.sc.network.pose_timeout:g} s: held (stopped, its radio off)"
            )
            self.emit(Event(step=step, t=t, kind=POSE_LOST, agents=[i], detail=detail), events)
        for i in sorted(self._held.keys() - now):
            since = self._held.pop(i)
            if i not in dead:
                words = f"external robot {i}'s poses are back: held"
                self._back(POSE_BACK, i, words, since, step, t, events)

    def _back(
        self,
        kind: str,
        i: int,
        words: str,
        since: tuple[int, float],
        step: int,
        t: float,
        events: list[Event],
    ) -> None:
        """The event of agent i driven again at this step after a gap from ``since`` (its
        step and time), ``value`` the gap's length (s)."""
        k0, t0 = since
        n = step - k0
        detail = f"{words} from step {k0} (t = {t0:.3f} s), {n} step{'s' if n != 1 else ''}"
        detail += "; driven again"
        self.emit(Event(step=step, t=t, kind=kind, agents=[i], detail=detail, value=t - t0), events)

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
        self._age_sum = np.array(sums, dtype=np.int64)
        self._age_n = np.array(counts, dtype=np.int64)
        self._age_max = np.array(maxima, dtype=np.int64)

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
        ever, age_n = self._ever_up.tolist(), self._age_n.tolist()
        age_sum, age_max = self._age_sum.tolist(), self._age_max.tolist()
        for n, pair in enumerate(self.links):
            c = counts[n] if counts is not None and n < len(counts) else LinkCount(0, 0, 0, 0)
            used = age_n[n]
            if not (ever[n] or c.sent or used):
                continue
            out.append(
                LinkStat(
                    link=pair,
                    sent=c.sent,
                    delivered=c.delivered,
                    lost=c.lost,
                    blocked=c.blocked,
                    mean_age=age_sum[n] * self._dt / used if used else None,
                    max_age=age_max[n] * self._dt if used else None,
                    blocked_los=c.blocked_los,
                    duplicated=c.duplicated,
                    mean_snr_db=c.mean_snr_db,
                    collided=c.collided,
                    corrupted=c.corrupted,
                    queued_drop=c.queued_drop,
                    mean_delay=c.mean_delay,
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
