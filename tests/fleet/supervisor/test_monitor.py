"""The safety monitor (fleet.supervisor.monitor.Monitor): constraint values and events.

The hand-made scenario uses dyadic numbers (radii 0.25 and 0.5, integer or half-integer
coordinates), so every constraint value below is exact in binary floating point and is
compared with ``==``. Its ``[record] near_c`` is so large that every pair is a near one, so
that a step's near lists hold every pair's c, in layout order; the default's subset is tested
on its own. Events are read by attribute only (kind, agents, step, value, obstacle, detail),
``agents`` compared as a tuple whatever sequence it is: the Event class itself is not imported.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any

import pytest

from fleet.core.config import Scenario, parse_scenario
from fleet.supervisor import monitor as monitor_mod
from fleet.supervisor.monitor import (
    AGENT_LOST,
    AGENT_REJOINED,
    COMMAND_MISSING,
    GOAL_REACHED,
    LINK_DROP,
    LINK_RESTORED,
    POSE_BACK,
    POSE_LOST,
    VIOLATION,
    Monitor,
)

Pos = Sequence[Sequence[float]]

# ids in config order 7, 3, 5 (not sorted: the layout follows the file, not the ids)
BASE: dict[str, Any] = {
    "run": {"name": "monitor", "goal_tolerance": 0.125},
    "record": {"near_c": 1e6},
    "region": {"center": [0.0, 0.0], "R0": 5.0},
    "obstacles": [
        {"center": [3.0, 0.0], "radius": 0.5},
        {"center": [0.0, -3.0], "radius": 0.25},
    ],
    "agents": [
        {
            "id": 7,
            "role": "leader",
            "start": [0.0, 0.0],
            "goal": [-2.0, 0.0],
            "radius": 0.5,
            "k": 0.5,
            "lambda": 5.0,
            "hears": [],
        },
        {
            "id": 3,
            "start": [2.0, 0.0],
            "goal": [0.0, -1.0],
            "radius": 0.25,
            "k": 1.0,
            "lambda": 5.0,
            "hears": [7],
        },
        {
            "id": 5,
            "start": [0.0, 2.0],
            "goal": [2.0, 2.0],
            "radius": 0.5,
            "k": 1.0,
            "lambda": 5.0,
            "hears": [7, 3],
        },
    ],
}

# agents 7, 3, 5 at their starts: every constraint positive
P0: list[tuple[float, float]] = [(0.0, 0.0), (2.0, 0.0), (0.0, 2.0)]


def scenario(proximity: dict[int, bool] | None = None) -> Scenario:
    doc = copy.deepcopy(BASE)
    for a in doc["agents"]:
        if proximity and a["id"] in proximity:
            a["proximity"] = proximity[a["id"]]
    return parse_scenario(doc)


def at(**moved: tuple[float, float]) -> list[tuple[float, float]]:
    """P0 with some agents moved: ``at(a3=(x, y))``."""
    pos = list(P0)
    index = {7: 0, 3: 1, 5: 2}
    for key, p in moved.items():
        pos[index[int(key[1:])]] = p
    return pos


def c_agents(chk: Any) -> list[float]:
    """Every agent pair's c_ij, in layout order: the near pairs, when all are near."""
    return [c for _, _, c in chk.near]


def c_obstacles(chk: Any) -> list[float]:
    """Every (agent, obstacle) pair's c, agent by agent: the near ones, when all are near."""
    return [c for _, _, c in chk.near_obstacles]


def kinds(events: Sequence[Any], kind: str) -> list[Any]:
    return [ev for ev in events if ev.kind == kind]


def pairs(seq: Sequence[Sequence[int]]) -> list[tuple[int, ...]]:
    """Layout pairs as tuples, whatever sequence type the layout uses."""
    return [tuple(p) for p in seq]


def link_events(events: Sequence[Any]) -> list[Any]:
    """The link events (agents outside O, needed for 2 R0, also violate c_i0)."""
    return [ev for ev in events if ev.kind in (LINK_DROP, LINK_RESTORED)]


# --- constraint values and their layout ---------------------------------------------


def test_layout_order_follows_the_config() -> None:
    m = Monitor(scenario())
    assert list(m.layout.ids) == [7, 3, 5]
    assert m.layout.obstacles == 2
    chk = m.observe(0, 0.0, P0)
    # the near pairs by agent index in config order: (7,3), (7,5), (3,5)
    assert [(a, b) for a, b, _ in chk.near] == [(0, 1), (0, 2), (1, 2)]
    assert [(a, k) for a, k, _ in chk.near_obstacles] == [
        (0, 0),
        (0, 1),
        (1, 0),
        (1, 1),
        (2, 0),
        (2, 1),
    ]
    assert pairs(m.links) == [(3, 7), (5, 7), (5, 3)]


def test_the_default_near_pairs_are_those_below_near_c() -> None:
    """At the default near_c (1.0) only the close pairs are listed; the least values per
    agent are those of every pair all the same."""
    sc = scenario()
    sc = sc.model_copy(update={"record": sc.record.model_copy(update={"near_c": 1.0})})
    chk = Monitor(sc).observe(0, 0.0, P0)
    assert chk.near == []
    assert chk.near_obstacles == [(1, 0, 0.4375)]  # agent 3 and obstacle 0
    assert chk.min_c_agents == [3.0, 3.4375, 3.0]
    assert chk.min_c_obstacles == [8.0, 0.4375, 12.0]
    # agent 3 at (0.5, 0): c_73 = -0.3125 (a violation, so a near pair), c_35 = 3.9375 - 0.5625
    chk = Monitor(sc).observe(0, 0.0, at(a3=(0.5, 0.0)))
    assert chk.near == [(0, 1, -0.3125)]
    assert chk.min_c_agents == [-0.3125, -0.3125, 3.0]
    assert [tuple(e.agents) for e in chk.events] == [(7, 3)]


def test_constraint_values_match_hand_computation() -> None:
    m = Monitor(scenario())
    chk = m.observe(0, 0.0, P0)
    # c_ij = |ri - rj|^2 - (r_i + r_j)^2, pairs (7,3), (7,5), (3,5)
    assert c_agents(chk) == [4.0 - 0.75**2, 4.0 - 1.0**2, 8.0 - 0.75**2]
    assert c_agents(chk) == [3.4375, 3.0, 7.4375]
    assert chk.min_c_agents == [3.0, 3.4375, 3.0]  # each agent's least
    # c_im = |ri - p_m|^2 - (r_i + r_m)^2, order (7,0), (7,1), (3,0), (3,1), (5,0), (5,1)
    assert c_obstacles(chk) == [8.0, 8.4375, 0.4375, 12.75, 12.0, 24.4375]
    assert chk.min_c_obstacles == [8.0, 0.4375, 12.0]
    # c_i0 = (R0 - r_i)^2 - |ri - center|^2
    assert chk.c_region == [4.5**2 - 0.0, 4.75**2 - 4.0, 4.5**2 - 4.0]
    assert chk.c_region == [20.25, 18.5625, 16.25]
    assert chk.links == [True, True, True]
    assert chk.events == []


def test_poses_are_accepted_and_only_x_y_count() -> None:
    m = Monitor(scenario())
    chk = m.observe(0, 0.0, [(x, y, 1.25) for x, y in P0])
    assert c_agents(chk) == [3.4375, 3.0, 7.4375]
    assert chk.c_region == [20.25, 18.5625, 16.25]


def test_counts_start_at_zero_for_every_kind() -> None:
    m = Monitor(scenario())
    for kind in (VIOLATION, LINK_DROP, LINK_RESTORED, GOAL_REACHED, COMMAND_MISSING, AGENT_LOST):
        assert m.counts[kind] == 0
    assert m.min_c_agents == math.inf
    assert m.min_c_obstacles == math.inf
    assert m.min_c_region == math.inf


# --- violations -----------------------------------------------------------------------


def test_agent_violation_once_per_crossing() -> None:
    m = Monitor(scenario())
    assert m.observe(0, 0.0, P0).events == []
    # agent 3 at (0.5, 0): c_73 = 0.25 - 0.5625
    chk = m.observe(1, 0.1, at(a3=(0.5, 0.0)))
    assert c_agents(chk)[0] == -0.3125
    (ev,) = chk.events
    assert ev.kind == VIOLATION
    assert tuple(ev.agents) == (7, 3)
    assert ev.step == 1
    assert ev.t == 0.1
    assert ev.value == -0.3125
    assert ev.obstacle is None
    # deeper but still negative: no second event
    chk = m.observe(2, 0.2, at(a3=(0.25, 0.0)))
    assert c_agents(chk)[0] == -0.5
    assert chk.events == []
    # touching (c == 0) is not a violation, and it is a recovery
    chk = m.observe(3, 0.3, at(a3=(0.75, 0.0)))
    assert c_agents(chk)[0] == 0.0
    assert chk.events == []
    # negative again: a new event
    (ev,) = m.observe(4, 0.4, at(a3=(0.5, 0.0))).events
    assert (ev.kind, tuple(ev.agents), ev.step, ev.value) == (VIOLATION, (7, 3), 4, -0.3125)
    assert m.observe(5, 0.5, at(a3=(0.5, 0.0))).events == []
    assert m.counts[VIOLATION] == 2


def test_agent_violations_are_tracked_per_pair() -> None:
    m = Monitor(scenario())
    (ev,) = m.observe(0, 0.0, at(a3=(0.5, 0.0))).events
    assert tuple(ev.agents) == (7, 3)
    # pair (7,3) stays violated; (7,5) becomes violated: only the new pair is reported
    # agent 5 at (0, 0.5): c_75 = 0.25 - 1, c_35 = 0.5 - 0.5625
    chk = m.observe(1, 0.01, at(a3=(0.5, 0.0), a5=(0.0, 0.5)))
    assert c_agents(chk) == [-0.3125, -0.75, -0.0625]
    assert [(tuple(e.agents), e.value) for e in chk.events] == [((7, 5), -0.75), ((3, 5), -0.0625)]
    assert m.counts[VIOLATION] == 3


def test_obstacle_violation_names_the_obstacle() -> None:
    m = Monitor(scenario())
    # agent 3 at (2.5, 0): 0.5 from obstacle 0, r_3 + r_obs = 0.75
    chk = m.observe(0, 0.0, at(a3=(2.5, 0.0)))
    assert c_obstacles(chk)[2] == -0.3125
    (ev,) = chk.events
    assert (ev.kind, tuple(ev.agents), ev.obstacle, ev.value) == (VIOLATION, (3,), 0, -0.3125)
    assert "obstacle" in ev.detail
    assert m.observe(1, 0.01, at(a3=(2.75, 0.0))).events == []  # still inside
    assert m.observe(2, 0.02, P0).events == []  # recovered
    (ev,) = m.observe(3, 0.03, at(a3=(2.5, 0.0))).events
    assert (ev.step, tuple(ev.agents), ev.obstacle) == (3, (3,), 0)
    # agent 5 at (0, -2.5): 0.5 from obstacle 1, r_5 + r_obs = 0.75
    chk = m.observe(4, 0.04, at(a3=(2.5, 0.0), a5=(0.0, -2.5)))
    assert c_obstacles(chk)[5] == -0.3125
    (ev,) = chk.events
    assert (ev.kind, tuple(ev.agents), ev.obstacle, ev.value) == (VIOLATION, (5,), 1, -0.3125)
    assert m.counts[VIOLATION] == 3


def test_region_violation_once_per_exit() -> None:
    m = Monitor(scenario())
    # agent 5 at (0, 4.75): c_50 = 4.5^2 - 4.75^2
    chk = m.observe(0, 0.0, at(a5=(0.0, 4.75)))
    assert chk.c_region[2] == -2.3125
    (ev,) = chk.events
    assert (ev.kind, tuple(ev.agents), ev.value, ev.obstacle) == (VIOLATION, (5,), -2.3125, None)
    assert m.observe(1, 0.01, at(a5=(0.0, 4.875))).events == []
    assert m.observe(2, 0.02, at(a5=(0.0, 4.5))).events == []  # c_50 == 0: back in O
    (ev,) = m.observe(3, 0.03, at(a5=(0.0, 4.75))).events
    assert (ev.step, tuple(ev.agents)) == (3, (5,))
    assert m.counts[VIOLATION] == 2


def test_leaving_the_disc_without_proximity_is_not_a_violation() -> None:
    m = Monitor(scenario(proximity={5: False}))
    # agent 5 at (0, 6): outside O, c_50 = 20.25 - 36; its links stay in range (10)
    chk = m.observe(0, 0.0, at(a5=(0.0, 6.0)))
    assert chk.c_region == [20.25, 18.5625, -15.75]  # still reported
    assert chk.events == []
    assert m.counts[VIOLATION] == 0
    # the running minimum is over the agents that encode the proximity term
    assert m.min_c_region == 18.5625
    # an agent that does encode it is still checked
    (ev,) = m.observe(1, 0.01, at(a3=(4.875, 0.0), a5=(0.0, 6.0))).events
    assert (ev.kind, tuple(ev.agents)) == (VIOLATION, (3,))
    # and agent 5's other constraints still apply: (0, 2.5) is 0.5 from 7 at (0, 2)
    (ev,) = m.observe(2, 0.02, at(a7=(0.0, 2.0), a5=(0.0, 2.5))).events
    assert (ev.kind, tuple(ev.agents), ev.value) == (VIOLATION, (7, 5), -0.75)


def test_no_proximity_at_all_leaves_the_region_minimum_infinite() -> None:
    m = Monitor(scenario(proximity={7: False, 3: False, 5: False}))
    m.observe(0, 0.0, at(a5=(0.0, 6.0)))
    assert m.min_c_region == math.inf
    assert m.counts[VIOLATION] == 0


# --- the grid path for c_ij ----------------------------------------------------------


def _many_agents(near_c: float = 1.0) -> tuple[Scenario, list[list[tuple[float, float]]]]:
    """GRID_AGENTS agents (the grid's path); radii and positions that are not dyadic, so
    that any change in the rounding shows."""
    n = monitor_mod.GRID_AGENTS
    agents = [
        {
            "id": 1000 - 7 * k,  # not sorted, not contiguous
            "role": "leader" if k == 0 else "follower",
            "start": [0.0, 0.0],
            "goal": [1.0, 1.0],
            "radius": 0.1 + 0.0137 * k,
            "k": 1.0,
            "lambda": 5.0,
            "hears": [],
        }
        for k in range(n)
    ]
    doc = {
        "region": {"center": [0.3, -0.1], "R0": 7.0},
        "obstacles": [{"center": [0.5, 0.5], "radius": 0.3}],
        "agents": agents,
        "record": {"near_c": near_c},
    }
    sc = parse_scenario(doc)
    frames = [
        [(4.1 * math.sin(1.7 * k + 0.3 * s), 3.3 * math.cos(2.3 * k - 0.1 * s)) for k in range(n)]
        for s in range(4)
    ]
    frames[1][3] = (frames[1][4][0] + 0.01, frames[1][4][1] - 0.02)  # a collision
    frames[2][5] = (math.nan, 1.0)  # a broken position
    return sc, frames


def _reference(sc: Scenario, pos: Pos) -> list[tuple[int, int, float]]:
    """eq. (2) by hand, every pair in config order."""
    out = []
    for a in range(len(sc.agents)):
        for b in range(a + 1, len(sc.agents)):
            dx = pos[a][0] - pos[b][0]
            dy = pos[a][1] - pos[b][1]
            d = sc.agents[a].radius + sc.agents[b].radius
            out.append((a, b, dx * dx + dy * dy - d * d))
    return out


def _same(a: Sequence[Any], b: Sequence[Any]) -> bool:
    """Equal, NaN equal to NaN."""
    return len(a) == len(b) and all(
        x == y or (x != x and y != y) for x, y in zip(a, b, strict=True)
    )


@pytest.mark.parametrize("near_c", [1.0, 1e6])
def test_the_grid_gives_the_same_floats(near_c: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """The grid's path and every pair's loop: the same least values, near pairs and events,
    exactly; and the near pairs are every pair below near_c (or NaN), by hand."""
    sc, frames = _many_agents(near_c)
    grid = Monitor(sc)
    grid_out = [grid.observe(s, 0.01 * s, f) for s, f in enumerate(frames)]
    monkeypatch.setattr(monitor_mod, "GRID_AGENTS", 10**9)
    loop = Monitor(sc)
    loop_out = [loop.observe(s, 0.01 * s, f) for s, f in enumerate(frames)]
    for f, g, lo in zip(frames, grid_out, loop_out, strict=True):
        ref = [p for p in _reference(sc, f) if not p[2] >= near_c]
        assert [p[:2] for p in g.near] == [p[:2] for p in ref] == [p[:2] for p in lo.near]
        assert _same([p[2] for p in g.near], [p[2] for p in ref])
        assert _same([p[2] for p in g.near], [p[2] for p in lo.near])
        assert all(type(c) is float for c in g.min_c_agents)
        assert _same(g.min_c_agents, lo.min_c_agents)  # exactly, not approximately
        assert _same(g.min_c_obstacles, lo.min_c_obstacles)
        assert _same(g.c_region, lo.c_region)
        assert [p[:2] for p in g.near_obstacles] == [p[:2] for p in lo.near_obstacles]
        assert [(e.kind, tuple(e.agents), e.detail) for e in g.events] == [
            (e.kind, tuple(e.agents), e.detail) for e in lo.events
        ]
        assert _same([e.value for e in g.events], [e.value for e in lo.events])
    assert grid.min_c_agents == loop.min_c_agents
    # the collision is seen on the grid's path, named by ids
    ids = sc.ids
    hits = [(e.step, tuple(e.agents)) for e in kinds(grid_out[1].events, VIOLATION)]
    assert (1, (ids[3], ids[4])) in hits
    assert grid.counts[VIOLATION] == loop.counts[VIOLATION] > 0


# --- links ----------------------------------------------------------------------------


def test_out_of_range_drop_and_restore() -> None:
    m = Monitor(scenario())
    # 2 R0 = 10: agents 7 and 5 exactly 10 apart are out of range; 3 stays within 5 of both
    chk = m.observe(0, 0.0, at(a7=(0.0, -5.0), a3=(0.0, 0.0), a5=(0.0, 5.0)))
    assert chk.links == [True, False, True]  # (3,7), (5,7), (5,3)
    (ev,) = link_events(chk.events)
    assert (ev.kind, tuple(ev.agents), ev.step, ev.value) == (LINK_DROP, (5, 7), 0, 10.0)
    assert "out of range" in ev.detail
    # still out: nothing new
    chk = m.observe(1, 0.01, at(a7=(0.0, -5.0), a3=(0.0, 0.0), a5=(0.0, 5.5)))
    assert link_events(chk.events) == []
    # back in range
    chk = m.observe(2, 0.02, at(a7=(0.0, -4.75), a3=(0.0, 0.0), a5=(0.0, 5.0)))
    assert chk.links == [True, True, True]
    (ev,) = link_events(chk.events)
    assert (ev.kind, tuple(ev.agents), ev.step, ev.value) == (LINK_RESTORED, (5, 7), 2, None)
    assert m.counts[LINK_DROP] == 1
    assert m.counts[LINK_RESTORED] == 1


def test_explicit_up_flags_override_the_range() -> None:
    m = Monitor(scenario())
    chk = m.observe(0, 0.0, P0, up=[True, True, False])
    assert chk.links == [True, True, False]
    (ev,) = chk.events
    # the distance between 5 at (0, 2) and 3 at (2, 0)
    assert (ev.kind, tuple(ev.agents), ev.value) == (LINK_DROP, (5, 3), math.hypot(2.0, 2.0))


def test_silent_drop_and_restore() -> None:
    m = Monitor(scenario())
    heard_all = {7: [], 3: [7], 5: [7, 3]}
    assert m.observe(0, 1.0, P0, received=heard_all).events == []
    # in range, but agent 5 does not report hearing 3
    no_53 = {7: [], 3: [7], 5: [7]}
    chk = m.observe(1, 1.01, P0, received=no_53)
    assert chk.links == [True, True, True]  # in range
    (ev,) = chk.events
    assert (ev.kind, tuple(ev.agents), ev.step, ev.value) == (LINK_DROP, (5, 3), 1, None)
    assert "stopped arriving" in ev.detail
    # still silent: no second drop
    assert m.observe(2, 1.02, P0, received=no_53).events == []
    # silent -> out of range (3 at (0, -8.5): 10.5 from 5, 8.5 from 7): still one drop
    far3 = at(a3=(0.0, -8.5))
    chk = m.observe(3, 1.03, far3, received=no_53)
    assert chk.links == [True, True, False]
    assert link_events(chk.events) == []
    # out of range -> silent again: still nothing
    assert m.observe(4, 1.04, P0, received=no_53).events == []
    # heard again
    (ev,) = m.observe(5, 1.05, P0, received=heard_all).events
    assert (ev.kind, tuple(ev.agents), ev.step) == (LINK_RESTORED, (5, 3), 5)
    assert m.counts[LINK_DROP] == 1
    assert m.counts[LINK_RESTORED] == 1


def test_out_of_range_then_silent_is_one_drop() -> None:
    m = Monitor(scenario())
    no_53 = {7: [], 3: [7], 5: [7]}
    (ev,) = link_events(m.observe(0, 1.0, at(a3=(0.0, -8.5)), received=no_53).events)
    assert (ev.kind, tuple(ev.agents), ev.value) == (LINK_DROP, (5, 3), 10.5)
    assert m.observe(1, 1.01, P0, received=no_53).events == []  # in range, silent
    (ev,) = m.observe(2, 1.02, P0).events  # received=None: as sent
    assert (ev.kind, tuple(ev.agents)) == (LINK_RESTORED, (5, 3))
    assert m.observe(3, 1.03, P0).events == []
    assert m.counts[LINK_DROP] == 1


def test_a_receiver_missing_from_received_hears_nothing() -> None:
    m = Monitor(scenario())
    chk = m.observe(0, 1.0, P0, received={3: [7]})  # agent 5 reports nothing
    assert sorted(tuple(e.agents) for e in kinds(chk.events, LINK_DROP)) == [(5, 3), (5, 7)]
    assert all(e.value is None for e in chk.events)
    # received=None afterwards means "as sent": both come back
    chk = m.observe(1, 1.01, P0)
    assert sorted(tuple(e.agents) for e in kinds(chk.events, LINK_RESTORED)) == [(5, 3), (5, 7)]


# --- goals ----------------------------------------------------------------------------


def test_goal_reached_once_per_agent_and_all_reached() -> None:
    m = Monitor(scenario())
    g7, g3, g5 = (-2.0, 0.0), (0.0, -1.0), (2.0, 2.0)
    near7 = (-1.875, 0.0)  # exactly at the tolerance 0.125: within
    chk = m.observe(0, 0.0, [near7, (2.0, 0.0), (0.0, 2.0)])
    (ev,) = chk.events
    assert (ev.kind, tuple(ev.agents), ev.step, ev.value) == (GOAL_REACHED, (7,), 0, 0.125)
    assert not m.all_reached()
    # 3 within; 7 still within: only 3 is new
    (ev,) = m.observe(1, 0.01, [near7, (0.0, -1.0625), (0.0, 2.0)]).events
    assert (ev.kind, tuple(ev.agents), ev.value) == (GOAL_REACHED, (3,), 0.0625)
    assert not m.all_reached()
    # 5 just outside the tolerance
    assert m.observe(2, 0.02, [g7, g3, (2.0, 2.25)]).events == []
    assert not m.all_reached()
    (ev,) = m.observe(3, 0.03, [g7, g3, g5]).events
    assert (tuple(ev.agents), ev.value) == ((5,), 0.0)
    assert m.all_reached()
    # 7 leaves its goal: all_reached is about the last step, no new event
    assert m.observe(4, 0.04, [(0.0, 0.0), g3, g5]).events == []
    assert not m.all_reached()
    assert m.errors([(0.0, 0.0), g3, g5]) == [2.0, 0.0, 0.0]
    # back: still no second event
    assert m.observe(5, 0.05, [g7, g3, g5]).events == []
    assert m.all_reached()
    assert m.counts[GOAL_REACHED] == 3


# --- running minima and NaN -----------------------------------------------------------


def test_running_minima_track_the_least_values() -> None:
    m = Monitor(scenario())
    m.observe(0, 0.0, P0)
    assert (m.min_c_agents, m.min_c_obstacles, m.min_c_region) == (3.0, 0.4375, 16.25)
    # 3 at (0.5, 0): c_73 = -0.3125; obstacles and region all larger than before
    m.observe(1, 0.01, at(a3=(0.5, 0.0)))
    assert (m.min_c_agents, m.min_c_obstacles, m.min_c_region) == (-0.3125, 0.4375, 16.25)
    # back to P0: the minima do not rise again
    m.observe(2, 0.02, P0)
    assert (m.min_c_agents, m.min_c_obstacles, m.min_c_region) == (-0.3125, 0.4375, 16.25)
    # 5 at (0, 4.75): region -2.3125, obstacle (5,0): 9 + 22.5625 - 1
    m.observe(3, 0.03, at(a5=(0.0, 4.75)))
    assert (m.min_c_agents, m.min_c_obstacles, m.min_c_region) == (-0.3125, 0.4375, -2.3125)
    # 3 at (2.5, 0): obstacle -0.3125
    m.observe(4, 0.04, at(a3=(2.5, 0.0)))
    assert (m.min_c_agents, m.min_c_obstacles, m.min_c_region) == (-0.3125, -0.3125, -2.3125)


def test_nan_positions_propagate_and_are_not_counted_as_fine() -> None:
    m = Monitor(scenario())
    m.observe(0, 0.0, P0)
    nan = math.nan
    chk = m.observe(1, 0.01, at(a5=(nan, nan)))
    # the NaN shows in every constraint of agent 5, and nowhere else
    assert c_agents(chk)[0] == 3.4375
    assert all(math.isnan(c) for c in c_agents(chk)[1:])
    assert c_obstacles(chk)[:4] == [8.0, 8.4375, 0.4375, 12.75]
    assert all(math.isnan(c) for c in c_obstacles(chk)[4:])
    assert chk.c_region[:2] == [20.25, 18.5625]
    assert math.isnan(chk.c_region[2])
    # its links are down (out of range, distance NaN), and it is not at its goal
    assert chk.links == [True, False, False]
    drops = kinds(chk.events, LINK_DROP)
    assert sorted(tuple(e.agents) for e in drops) == [(5, 3), (5, 7)]
    assert all(math.isnan(e.value) for e in drops)
    assert m.errors(at(a5=(nan, nan)))[0] == 2.0
    assert math.isnan(m.errors(at(a5=(nan, nan)))[2])
    m.observe(2, 0.02, [(-2.0, 0.0), (0.0, -1.0), (nan, nan)])
    assert not m.all_reached()
    assert m.counts[GOAL_REACHED] == 2


def _spy_violations(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    real = Monitor._violations

    def spy(self: Monitor, step: int, *args: Any, **kwargs: Any) -> None:
        calls.append(step)
        real(self, step, *args, **kwargs)

    monkeypatch.setattr(Monitor, "_violations", spy)
    return calls


@pytest.mark.parametrize("agent", [7, 3, 5])
def test_a_nan_constraint_makes_the_check_look(monkeypatch: pytest.MonkeyPatch, agent: int) -> None:
    calls = _spy_violations(monkeypatch)
    m = Monitor(scenario())
    m.observe(0, 0.0, P0)
    assert calls == []  # all positive and nothing violated: no closer look
    m.observe(1, 0.01, at(**{f"a{agent}": (math.nan, math.nan)}))
    assert calls == [1]


def test_a_nan_constraint_is_reported() -> None:
    m = Monitor(scenario())
    chk = m.observe(0, 0.0, at(a3=(math.nan, math.nan)))
    assert any(e.kind == VIOLATION and 3 in e.agents for e in chk.events)


# --- what a violation was seen with, link causes, processes ---------------------------


# agents 3 and 5 overlapping (distance 0.5 < 0.25 + 0.5); 7 far from both
CLASH = [(-3.0, 0.0), (0.0, 1.5), (0.0, 2.0)]


def clash(m: Monitor, heard5: list[int], ages5: list[int]) -> Any:
    received = {7: [], 3: [7], 5: heard5}
    ages = {7: [], 3: [0], 5: ages5}
    (ev,) = kinds(m.observe(0, 1.0, CLASH, received, age_steps=ages).events, VIOLATION)
    return ev


def test_a_violation_says_what_each_agent_knew_of_the_other() -> None:
    ev = clash(Monitor(scenario()), [7, 3], [0, 1])  # a step old is still fresh
    assert tuple(ev.agents) == (3, 5) and ev.data == "fresh"
    by = {(h.hearer, h.heard): h for h in ev.hearing}
    assert tuple(by[5, 3]) == (5, 3, True, True, True, 0.01, None, None)
    # 3 may not hear 5 (hears = [7]): it does not count for the data kind
    assert by[3, 5].allowed is False and by[3, 5].in_range is True and by[3, 5].used is False


def test_a_violation_with_an_old_position_is_stale_and_with_none_is_missing() -> None:
    ev = clash(Monitor(scenario()), [7, 3], [0, 25])
    assert ev.data == "stale" and "5 used a position of 3 0.25 s old" in ev.detail
    ev = clash(Monitor(scenario()), [7], [0])
    assert ev.data == "missing" and "5 had no position of 3 (in range, messages lost)" in ev.detail


def test_a_violation_between_agents_that_may_not_hear_each_other_is_unheard() -> None:
    m = Monitor(scenario())
    # 7 and 3 overlap (distance 0.5 < 0.5 + 0.25): 3 hears 7, so make 3 deaf to it too
    pos = [(0.0, 0.0), (0.5, 0.0), (0.0, 4.0)]
    (ev,) = kinds(m.observe(0, 1.0, pos, {7: [], 3: [], 5: [7, 3]}).events, VIOLATION)
    assert ev.data == "missing"  # 3 may hear 7 but did not
    sc = copy.deepcopy(BASE)
    sc["agents"][1]["hears"] = []
    m = Monitor(parse_scenario(sc))
    (ev,) = kinds(m.observe(0, 1.0, pos, {7: [], 3: [], 5: [7, 3]}).events, VIOLATION)
    assert ev.data == "unheard"


def test_silence_is_no_drop_before_neighbour_timeout() -> None:
    m = Monitor(scenario())  # neighbour_timeout 0.5 by default
    quiet = {7: [], 3: [], 5: []}
    assert link_events(m.observe(0, 0.0, P0, quiet).events) == []
    assert link_events(m.observe(49, 0.49, P0, quiet).events) == []
    drops = link_events(m.observe(50, 0.5, P0, quiet).events)
    assert {tuple(e.agents) for e in drops} == {(3, 7), (5, 7), (5, 3)}
    assert all(e.cause == "loss" for e in drops)


def test_a_silent_link_under_a_fault_has_the_fault_as_its_cause() -> None:
    doc = copy.deepcopy(BASE)
    doc["faults"] = [{"kind": "blackout", "at": 1.0, "agent": 3, "duration": 2.0}]
    m = Monitor(parse_scenario(doc))
    heard = {7: [], 3: [7], 5: [7, 3]}
    chk = m.observe(100, 1.0, P0, heard)
    (fault,) = kinds(chk.events, "fault")
    assert fault.agents == [3] and fault.cause == "blackout" and "until step 300" in fault.detail
    drops = kinds(m.observe(150, 1.5, P0, {7: [], 3: [], 5: [7]}).events, LINK_DROP)
    assert {(tuple(e.agents), e.cause) for e in drops} == {
        ((3, 7), "blackout"),
        ((5, 3), "blackout"),
    }
    (end,) = kinds(m.observe(300, 3.0, P0, heard).events, "fault_end")
    assert end.agents == [3]


def test_stopped_and_dead_agents_give_command_missing_and_agent_lost_once() -> None:
    m = Monitor(scenario())
    heard = {7: [], 3: [7], 5: [7, 3]}
    chk = m.observe(0, 1.0, P0, heard, stopped=[3])
    assert [(e.kind, tuple(e.agents)) for e in chk.events] == [(COMMAND_MISSING, (3,))]
    # a stopped agent reported nothing: its links are judged by range, no drop
    assert link_events(chk.events) == []
    assert m.observe(1, 1.01, P0, heard, stopped=[3]).events == []
    chk = m.observe(2, 1.02, P0, heard, stopped=[3, 5], dead=[5])
    assert [(e.kind, tuple(e.agents)) for e in chk.events] == [(AGENT_LOST, (5,))]
    assert "liveliness" in chk.events[0].detail and m.lost == [5]
    assert m.observe(3, 1.03, P0, heard, stopped=[3, 5], dead=[5]).events == []


def test_an_agent_away_and_back_is_rejoined_once_and_its_silence_is_caused_by_it() -> None:
    m = Monitor(scenario())
    heard = {7: [], 3: [7], 5: [7, 3]}
    m.observe(0, 0.0, P0, heard)
    # agent 3 out of touch from step 10: stopped, and 5 stops hearing it (not a loss: it is away)
    chk = m.observe(10, 0.1, P0, {7: [], 3: [], 5: [7]}, stopped=[3], away=[3])
    assert [(e.kind, tuple(e.agents)) for e in chk.events] == [(COMMAND_MISSING, (3,))]
    assert m.away == [3]
    drops = kinds(m.observe(60, 0.6, P0, {7: [], 3: [], 5: [7]}, stopped=[3], away=[3]).events,
                  LINK_DROP)  # fmt: skip
    assert [(tuple(e.agents), e.cause) for e in drops] == [((5, 3), "away")]
    assert "agent 3 is out of touch" in drops[0].detail
    chk = m.observe(70, 0.7, P0, heard)  # back, driven again
    (back,) = kinds(chk.events, AGENT_REJOINED)
    assert back.agents == [3] and back.step == 70 and back.value == pytest.approx(0.6)
    assert "out of touch from step 10 (t = 0.100 s), 60 steps" in back.detail
    assert m.away == [] and m.lost == [] and m.counts[AGENT_REJOINED] == 1
    assert kinds(m.observe(71, 0.71, P0, heard).events, AGENT_REJOINED) == []


def test_an_agent_lost_for_good_says_why() -> None:
    m = Monitor(scenario())
    heard = {7: [], 3: [7], 5: [7, 3]}
    m.observe(10, 0.1, P0, heard, stopped=[3], away=[3])
    # the world's own words win; else a rejoin_timeout run out after its token went
    why = "ended (its process exited with code -9, seen by fleet up)"
    chk = m.observe(11, 0.11, P0, heard, stopped=[3, 5], dead=[3, 5], lost={3: why})
    lost = kinds(chk.events, AGENT_LOST)
    assert [(tuple(e.agents), e.detail) for e in lost] == [
        ((3,), f"agent 3 {why}: stopped for good"),
        ((5,), "agent 5's process disappeared (liveliness token gone): stopped for good"),
    ]
    assert kinds(chk.events, AGENT_REJOINED) == [] and m.away == []
    m2 = Monitor(scenario())
    m2.observe(10, 0.1, P0, heard, stopped=[3], away=[3])
    (ev,) = kinds(m2.observe(12, 0.12, P0, heard, stopped=[3], dead=[3]).events, AGENT_LOST)
    assert ev.detail == (
        "agent 3 did not come back within network.rejoin_timeout = 10 s of its liveliness "
        "token going (step 10): stopped for good"
    )


def test_steps_missed_is_an_event_of_the_run_counted_with_the_others() -> None:
    m = Monitor(scenario())
    ev = m.steps_missed(3, 5, 6)
    assert (ev.kind, ev.step, ev.agents, ev.value) == ("steps_missed", 6, [], 3)
    assert ev.t == pytest.approx(0.06) and m.counts["steps_missed"] == 1
    assert ev.line() == (
        "step 6 t=0.060s steps_missed: steps 3 to 5 (3 steps) are not in the record: "
        "the supervisor was out of touch with the world"
    )


def test_link_stats_combine_the_radios_counts_and_the_ages_used() -> None:
    from fleet.core.wire import LinkCount

    m = Monitor(scenario())
    m.observe(0, 1.0, P0, {7: [], 3: [7], 5: [7, 3]}, age_steps={7: [], 3: [50], 5: [0, 25]})
    m.observe(1, 1.01, P0, {7: [], 3: [7], 5: [3]}, age_steps={7: [], 3: [25], 5: [50]})
    stats = m.link_stats([LinkCount(2, 1, 1, 0), LinkCount(2, 2, 0, 0), LinkCount(2, 1, 0, 1)])
    by = {tuple(s.link): s for s in stats}
    assert (by[3, 7].mean_age, by[3, 7].max_age) == pytest.approx((0.375, 0.5))
    assert (by[5, 7].mean_age, by[5, 7].max_age) == (0.0, 0.0)
    assert (by[5, 3].mean_age, by[5, 3].max_age) == pytest.approx((0.375, 0.5))
    assert (by[3, 7].sent, by[3, 7].lost, by[5, 3].blocked) == (2, 1, 1)


# --- the links' bookkeeping, vectorised, against a plain account of it ----------------

GAINS = {"k": 1.0, "lambda": 5.0}
# ids not sorted, hears mixed: "all", a list with a non-link, none
FIVE: dict[str, Any] = {
    "run": {"name": "links", "dt": 0.1},
    "region": {"center": [0.0, 0.0], "R0": 50.0},
    "network": {"neighbour_timeout": 0.25},
    "agents": [
        {"id": 9, "role": "leader", "start": [0, 0], "goal": [1, 0], "hears": [], **GAINS},
        {"id": 2, "start": [3, 0], "goal": [4, 0], "hears": "all", **GAINS},
        {"id": 6, "start": [0, 3], "goal": [0, 4], "hears": [9, 2], **GAINS},
        {"id": 4, "start": [3, 3], "goal": [4, 4], "hears": "all", **GAINS},
        {"id": 1, "start": [6, 0], "goal": [7, 0], "hears": [4], **GAINS},
    ],
}


def plain_links(
    m: Monitor,
    steps: Sequence[tuple[float, list[bool], dict[int, list[int]], dict[int, list[int]]]],
) -> tuple[list[tuple[int, str, tuple[int, ...]]], list[tuple[int, int, int]]]:
    """The link events (step, kind, agents) and per link (sum, count, max) of the ages, one
    link and one heard position at a time: what the monitor's arrays must give."""
    links = list(m.links)
    state = ["up"] * len(links)
    acc = {pair: [0, 0, 0] for pair in links}
    events = []
    for k, (t, up, received, ages) in enumerate(steps):
        for i, heard in received.items():
            for j, age in zip(heard, ages.get(i, []), strict=False):
                if (i, j) in acc:
                    a = acc[(i, j)]
                    a[0], a[1], a[2] = a[0] + age, a[1] + 1, max(a[2], age)
        for n, (i, j) in enumerate(links):
            if not up[n]:
                now = "out"
            elif j not in received.get(i, []):
                now = "silent" if t >= 0.25 else state[n]
            else:
                now = "up"
            if now != state[n] and "up" in (now, state[n]):
                events.append((k, LINK_RESTORED if now == "up" else LINK_DROP, (i, j)))
            state[n] = now
    return events, [tuple(acc[p]) for p in links]  # type: ignore[misc]


def random_steps(seed: int, m: Monitor, n_steps: int) -> list[Any]:
    import random

    rng = random.Random(seed)
    ids = [9, 2, 6, 4, 1]
    out = []
    for k in range(n_steps):
        up = [rng.random() < 0.8 for _ in m.links]
        received = {}
        ages = {}
        for i in ids:
            heard = [j for j in [*ids, 77] if j != i and rng.random() < 0.7]
            rng.shuffle(heard)
            received[i] = heard
            ages[i] = [rng.randrange(0, 5) for _ in heard[: rng.randrange(0, len(heard) + 1)]]
        out.append((k * 0.1, up, received, ages))
    return out


@pytest.mark.parametrize("table", [True, False], ids=["table", "search"])
@pytest.mark.parametrize("seed", range(6))
def test_link_events_and_ages_equal_a_plain_account(seed: int, table: bool) -> None:
    """Link drops and restorations, and each link's age statistics, from the array
    bookkeeping (the N x N table, or the sorted search beyond DENSE_LINKS agents) are those of
    a link-by-link account, with unsorted ids, heard lists out of order, non-links, unknown
    ids and age lists shorter than the heard ones."""
    sc = parse_scenario(copy.deepcopy(FIVE))
    m = Monitor(sc)
    if not table:
        m._link_of = None
    steps = random_steps(seed, m, 30)
    want_events, want_ages = plain_links(m, steps)
    got = []
    pos = [a.start for a in sc.agents]
    for k, (t, up, received, ages) in enumerate(steps):
        chk = m.observe(k, t, pos, received, up, age_steps=ages)
        got += [(k, ev.kind, tuple(ev.agents)) for ev in link_events(chk.events)]
    assert got == want_events
    assert len(want_events) > 10
    stats = {tuple(s.link): s for s in m.link_stats(None)}
    for pair, (total, count, most) in zip(m.links, want_ages, strict=True):
        s = stats[tuple(pair)]
        assert s.mean_age == (total * 0.1 / count if count else None)
        assert s.max_age == (most * 0.1 if count else None)


@pytest.mark.parametrize(
    ("fate", "words"),
    [
        (1, "its last message collided on the air"),
        (2, "its last message was corrupted by bit errors"),
        (3, "its last message was dropped from 9's full queue"),
        (0, "lost"),
    ],
)
def test_a_link_silent_for_the_air_is_a_drop_that_says_what_the_air_did(
    fate: int, words: str
) -> None:
    """State.air (one byte per link, AIR_FATES) names the cause of a link that went silent."""
    from fleet.core.wire import AIR_FATES

    sc = parse_scenario(copy.deepcopy(FIVE))
    m = Monitor(sc)
    pos = [a.start for a in sc.agents]
    n = m.links.index((2, 9))
    everyone = {i: [j for j in sc.hears(i)] for i in sc.ids}
    quiet = {**everyone, 2: [j for j in everyone[2] if j != 9]}
    air = bytearray(len(m.links))
    air[n] = fate
    m.observe(0, 0.0, pos, everyone, age_steps=None, air=bytes(air))
    chk = m.observe(3, 0.3, pos, quiet, age_steps=None, air=bytes(air))
    (drop,) = link_events(chk.events)
    assert drop.kind == LINK_DROP and tuple(drop.agents) == (2, 9)
    assert drop.cause == (AIR_FATES[fate] or "loss")
    assert drop.detail.endswith(f"({words})"), drop.detail


def test_an_external_robot_held_and_back_is_told_once_and_its_silence_is_caused_by_it() -> None:
    m = Monitor(scenario())
    heard = {7: [], 3: [7], 5: [7, 3]}
    m.observe(0, 0.0, P0, heard)
    # robot 3's poses stopped at step 10: held (stopped, off the air); 5 stops hearing it
    chk = m.observe(10, 0.1, P0, {7: [], 3: [], 5: [7]}, stopped=[3], held=[3])
    assert [(e.kind, tuple(e.agents)) for e in chk.events] == [
        (COMMAND_MISSING, (3,)),
        (POSE_LOST, (3,)),
    ]
    assert "network.pose_timeout = 0.25 s: held" in chk.events[1].detail
    assert m.observe(11, 0.11, P0, {7: [], 3: [], 5: [7]}, stopped=[3], held=[3]).events == []
    drops = kinds(m.observe(60, 0.6, P0, {7: [], 3: [], 5: [7]}, stopped=[3], held=[3]).events,
                  LINK_DROP)  # fmt: skip
    assert [(tuple(e.agents), e.cause) for e in drops] == [((5, 3), "held")]
    assert "external robot 3 sent no pose" in drops[0].detail
    (back,) = kinds(m.observe(70, 0.7, P0, heard).events, POSE_BACK)
    assert back.agents == [3] and back.value == pytest.approx(0.6)
    assert "held from step 10 (t = 0.100 s), 60 steps" in back.detail
    assert kinds(m.observe(71, 0.71, P0, heard).events, POSE_BACK) == []
    # held, then lost for good: its agent_lost says so, and no pose_back
    m.observe(80, 0.8, P0, heard, stopped=[3], held=[3])
    chk = m.observe(90, 0.9, P0, heard, stopped=[3], dead=[3], lost={3: "sent no pose"})
    assert [e.kind for e in chk.events] == [AGENT_LOST]
