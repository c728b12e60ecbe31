"""``law = "safe"``: the clamp's guarantee as properties, and the escape and stall parts."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.law import LawSpec, Neighbour, load_law
from agent.lbf import PaperParams
from agent.safe import (
    CIRCULATING,
    CLAMPED,
    ESCAPING,
    SafeLaw,
    SafeOptions,
    chord,
    first_root,
    pair_limit,
    static_limit,
)
from fleet.core.robots import Robot
from world.kinematics import step_pose

coord = st.floats(-5.0, 5.0, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)
speed = st.floats(0.0, 3.0, allow_nan=False)
turn = st.floats(-30.0, 30.0, allow_nan=False)
dts = st.sampled_from([0.001, 0.01, 0.05, 0.1])
gammas = st.floats(1e-3, 1.0, allow_nan=False)
margins = st.floats(1e-3, 0.05, allow_nan=False)


def c_out(x: float, y: float, px: float, py: float, d: float) -> float:
    return (x - px) ** 2 + (y - py) ** 2 - d * d


def params(goal: tuple[float, float] = (0.0, 0.0), static: tuple = (), nbr: dict | None = None):
    return PaperParams(
        goal=goal,
        k=1.0,
        lam=5.0,
        radius=0.2,
        delta=1.5,
        inverse=False,
        phi_dot="finite_difference",
        hold_gradient=1e-12,
        static=static,
        neighbour_radius=nbr or {},
    )


def test_the_chord_is_the_worlds_step() -> None:
    for omega in (0.0, 1e-7, 0.3, -4.0, 25.0):
        gx, gy = chord(0.7, omega, 0.05)
        x, y, _ = step_pose(0.0, 0.0, 0.7, 1.3, omega, 0.05)
        assert math.isclose(1.3 * gx, x, abs_tol=1e-15) and math.isclose(1.3 * gy, y, abs_tol=1e-15)


def test_first_root_is_the_smallest_positive_root() -> None:
    assert first_root(1.0, -3.0, 2.0) == pytest.approx(1.0)  # roots 1 and 2
    assert first_root(-1.0, 1.0, 2.0) == pytest.approx(2.0)  # roots -1 and 2
    assert first_root(1.0, 3.0, 2.0) == math.inf  # roots -1 and -2
    assert first_root(1.0, -1.0, 2.0) == math.inf  # no real root
    assert first_root(0.0, -2.0, 1.0) == pytest.approx(0.5)  # linear


@settings(max_examples=600, deadline=None)
@given(
    coord,
    coord,
    angle,
    speed,
    turn,
    dts,
    gammas,
    margins,
    coord,
    coord,
    st.floats(0.05, 2.0),
    st.booleans(),
)
def test_the_clamp_keeps_a_static_constraint_exactly(
    x: float,
    y: float,
    th: float,
    u: float,
    om: float,
    dt: float,
    gamma: float,
    margin: float,
    px: float,
    py: float,
    d: float,
    inside: bool,
) -> None:
    """For any state in the safe set and any desired (u, omega), the clamped step keeps
    c_{k+1} >= (1 - gamma) c_k, in floats, through the world's own integrator."""
    if inside:  # the disc O: stay within d + 6 of (px, py)
        big = d + 6.0
        c0 = big * big - ((x - px) ** 2 + (y - py) ** 2)
        circle = (px, py, big, -1.0)
    else:
        c0 = c_out(x, y, px, py, d)
        circle = (px, py, d, 1.0)
    if c0 <= 0.0:
        return
    lim = static_limit(x, y, chord(th, om, dt), circle, gamma, margin)
    uc = min(u, lim)
    assert uc >= 0.0
    nx, ny, _ = step_pose(x, y, th, uc, om, dt)
    c1 = big * big - ((nx - px) ** 2 + (ny - py) ** 2) if inside else c_out(nx, ny, px, py, d)
    assert c1 >= (1.0 - gamma) * c0


@settings(max_examples=600, deadline=None)
@given(coord, coord, angle, speed, turn, coord, coord, angle, speed, turn, dts, gammas, margins)
def test_two_clamped_agents_that_hear_each_other_keep_their_constraint(
    x1: float,
    y1: float,
    t1: float,
    u1: float,
    o1: float,
    x2: float,
    y2: float,
    t2: float,
    u2: float,
    o2: float,
    dt: float,
    gamma: float,
    margin: float,
) -> None:
    """Each keeps its own linear share from the same two positions; together they keep
    c_{k+1} >= (1 - gamma) c_k."""
    d = 0.4
    c0 = c_out(x1, y1, x2, y2, d)
    if c0 <= 0.0:
        return
    a = min(u1, pair_limit(x1, y1, chord(t1, o1, dt), x2, y2, d, gamma, margin))
    b = min(u2, pair_limit(x2, y2, chord(t2, o2, dt), x1, y1, d, gamma, margin))
    n1 = step_pose(x1, y1, t1, a, o1, dt)
    n2 = step_pose(x2, y2, t2, b, o2, dt)
    assert c_out(n1[0], n1[1], n2[0], n2[1], d) >= (1.0 - gamma) * c0


@settings(max_examples=300, deadline=None)
@given(coord, coord, angle, coord, coord, angle, coord, coord, coord, coord)
def test_the_whole_law_keeps_every_constraint_its_proof_covers(
    x1: float,
    y1: float,
    t1: float,
    x2: float,
    y2: float,
    t2: float,
    gx1: float,
    gy1: float,
    gx2: float,
    gy2: float,
) -> None:
    """Two safe agents that hear each other, an obstacle and the disc O: after one step of
    each agent's whole law (escape and stall included), every constraint with c_k > 0 keeps
    c_{k+1} >= (1 - gamma) c_k."""
    _whole_law_step(Robot(), x1, y1, t1, x2, y2, t2, gx1, gy1, gx2, gy2)


@settings(max_examples=300, deadline=None)
@given(coord, coord, angle, coord, coord, angle, coord, coord, coord, coord)
def test_on_saturated_wheels_the_whole_law_keeps_every_constraint_too(
    x1: float,
    y1: float,
    t1: float,
    x2: float,
    y2: float,
    t2: float,
    gx1: float,
    gy1: float,
    gx2: float,
    gy2: float,
) -> None:
    """The same two agents as differential-drive GRITSbots (0.2 m/s at most, with a wheel
    limit that the paper's command exceeds): the law saturates its command before it clamps,
    so its command is one the wheels carry out as it is, and the world's step (the robot's
    own saturation, then the arc) keeps every constraint the proof covers."""
    _whole_law_step(Robot("diff_drive"), x1, y1, t1, x2, y2, t2, gx1, gy1, gx2, gy2)


def _whole_law_step(
    robot: Robot,
    x1: float,
    y1: float,
    t1: float,
    x2: float,
    y2: float,
    t2: float,
    gx1: float,
    gy1: float,
    gx2: float,
    gy2: float,
) -> None:
    region = (0.0, 0.0, 8.0 - 0.2, -1.0)
    obstacle = (1.0, -1.0, 0.4, 1.0)
    static = (region, obstacle)
    dt, gamma = 0.01, SafeOptions().gamma

    def law(i: int, j: int, goal: tuple[float, float]) -> SafeLaw:
        spec = LawSpec(i, (j,), dt, params(goal, static, {j: 0.2}), heard_by=(j,), robot=robot)
        return SafeLaw(spec)

    a, b = law(1, 2, (gx1, gy1)), law(2, 1, (gx2, gy2))
    ca = a.step(0.0, x1, y1, t1, [Neighbour(2, x2, y2, 0.0)])
    cb = b.step(0.0, x2, y2, t2, [Neighbour(1, x1, y1, 0.0)])
    done = [robot.actuate(c.u, c.omega) for c in (ca, cb)]  # what the world carries out
    for c, (u, omega) in zip((ca, cb), done, strict=True):
        assert u == pytest.approx(c.u, rel=1e-12, abs=1e-15)
        assert omega == pytest.approx(c.omega, rel=1e-12, abs=1e-15)
    n1 = step_pose(x1, y1, t1, done[0][0], done[0][1], dt)
    n2 = step_pose(x2, y2, t2, done[1][0], done[1][1], dt)
    pairs = [((x1, y1), n1, (x2, y2), n2, 0.4)]
    for (px, py), new in (((x1, y1), n1), ((x2, y2), n2)):
        c0 = c_out(px, py, 1.0, -1.0, 0.4)
        if c0 > 0.0:
            assert c_out(new[0], new[1], 1.0, -1.0, 0.4) >= (1.0 - gamma) * c0
        r0 = 7.8**2 - (px * px + py * py)
        if r0 > 0.0:
            assert 7.8**2 - (new[0] ** 2 + new[1] ** 2) >= (1.0 - gamma) * r0
    for p, np_, q, nq, d in pairs:
        c0 = c_out(p[0], p[1], q[0], q[1], d)
        if c0 > 0.0:
            assert c_out(np_[0], np_[1], nq[0], nq[1], d) >= (1.0 - gamma) * c0


def test_head_on_the_clamp_slows_and_says_so() -> None:
    spec = LawSpec(2, (3,), 0.01, params((2.0, 0.0), (), {3: 0.2}), heard_by=(3,))
    law = load_law("safe", spec)
    far = law.step(0.0, -1.0, 0.0, 0.0, [Neighbour(3, 1.5, 0.0, 0.0)])
    assert not far.status & CLAMPED
    law = load_law("safe", spec)
    near = law.step(0.0, 0.0, 0.0, 0.0, [Neighbour(3, 0.45, 0.0, 0.0)])
    assert near.status & CLAMPED and 0.0 <= near.u < 0.5


def one_way_leader(x: float, y: float) -> tuple[SafeLaw, list[float]]:
    """A follower at the origin (its goal) that hears agent 1, which does not hear it."""
    spec = LawSpec(2, (1,), 0.01, params((0.0, 0.0), (), {1: 0.2}), heard_by=())
    return SafeLaw(spec), [x, y]


def test_a_closing_leader_is_fled_at_full_speed() -> None:
    law, (lx, ly) = one_way_leader(-1.0, 0.05)
    cmd = law.step(0.0, 0.0, 0.0, 0.0, [Neighbour(1, lx, ly, 0.0)])
    assert not cmd.status & ESCAPING  # one position: no velocity yet
    cmd = law.step(0.01, 0.0, 0.0, 0.0, [Neighbour(1, lx + 0.005, ly, 0.0)])
    assert cmd.status & ESCAPING
    # away from it, and off its line on the side the follower is (below the leader's path)
    assert math.cos(cmd.phi) > 0.0 and math.sin(cmd.phi) < 0.0
    # facing that way, it goes at full speed k
    cmd = law.step(0.02, 0.0, 0.0, cmd.phi, [Neighbour(1, lx + 0.01, ly, 0.0)])
    assert cmd.status & ESCAPING and cmd.u == pytest.approx(1.0)


def test_an_escape_that_lies_behind_backs_out() -> None:
    law, (lx, ly) = one_way_leader(-1.0, 0.05)
    # facing the leader (theta = pi): the way out is behind, so it reverses, not turns round
    law.step(0.0, 0.0, 0.0, math.pi, [Neighbour(1, lx, ly, 0.0)])
    cmd = law.step(0.01, 0.0, 0.0, math.pi, [Neighbour(1, lx + 0.005, ly, 0.0)])
    assert cmd.status & ESCAPING and cmd.u < -0.5
    x, _y, _ = step_pose(0.0, 0.0, math.pi, cmd.u, cmd.omega, 0.01)
    assert x > 0.0  # away from the leader


def test_a_parked_leader_is_not_fled() -> None:
    law, (lx, ly) = one_way_leader(-0.5, 0.0)
    for k in range(5):
        cmd = law.step(k * 0.01, 0.0, 0.0, 0.0, [Neighbour(1, lx, ly, 0.0)])
        assert not cmd.status & ESCAPING


def test_a_stalled_agent_circulates_around_the_nearest_disc() -> None:
    # an obstacle between the agent and its goal, the agent held in place (no progress)
    static = ((1.0, 0.0, 0.4, 1.0),)
    spec = LawSpec(2, (), 0.01, params((3.0, 0.0), static), heard_by=())
    law = SafeLaw(spec)
    statuses = [law.step(k * 0.01, 0.45, 0.0, 0.0, []).status for k in range(260)]
    assert not any(s & CIRCULATING for s in statuses[:199])
    assert all(s & CIRCULATING for s in statuses[201:])
    off = SafeOptions(stall=False)
    law = SafeLaw(LawSpec(2, (), 0.01, params((3.0, 0.0), static), options=vars(off)))
    assert not any(law.step(k * 0.01, 0.45, 0.0, 0.0, []).status & CIRCULATING for k in range(260))


def test_an_unknown_option_is_refused() -> None:
    with pytest.raises(ValueError, match="gama"):
        SafeOptions.of({"gama": 0.2})


@settings(max_examples=300, deadline=None)
@given(coord, coord, angle, coord, coord, st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_escaping_forwards_or_backwards_keeps_the_static_constraints(
    x: float, y: float, th: float, lx: float, ly: float, vx: float, vy: float
) -> None:
    """A one-way neighbour closing in makes the agent escape, forwards or backing out; the
    obstacle and the disc O still keep c_{k+1} >= (1 - gamma) c_k."""
    obstacle = (0.5, 0.5, 0.4, 1.0)
    region = (0.0, 0.0, 7.8, -1.0)
    spec = LawSpec(2, (1,), 0.01, params((4.0, 4.0), (region, obstacle), {1: 0.2}), heard_by=())
    law = SafeLaw(spec)
    law.step(0.0, x, y, th, [Neighbour(1, lx - vx * 0.01, ly - vy * 0.01, 0.0)])
    cmd = law.step(0.01, x, y, th, [Neighbour(1, lx, ly, 0.0)])
    nx, ny, _ = step_pose(x, y, th, cmd.u, cmd.omega, 0.01)
    gamma = SafeOptions().gamma
    c0 = c_out(x, y, 0.5, 0.5, 0.4)
    if c0 > 0.0:
        assert c_out(nx, ny, 0.5, 0.5, 0.4) >= (1.0 - gamma) * c0
    r0 = 7.8**2 - (x * x + y * y)
    assert 7.8**2 - (nx * nx + ny * ny) >= (1.0 - gamma) * r0


def test_a_reversing_escape_is_clamped_on_the_reversed_chord() -> None:
    """Backing towards an obstacle just behind: the clamp limits |u| of a u < 0, and not a
    u > 0; and the limited reverse step keeps the constraint."""
    obstacle = (-0.45, 0.0, 0.4, 1.0)  # 0.05 behind the agent, which faces +x
    law = SafeLaw(LawSpec(2, (), 0.01, params((3.0, 0.0), (obstacle,)), heard_by=()))
    assert law.limit(0.0, 0.0, 0.0, 0.0, []) == math.inf
    back = law.limit(0.0, 0.0, 0.0, 0.0, [], reverse=True)
    assert 0.0 < back < 1.0
    x, y, _ = step_pose(0.0, 0.0, 0.0, -back, 0.0, 0.01)
    c0 = c_out(0.0, 0.0, -0.45, 0.0, 0.4)
    assert c_out(x, y, -0.45, 0.0, 0.4) >= (1.0 - SafeOptions().gamma) * c0
    x, y, _ = step_pose(0.0, 0.0, 0.0, -2.0 * back, 0.0, 0.01)
    assert c_out(x, y, -0.45, 0.0, 0.4) < (1.0 - SafeOptions().gamma) * c0  # it binds


def test_the_laws_defaults_are_the_configs() -> None:
    """SafeOptions mirrors [controller.safe] (an agent process never loads the config's
    models): the same fields, the same defaults."""
    from dataclasses import asdict

    from fleet.core.config import SafeConfig

    assert asdict(SafeOptions()) == SafeConfig().model_dump()
