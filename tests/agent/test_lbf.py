"""The LBF controller (agent.lbf), eqs. (2)-(11), and the traps of the paper's NOTES.md.

Expected values come from the paper's equations or from geometry (radial worlds where the
descent direction is known in closed form), never from running the code under test.
"""

from __future__ import annotations

import itertools
import math
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agent import lbf
from agent.lbf import (
    PaperLaw,
    PaperParams,
    Status,
    control,
    lbf_eval,
    lyapunov,
    status_names,
)
from fleet.core.control import Command
from fleet.core.geometry import Circle, circle_c, wrap_angle

SETTINGS = settings(
    max_examples=100,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
FEW = settings(SETTINGS, max_examples=50)

DELTAS = (1.0, 1.5, 3.0, 10.0)
PAPER_TOML = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"


# --- random worlds ----------------------------------------------------------------------------


@dataclass
class World:
    """A goal, the static constraints (region first, then obstacles) and the neighbours."""

    goal: tuple[float, float]
    r0: float
    static: list[Circle]
    neighbours: dict[int, tuple[float, float]] = field(default_factory=dict)
    nradius: dict[int, float] = field(default_factory=dict)

    def circles(self) -> list[Circle]:
        out = list(self.static)
        for j, (nx, ny) in self.neighbours.items():
            out.append((nx, ny, self.r0 + self.nradius[j], 1.0))
        return out

    def params(self, **kw: object) -> PaperParams:
        base = PaperParams(
            goal=self.goal,
            k=1.0,
            lam=5.0,
            radius=self.r0,
            delta=1.5,
            inverse=False,
            phi_dot="zero",
            hold_gradient=1e-12,
            static=tuple(self.static),
            neighbour_radius=dict(self.nradius),
        )
        return replace(base, **kw)  # type: ignore[arg-type]


def _polar(cx: float, cy: float, rad: float, ang: float) -> tuple[float, float]:
    return cx + rad * math.cos(ang), cy + rad * math.sin(ang)


def random_world(
    rnd: random.Random, max_obstacles: int = 3, max_neighbours: int = 3, goal_margin: float = 0.3
) -> World:
    """A connectivity disc, obstacles and neighbours, with the goal strictly inside the set
    (at least ``goal_margin`` from every collision boundary and 30 % of the radius from the
    region boundary)."""
    cx, cy = rnd.uniform(-5.0, 5.0), rnd.uniform(-5.0, 5.0)
    r0 = rnd.uniform(0.1, 0.3)
    big_d = rnd.uniform(3.0, 8.0) - r0
    goal = _polar(cx, cy, rnd.uniform(0.0, 0.7 * big_d), rnd.uniform(-math.pi, math.pi))
    w = World(goal=goal, r0=r0, static=[(cx, cy, big_d, -1.0)])

    def place(d: float) -> tuple[float, float]:
        px, py = _polar(cx, cy, rnd.uniform(0.0, 0.85 * big_d), rnd.uniform(-math.pi, math.pi))
        gap = math.hypot(px - goal[0], py - goal[1])
        need = d + goal_margin
        if gap < need:  # push it away from the goal
            ang = math.atan2(py - goal[1], px - goal[0]) if gap > 0 else rnd.uniform(-3, 3)
            px, py = _polar(goal[0], goal[1], need + rnd.uniform(0.0, 1.0), ang)
        return px, py

    for _ in range(rnd.randint(0, max_obstacles)):
        d = r0 + rnd.uniform(0.1, 0.6)
        px, py = place(d)
        w.static.append((px, py, d, 1.0))
    for j in range(rnd.randint(0, max_neighbours)):
        rj = rnd.uniform(0.1, 0.3)
        w.neighbours[j + 1] = place(r0 + rj)
        w.nradius[j + 1] = rj
    return w


def boundary_gap(x: float, y: float, circle: Circle) -> float:
    """Signed distance from the circle's boundary, positive inside the constrained set."""
    px, py, d, s = circle
    return s * (math.hypot(x - px, y - py) - d)


def random_inside(
    rnd: random.Random, circles: list[Circle], margin: float, tries: int = 400
) -> tuple[float, float] | None:
    """A point at least ``margin`` inside every constraint (None if none was found)."""
    cx, cy, big_d, _ = circles[0]
    for _ in range(tries):
        x, y = _polar(cx, cy, big_d * math.sqrt(rnd.random()), rnd.uniform(-math.pi, math.pi))
        if all(boundary_gap(x, y, c) >= margin for c in circles):
            return x, y
    return None


def inward_normal(x: float, y: float, circle: Circle) -> tuple[float, float]:
    """Unit grad c at (x, y): the direction into the constrained set."""
    px, py, _, s = circle
    n = math.hypot(x - px, y - py)
    return s * (x - px) / n, s * (y - py) / n


def angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


def finite_command(cmd: Command) -> bool:
    return all(math.isfinite(v) for v in (cmd.u, cmd.omega, cmd.V, cmd.phi))


worlds = st.randoms(use_true_random=False).map(random_world)


# --- circle_c, wrap_angle, status_names -------------------------------------------------------


@SETTINGS
@given(
    x=st.floats(-50, 50),
    y=st.floats(-50, 50),
    px=st.floats(-50, 50),
    py=st.floats(-50, 50),
    d=st.floats(0.01, 20),
)
def test_circle_c_matches_eqs_2_and_5(x: float, y: float, px: float, py: float, d: float) -> None:
    dist2 = (x - px) ** 2 + (y - py) ** 2
    assert circle_c(x, y, (px, py, d, 1.0)) == pytest.approx(dist2 - d * d, rel=1e-12, abs=1e-9)
    assert circle_c(x, y, (px, py, d, -1.0)) == pytest.approx(d * d - dist2, rel=1e-12, abs=1e-9)


@SETTINGS
@given(a=st.floats(-1e6, 1e6))
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    # same angle: a - w is a multiple of 2 pi (up to rounding of the multiple)
    k = round((a - w) / (2.0 * math.pi))
    assert a - w - 2.0 * math.pi * k == pytest.approx(0.0, abs=1e-9 * max(1.0, abs(a)))


def test_wrap_angle_edges() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3.0 * math.pi) == pytest.approx(math.pi, abs=1e-12)
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(2.0 * math.pi) == pytest.approx(0.0, abs=1e-15)
    assert wrap_angle(-0.5) == -0.5
    assert wrap_angle(4.0) == pytest.approx(4.0 - 2.0 * math.pi, abs=1e-15)
    assert wrap_angle(-4.0) == pytest.approx(2.0 * math.pi - 4.0, abs=1e-15)
    for n in range(-5, 6):  # just either side of -pi (+2 pi n): never -pi
        for a in (math.nextafter(-math.pi, 0.0), math.nextafter(-math.pi, -4.0)):
            w = wrap_angle(a + 2.0 * math.pi * n)
            assert -math.pi < w <= math.pi


def test_status_names() -> None:
    assert status_names(0) == []
    assert status_names(Status.OK) == []
    assert status_names(Status.BLOCKED_GOAL | Status.BAD_INPUT) == ["BLOCKED_GOAL", "BAD_INPUT"]
    assert set(status_names(sum(int(f) for f in Status))) == {
        "HOLD_HEADING",
        "BLOCKED_GOAL",
        "OVERSHOOT",
        "SATURATED",
        "BAD_INPUT",
    }


# --- the closed-form gradient against finite differences --------------------------------------


def _fd_states(seed: int, n: int, margin: float) -> list[tuple[World, float, float]]:
    rnd = random.Random(seed)
    out: list[tuple[World, float, float]] = []
    while len(out) < n:
        w = random_world(rnd, max_obstacles=4, max_neighbours=4)
        p = random_inside(rnd, w.circles(), margin)
        if p is not None:
            out.append((w, p[0], p[1]))
    return out


def _central_gradient(
    f: Callable[[float, float], float], x: float, y: float, h: float
) -> tuple[float, float]:
    return (
        (f(x + h, y) - f(x - h, y)) / (2.0 * h),
        (f(x, y + h) - f(x, y - h)) / (2.0 * h),
    )


def big_v_of(
    goal: tuple[float, float], circles: list[Circle], delta: float, inverse: bool
) -> Callable[[float, float], float]:
    """V of eq. (9) as a function of the own position alone."""
    return lambda x, y: lyapunov(x, y, goal[0], goal[1], circles, delta, inverse)[0]


def small_v_of(
    goal: tuple[float, float], circles: list[Circle], delta: float, inverse: bool
) -> Callable[[float, float], float]:
    """v of eq. (8) as a function of the own position alone."""
    return lambda x, y: float(lbf_eval(x, y, goal[0], goal[1], circles, delta, inverse).v)


def _close(g: tuple[float, float], ref: tuple[float, float], rel: float, abs_: float) -> bool:
    err = math.hypot(g[0] - ref[0], g[1] - ref[1])
    return err <= rel * math.hypot(*ref) + abs_


@pytest.mark.parametrize("inverse", [False, True], ids=["log", "inverse"])
@pytest.mark.parametrize("delta", DELTAS)
def test_lyapunov_gradient_matches_central_difference(inverse: bool, delta: float) -> None:
    """dV/dx, dV/dy of eq. (9) against a central difference of V, strictly inside the set."""
    failures = []
    for n, (w, x, y) in enumerate(_fd_states(seed=1000 + int(10 * delta), n=120, margin=0.1)):
        circles = w.circles()
        big_v, dvx, dvy = lyapunov(x, y, w.goal[0], w.goal[1], circles, delta, inverse)
        assert 0.0 <= big_v < 1.0
        fd = _central_gradient(big_v_of(w.goal, circles, delta, inverse), x, y, 1e-6)
        if not _close((dvx, dvy), fd, rel=1e-5, abs_=1e-9):
            failures.append((n, (x, y), (dvx, dvy), fd))
    assert not failures, failures[:3]


@pytest.mark.parametrize("inverse", [False, True], ids=["log", "inverse"])
@pytest.mark.parametrize("delta", DELTAS)
def test_lbf_eval_gradient_of_v_matches_central_difference(inverse: bool, delta: float) -> None:
    """The gradient of v (eq. 8) itself, before the V = v/(1+v) map."""
    failures = []
    for n, (w, x, y) in enumerate(_fd_states(seed=2000 + int(10 * delta), n=80, margin=0.1)):
        circles = w.circles()
        gx, gy = w.goal
        r = lbf_eval(x, y, gx, gy, circles, delta, inverse)
        assert r.status == 0
        fd = _central_gradient(small_v_of(w.goal, circles, delta, inverse), x, y, 1e-6)
        if not _close((r.dvx, r.dvy), fd, rel=1e-5, abs_=1e-8):
            failures.append((n, (x, y), (r.dvx, r.dvy), fd))
    assert not failures, failures[:3]


@pytest.mark.parametrize("inverse", [False, True], ids=["log", "inverse"])
@pytest.mark.parametrize("delta", [1.0, 1.5, 3.0])
def test_gradient_with_blocked_goal_matches_central_difference(inverse: bool, delta: float) -> None:
    """With an obstacle over the goal the term falls back to the bare barrier; the gradient
    is still the gradient of the V that is returned."""
    rnd = random.Random(77 + int(10 * delta))
    checked = 0
    while checked < 40:
        w = random_world(rnd, max_obstacles=2, max_neighbours=1)
        d = w.r0 + rnd.uniform(0.3, 1.0)
        w.static.append((w.goal[0] + rnd.uniform(-0.2, 0.2), w.goal[1], d, 1.0))  # covers goal
        circles = w.circles()
        p = random_inside(rnd, circles, 0.05)
        if p is None:
            continue
        x, y = p
        # stay off the c == 1 seam of the fallback term, where V is only C1
        if abs(circle_c(x, y, circles[-1]) - 1.0) < 1e-3:
            continue
        gx, gy = w.goal
        _, dvx, dvy = lyapunov(x, y, gx, gy, circles, delta, inverse)
        assert lbf_eval(x, y, gx, gy, circles, delta, inverse).status & Status.BLOCKED_GOAL
        fd = _central_gradient(big_v_of(w.goal, circles, delta, inverse), x, y, 1e-7)
        assert _close((dvx, dvy), fd, rel=1e-4, abs_=1e-8), ((x, y), (dvx, dvy), fd)
        checked += 1


# --- eq. (8): the combination, checked term by term -------------------------------------------


def _logsumexp_combination(vs: list[float], delta: float) -> float:
    """(sum v_k^delta)^(1/delta), in log space (no overflow for any delta)."""
    pos = [v for v in vs if v > 0.0]
    if not pos:
        return 0.0
    logs = [delta * math.log(v) for v in pos]
    top = max(logs)
    return math.exp((top + math.log(math.fsum(math.exp(t - top) for t in logs))) / delta)


@pytest.mark.parametrize("inverse", [False, True], ids=["log", "inverse"])
@pytest.mark.parametrize("delta", [*DELTAS, 1000.0])
def test_combination_is_eq_8_of_the_single_terms(inverse: bool, delta: float) -> None:
    """v of all constraints = (sum_k v_k^delta)^(1/delta), v_k = v of constraint k alone, and
    grad v = sum_k (v_k / v)^(delta-1) grad v_k; including delta = 1000, where the naive
    sum overflows."""
    for w, x, y in _fd_states(seed=3000 + int(delta), n=60, margin=0.02):
        circles = w.circles()
        gx, gy = w.goal
        singles = [lbf_eval(x, y, gx, gy, [c], delta, inverse) for c in circles]
        vs = [float(s.v) for s in singles]
        whole = lbf_eval(x, y, gx, gy, circles, delta, inverse)
        assert whole.status == 0
        v = _logsumexp_combination(vs, delta)
        assert whole.v == pytest.approx(v, rel=1e-9)
        gxr = math.fsum(
            (vk / v) ** (delta - 1.0) * s.dvx for vk, s in zip(vs, singles, strict=True)
        )
        gyr = math.fsum(
            (vk / v) ** (delta - 1.0) * s.dvy for vk, s in zip(vs, singles, strict=True)
        )
        assert _close((whole.dvx, whole.dvy), (gxr, gyr), rel=1e-8, abs_=1e-12)


def test_large_delta_with_large_terms_does_not_overflow() -> None:
    """delta = 1000 with terms V_k >> 1 (agent very close to an obstacle, far neighbours):
    V_k^1000 overflows a float, but v must be max V_k up to a factor n^(1/delta)."""
    region = (0.0, 0.0, 50.0, -1.0)
    obstacle = (3.0, 0.0, 0.5, 1.0)
    far = [(40.0 * math.cos(a), 40.0 * math.sin(a), 0.4, 1.0) for a in (0.5, 1.5, 2.5, 3.5)]
    circles = [region, obstacle, *far]
    x, y = 3.0 + 0.5 + 1e-9, 0.0
    singles = [lbf_eval(x, y, 0.0, 1.0, [c], 1000.0).v for c in circles]
    big = max(singles)
    assert big > 1.0 and big**2 > 300.0  # so that big**1000 is far past the float range
    r = lbf_eval(x, y, 0.0, 1.0, circles, 1000.0)
    assert math.isfinite(r.v) and math.isfinite(r.dvx) and math.isfinite(r.dvy)
    assert big <= r.v <= big * len(circles) ** (1.0 / 1000.0) * (1.0 + 1e-12)
    p = PaperParams(
        goal=(0.0, 1.0),
        k=1.0,
        lam=5.0,
        radius=0.2,
        delta=1000.0,
        inverse=False,
        phi_dot="analytic",
        hold_gradient=1e-12,
        static=(region, obstacle),
    )
    nbrs = {j + 1: (c[0], c[1]) for j, c in enumerate(far)}
    cmd = PaperLaw(p).step(0.0, x, y, 0.3, nbrs)
    assert finite_command(cmd)
    assert not cmd.status & (Status.OVERSHOOT | Status.BAD_INPUT)
    # the agent sits just right of the obstacle: it is pushed right, away from it
    assert math.cos(cmd.phi) > 0.9


# --- properties of V ---------------------------------------------------------------------------


@SETTINGS
@given(w=worlds, delta=st.sampled_from(DELTAS), inverse=st.booleans())
def test_v_is_zero_at_the_goal(w: World, delta: float, inverse: bool) -> None:
    gx, gy = w.goal
    v_goal, dvx, dvy = lyapunov(gx, gy, gx, gy, w.circles(), delta, inverse)
    assert v_goal == pytest.approx(0.0, abs=1e-15)
    assert math.hypot(dvx, dvy) == pytest.approx(0.0, abs=1e-12)


@SETTINGS
@given(
    w=worlds,
    rnd=st.randoms(use_true_random=False),
    delta=st.sampled_from([*DELTAS, 1000.0]),
    inverse=st.booleans(),
)
def test_v_in_unit_interval_inside_the_set(
    w: World, rnd: random.Random, delta: float, inverse: bool
) -> None:
    p = random_inside(rnd, w.circles(), margin=1e-3)
    assume(p is not None)
    assert p is not None
    gx, gy = w.goal
    V, dvx, dvy = lyapunov(p[0], p[1], gx, gy, w.circles(), delta, inverse)
    assert 0.0 <= V < 1.0
    assert math.isfinite(dvx) and math.isfinite(dvy)
    # and it is positive away from the goal (eq. 4: zero only at the goal)
    if math.hypot(p[0] - gx, p[1] - gy) > 1e-3:
        assert V > 0.0


EPS_LADDER = (1e-6, 1e-7, 1e-8, 1e-9, 1e-10)


def _boundary_case(w: World, rnd: random.Random) -> tuple[int, float] | None:
    """A constraint index and a boundary angle whose boundary point lies well inside every
    other constraint."""
    circles = w.circles()
    k = rnd.randrange(len(circles))
    px, py, d, _ = circles[k]
    ang = rnd.uniform(-math.pi, math.pi)
    bx, by = _polar(px, py, d, ang)
    if all(boundary_gap(bx, by, c) > 0.1 for j, c in enumerate(circles) if j != k):
        return k, ang
    return None


@SETTINGS
@given(
    w=worlds,
    rnd=st.randoms(use_true_random=False),
    delta=st.sampled_from(DELTAS),
    inverse=st.booleans(),
)
def test_v_tends_to_one_at_every_boundary(
    w: World, rnd: random.Random, delta: float, inverse: bool
) -> None:
    """Approaching any boundary (region, obstacle, neighbour) along its normal, v grows without
    bound and V -> 1; and -grad V points into the set (the descent direction leads away)."""
    case = _boundary_case(w, rnd)
    assume(case is not None)
    assert case is not None
    k, ang = case
    circles = w.circles()
    px, py, d, s = circles[k]
    gx, gy = w.goal
    vs, Vs = [], []
    for eps in EPS_LADDER:
        x, y = _polar(px, py, d + s * eps, ang)  # eps inside the boundary
        assert circle_c(x, y, circles[k]) > 0.0
        r = lbf_eval(x, y, gx, gy, circles, delta, inverse)
        V, dvx, dvy = lyapunov(x, y, gx, gy, circles, delta, inverse)
        vs.append(r.v)
        Vs.append(V)
        nx, ny = inward_normal(x, y, circles[k])
        gnorm = math.hypot(dvx, dvy)
        assert gnorm > 0.0
        assert (-dvx * nx - dvy * ny) / gnorm > 0.9, (eps, k)
    assert all(b > a for a, b in itertools.pairwise(vs)), vs  # strictly increasing as eps shrinks
    assert all(b >= a for a, b in itertools.pairwise(Vs)), Vs
    assert all(V <= 1.0 for V in Vs)
    assert Vs[-1] > (1.0 - 1e-6 if inverse else 0.99)


@SETTINGS
@given(w=worlds, rnd=st.randoms(use_true_random=False), inverse=st.booleans())
def test_neighbour_boundary_through_the_controller(
    w: World, rnd: random.Random, inverse: bool
) -> None:
    """The agent-agent boundary as the controller builds it (d = own + neighbour radius):
    Command.V -> 1 and the reference heading phi points away from the neighbour."""
    assume(w.neighbours)
    j = rnd.choice(sorted(w.neighbours))
    nx, ny = w.neighbours[j]
    d = w.r0 + w.nradius[j]
    ang = rnd.uniform(-math.pi, math.pi)
    bx, by = _polar(nx, ny, d, ang)
    k = len(w.static) + list(w.neighbours).index(j)
    others = [c for i, c in enumerate(w.circles()) if i != k]
    assume(all(boundary_gap(bx, by, c) > 0.1 for c in others))
    ctrl = PaperLaw(w.params(inverse=inverse))
    prev = -1.0
    for eps in EPS_LADDER:
        x, y = _polar(nx, ny, d + eps, ang)
        cmd = ctrl.step(0.0, x, y, 0.0, w.neighbours)
        assert finite_command(cmd)
        assert cmd.status & (Status.OVERSHOOT | Status.BLOCKED_GOAL) == 0
        assert prev <= cmd.V
        prev = cmd.V
        assert math.cos(cmd.phi - ang) > 0.9  # ang: the bearing from the neighbour to us
    assert prev > (1.0 - 1e-6 if inverse else 0.99)


@SETTINGS
@given(
    w=worlds,
    off=st.one_of(
        st.just((0.0, 0.0)),
        st.tuples(st.floats(1e-9, 3.0), st.floats(-math.pi, math.pi)).map(
            lambda t: (t[0] * math.cos(t[1]), t[0] * math.sin(t[1]))
        ),
    ),
    k=st.floats(0.1, 3.0),
    inverse=st.booleans(),
)
def test_speed_is_nonnegative_and_zero_only_at_the_goal(
    w: World, off: tuple[float, float], k: float, inverse: bool
) -> None:
    """u = k tanh(|r - r_d|) (eqs. 10a, 11a): u >= 0, u < k, and u == 0 iff at the goal."""
    x, y = w.goal[0] + off[0], w.goal[1] + off[1]
    cmd = PaperLaw(w.params(k=k, inverse=inverse)).step(0.0, x, y, 0.1, w.neighbours)
    assert finite_command(cmd)
    assert 0.0 <= cmd.u <= k
    at_goal = (x, y) == w.goal
    assert (cmd.u == 0.0) == at_goal
    assert cmd.u == pytest.approx(k * math.tanh(math.hypot(x - w.goal[0], y - w.goal[1])))


@SETTINGS
@given(
    w=worlds,
    rnd=st.randoms(use_true_random=False),
    delta=st.sampled_from(DELTAS),
    inverse=st.booleans(),
    theta=st.floats(-20.0, 20.0),
)
def test_command_follows_eqs_10_11_inside_the_set(
    w: World, rnd: random.Random, delta: float, inverse: bool, theta: float
) -> None:
    """Inside the set: V, phi = atan2(-dV/dy, -dV/dx) and omega = -lambda wrap(theta - phi)
    (phi_dot = 'zero') are those of eq. (9)'s closed form."""
    p = random_inside(rnd, w.circles(), margin=0.01)
    assume(p is not None)
    assert p is not None
    x, y = p
    params = w.params(delta=delta, inverse=inverse, lam=3.0)
    cmd = PaperLaw(params).step(0.0, x, y, theta, w.neighbours)
    big_v, dvx, dvy = lyapunov(x, y, w.goal[0], w.goal[1], w.circles(), delta, inverse)
    assume(math.hypot(dvx, dvy) > 1e-9)
    assert cmd.status == Status.OK
    assert math.isclose(cmd.V, big_v, rel_tol=1e-9, abs_tol=1e-15)
    assert angle_diff(cmd.phi, math.atan2(-dvy, -dvx)) < 1e-9
    assert cmd.omega == pytest.approx(-3.0 * wrap_angle(theta - cmd.phi), rel=1e-12, abs=1e-12)
    assert -math.pi <= cmd.phi <= math.pi


def test_fast_float_path_agrees_with_lbf_eval() -> None:
    """The float-only shortcut makes the very values lbf_eval makes: the same floats (==),
    since it does the same operations in the same order. A rename fails here, not skips."""
    fast = lbf.lbf_eval_float
    rnd = random.Random(5)
    for n in range(300):
        w = random_world(rnd, max_obstacles=3, max_neighbours=3)
        circles = w.circles()
        if n % 3 == 0:  # a few blocked goals and overshoots too
            circles.append((w.goal[0], w.goal[1], 0.5, 1.0))
        p = random_inside(rnd, circles[:1], 0.0) or w.goal
        for delta in (1.0, 1.5, 1000.0):
            for inverse in (False, True):
                a = lbf_eval(p[0], p[1], w.goal[0], w.goal[1], circles, delta, inverse)
                b = fast(p[0], p[1], w.goal[0], w.goal[1], circles, delta, inverse)
                assert int(a.status) == int(b.status)
                for u, v in zip(a, b, strict=True):
                    assert float(u) == float(v) or (u != u and v != v), (n, delta, inverse, a, b)


# --- traps: blocked goal -----------------------------------------------------------------------


@pytest.mark.parametrize("inverse", [False, True], ids=["log", "inverse"])
@pytest.mark.parametrize("phi_dot", ["zero", "finite_difference", "analytic"])
def test_blocked_goal_neighbour_on_the_goal(inverse: bool, phi_dot: str) -> None:
    """A neighbour parked on the goal: c(r_d) < 0, the recentring is undefined. The command is
    defined, BLOCKED_GOAL is flagged, and near the neighbour the agent is pushed away."""
    goal = (1.0, 2.0)
    region = (0.0, 0.0, 6.0, -1.0)
    p = PaperParams(
        goal=goal,
        k=1.0,
        lam=5.0,
        radius=0.2,
        delta=1.5,
        inverse=inverse,
        phi_dot=phi_dot,
        hold_gradient=1e-12,
        static=(region,),
        neighbour_radius={7: 0.2},
    )
    ctrl = PaperLaw(p)
    for n, ang in enumerate((0.3, 1.9, -2.5, 3.0)):
        for gap in (0.6, 0.41, 0.4 + 1e-9):  # c = gap^2 - 0.16 < 1: the fallback term is active
            x, y = _polar(goal[0], goal[1], gap, ang)
            cmd = ctrl.step(0.01 * n, x, y, 0.5, {7: goal})
            assert finite_command(cmd)
            assert cmd.status & Status.BLOCKED_GOAL
            assert not cmd.status & Status.OVERSHOOT
            assert 0.0 <= cmd.V <= 1.0
            # away from the neighbour (the bearing from goal to agent is ang)
            assert math.cos(cmd.phi - ang) > 0.5
    # the neighbour alone, far enough for the fallback term to vanish: still defined
    p2 = replace(p, static=())
    cmd = PaperLaw(p2).step(0.0, goal[0] + 3.0, goal[1], 0.5, {7: goal})
    assert finite_command(cmd)
    assert cmd.status & Status.BLOCKED_GOAL


def test_blocked_goal_obstacle_over_the_goal() -> None:
    goal = (0.0, 0.0)
    params = PaperParams(
        goal=goal,
        k=1.0,
        lam=5.0,
        radius=0.2,
        delta=1.5,
        inverse=False,
        phi_dot="zero",
        hold_gradient=1e-12,
        static=((0.0, 0.0, 6.0, -1.0), (0.1, 0.0, 0.5, 1.0)),
    )
    for phi_dot in ("zero", "finite_difference", "analytic"):
        ctrl = PaperLaw(replace(params, phi_dot=phi_dot))
        for n in range(5):
            cmd = ctrl.step(0.01 * n, 0.7 + 0.01 * n, 0.2, 1.0, {})
            assert finite_command(cmd)
            assert cmd.status & Status.BLOCKED_GOAL


# --- traps: overshoot --------------------------------------------------------------------------


def _params(**kw: object) -> PaperParams:
    base = PaperParams(
        goal=(0.0, 0.0),
        k=1.0,
        lam=5.0,
        radius=0.2,
        delta=1.5,
        inverse=False,
        phi_dot="finite_difference",
        hold_gradient=1e-12,
        static=((0.0, 0.0, 5.8, -1.0), (3.0, 1.0, 0.5, 1.0)),
        neighbour_radius={2: 0.2},
    )
    return replace(base, **kw)  # type: ignore[arg-type]


OVERSHOOTS = [
    # (own position, neighbours, the violated circle)
    pytest.param((-2.1, 0.1), {2: (-2.0, 0.0)}, (-2.0, 0.0, 0.4, 1.0), id="inside-neighbour"),
    pytest.param((-2.4, 0.0), {2: (-2.0, 0.0)}, (-2.0, 0.0, 0.4, 1.0), id="on-neighbour-edge"),
    pytest.param((3.2, 0.7), {}, (3.0, 1.0, 0.5, 1.0), id="inside-obstacle"),
    pytest.param((4.0, 4.5), {}, (0.0, 0.0, 5.8, -1.0), id="outside-region"),
    pytest.param((-100.0, 30.0), {}, (0.0, 0.0, 5.8, -1.0), id="far-outside-region"),
]


@pytest.mark.parametrize("inverse", [False, True], ids=["log", "inverse"])
@pytest.mark.parametrize("phi_dot", ["zero", "finite_difference", "analytic"])
@pytest.mark.parametrize(("pos", "nbrs", "violated"), OVERSHOOTS)
def test_overshoot_escapes_along_grad_c(
    pos: tuple[float, float],
    nbrs: dict[int, tuple[float, float]],
    violated: Circle,
    inverse: bool,
    phi_dot: str,
) -> None:
    assert circle_c(pos[0], pos[1], violated) <= 0.0
    ctrl = PaperLaw(_params(inverse=inverse, phi_dot=phi_dot))
    for n in range(3):  # repeated updates stay defined too
        cmd = ctrl.step(0.01 * n, pos[0], pos[1], 2.0, nbrs)
        assert finite_command(cmd)
        assert cmd.status & Status.OVERSHOOT
        assert cmd.V == 1.0
        nx, ny = inward_normal(pos[0], pos[1], violated)  # unit grad c
        assert angle_diff(cmd.phi, math.atan2(ny, nx)) < 1e-9
        assert cmd.omega == pytest.approx(-5.0 * wrap_angle(2.0 - cmd.phi))


def test_overshoot_of_two_constraints_escapes_along_the_sum_of_unit_normals() -> None:
    # outside the region and inside an obstacle at once
    params = _params(static=((0.0, 0.0, 5.8, -1.0), (6.0, 0.5, 1.0, 1.0)))
    x, y = 6.2, 0.0
    n1 = inward_normal(x, y, (0.0, 0.0, 5.8, -1.0))
    n2 = inward_normal(x, y, (6.0, 0.5, 1.0, 1.0))
    cmd = PaperLaw(params).step(0.0, x, y, 0.0, {})
    assert cmd.status & Status.OVERSHOOT
    assert angle_diff(cmd.phi, math.atan2(n1[1] + n2[1], n1[0] + n2[0])) < 1e-9


def test_overshoot_at_the_centre_of_a_neighbour_holds_heading() -> None:
    """On a neighbour's centre grad c = 0: no escape direction; hold the heading."""
    cmd = PaperLaw(_params()).step(0.0, -2.0, 0.0, 1.25, {2: (-2.0, 0.0)})
    assert finite_command(cmd)
    assert cmd.status & Status.OVERSHOOT
    assert cmd.status & Status.HOLD_HEADING
    assert cmd.phi == 1.25
    assert cmd.omega == 0.0


# --- traps: numerical range ---------------------------------------------------------------------


@pytest.mark.parametrize("delta", [1.0, 1.5, 10.0, 1000.0])
@pytest.mark.parametrize("phi_dot", ["zero", "finite_difference", "analytic"])
def test_inverse_barrier_at_the_closest_representable_distance(delta: float, phi_dot: str) -> None:
    """The inverse barrier a few ulps outside a neighbour: c ~ 1e-16, V_k ~ 1e32, gradient
    ~ 1e50. The command stays finite and pushes straight away from the neighbour."""
    nx, ny, d = -2.0, 1.0, 0.4
    x = nx + d
    params = _params(inverse=True, delta=delta, phi_dot=phi_dot, goal=(0.0, 0.0))
    ctrl = PaperLaw(params)
    steps = 0
    for _ in range(6):
        x = math.nextafter(x, 10.0)
        if circle_c(x, ny, (nx, ny, d, 1.0)) <= 0.0:
            continue
        cmd = ctrl.step(0.01 * steps, x, ny, 0.0, {2: (nx, ny)})
        steps += 1
        assert finite_command(cmd)
        assert not cmd.status & (Status.OVERSHOOT | Status.BAD_INPUT)
        assert abs(cmd.V - 1.0) <= 1e-12
        assert angle_diff(cmd.phi, 0.0) < 1e-6  # +x: straight out of the neighbour
    assert steps >= 3


def test_saturated_combination_is_finite_and_flagged() -> None:
    """A world at length scale 1e-60 with the inverse barrier near a neighbour: grad V_k
    overflows the float range, which is SATURATED; the command is still finite."""
    S = 1e-60
    params = PaperParams(
        goal=(0.0, 0.0),
        k=1.0,
        lam=5.0,
        radius=0.2 * S,
        delta=1.5,
        inverse=True,
        phi_dot="zero",
        hold_gradient=1e-300,
        static=(),
        neighbour_radius={},
    )
    nx, ny = 3.0 * S, 1.0 * S
    x, y = nx + 0.4 * S * (1.0 + 1e-6), ny
    cmd = PaperLaw(params).step(0.0, x, y, 1.0, {0: (nx, ny)})
    assert finite_command(cmd)
    assert cmd.status & Status.SATURATED
    assert cmd.V == 1.0
    # the escape is away from the neighbour (the neighbour is at -x of the agent)
    assert math.cos(cmd.phi) > 0.0


def test_saturated_heading_follows_the_dominant_gradient() -> None:
    """SATURATED must "steer by the dominant terms alone". The LBF direction is invariant
    under scaling the whole world (c scales as S^2, the gradient by a power of S), so phi at
    scale 1e-60 (SATURATED) must be the phi of the same world at scale 1 (status OK, phi ~ 0:
    straight away from the neighbour).

    Known bug: ``_saturated`` treats "one gradient component infinite" like "both huge" and
    takes copysign of each, so a gradient (-inf, -finite) becomes the diagonal (-1, -1) and
    phi = pi/4 instead of ~0."""

    def phi_at(S: float) -> Command:
        params = PaperParams(
            goal=(0.0, 0.0),
            k=1.0,
            lam=5.0,
            radius=0.2 * S,
            delta=1.5,
            inverse=True,
            phi_dot="zero",
            hold_gradient=1e-300,
            static=(),
            neighbour_radius={},
        )
        nx, ny = 3.0 * S, 1.0 * S
        return PaperLaw(params).step(0.0, nx + 0.4 * S * (1.0 + 1e-6), ny, 1.0, {0: (nx, ny)})

    unit, tiny = phi_at(1.0), phi_at(1e-60)
    assert unit.status == Status.OK
    assert tiny.status & Status.SATURATED
    assert angle_diff(tiny.phi, unit.phi) < 1e-3, (tiny.phi, unit.phi)


# --- traps: no gradient -------------------------------------------------------------------------


@pytest.mark.parametrize("phi_dot", ["zero", "finite_difference", "analytic"])
@SETTINGS
@given(w=worlds, theta=st.floats(-10.0, 10.0), inverse=st.booleans())
def test_at_the_goal_the_heading_is_held(
    phi_dot: str, w: World, theta: float, inverse: bool
) -> None:
    ctrl = PaperLaw(w.params(phi_dot=phi_dot, inverse=inverse))
    ctrl.step(0.0, w.goal[0] + 0.5, w.goal[1], theta, w.neighbours)  # a history for phi_dot
    cmd = ctrl.step(0.01, w.goal[0], w.goal[1], theta, w.neighbours)
    assert finite_command(cmd)
    assert cmd.status & Status.HOLD_HEADING
    assert cmd.omega == 0.0
    assert cmd.u == 0.0
    assert abs(cmd.V) <= 1e-15
    assert angle_diff(cmd.phi, theta) < 1e-12


def test_at_a_saddle_the_heading_is_held() -> None:
    """Behind an obstacle on the axis through the goal, grad V = 0 at a critical point
    (found by bisection on dV/dx; dV/dy = 0 there by symmetry): hold the heading."""
    circles: list[Circle] = [(0.0, 0.0, 5.0, -1.0), (2.0, 0.0, 0.5, 1.0)]

    def dvx(x: float) -> float:
        return lbf_eval(x, 0.0, 0.0, 0.0, circles, 1.5).dvx

    lo, hi = 2.5 + 1e-6, 5.0 - 1e-6
    assert dvx(lo) < 0.0 < dvx(hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if dvx(mid) < 0.0:
            lo = mid
        else:
            hi = mid
    xs = lo if abs(dvx(lo)) < abs(dvx(hi)) else hi
    gmag = abs(dvx(xs))
    assert gmag < 1e-6
    params = PaperParams(
        goal=(0.0, 0.0),
        k=1.0,
        lam=5.0,
        radius=0.2,
        delta=1.5,
        inverse=False,
        phi_dot="finite_difference",
        hold_gradient=10.0 * gmag + 1e-300,
        static=tuple(circles),
    )
    cmd = PaperLaw(params).step(0.0, xs, 0.0, -2.0, {})
    assert cmd.status & Status.HOLD_HEADING
    assert cmd.omega == 0.0
    assert cmd.phi == -2.0
    assert cmd.u > 0.0  # not at the goal: the agent still moves, on its held heading


# --- traps: angles ------------------------------------------------------------------------------


RADIAL = PaperParams(
    goal=(0.0, 0.0),
    k=1.0,
    lam=4.0,
    radius=0.2,
    delta=1.5,
    inverse=False,
    phi_dot="zero",
    hold_gradient=1e-12,
    static=((0.0, 0.0, 10.0, -1.0),),
)
"""The region alone with the goal at its centre: V is radial, so -grad V points at the goal and
phi = atan2(-y, -x) exactly."""


@SETTINGS
@given(
    x=st.floats(-9.0, 9.0),
    y=st.floats(-9.0, 9.0),
    theta=st.floats(-math.pi, math.pi),
    n=st.integers(-50, 50),
    phi_dot=st.sampled_from(["zero", "finite_difference", "analytic"]),
)
def test_omega_uses_the_wrapped_heading_error(
    x: float, y: float, theta: float, n: int, phi_dot: str
) -> None:
    assume(0.05 < math.hypot(x, y) < 9.5)
    # an error of exactly +-pi is the one ambiguous heading: stay clear of it
    assume(abs(wrap_angle(theta - math.atan2(-y, -x))) < math.pi - 1e-6)
    params = replace(RADIAL, phi_dot=phi_dot)
    base = PaperLaw(params).step(0.0, x, y, theta, {})
    turned = PaperLaw(params).step(0.0, x, y, theta + 2.0 * math.pi * n, {})
    assert base.status == turned.status == Status.OK
    assert angle_diff(base.phi, math.atan2(-y, -x)) < 1e-12
    assert turned.omega == pytest.approx(base.omega, abs=1e-9)
    # |omega| <= lambda * pi (+ phi_dot) : the shortest way round, never the long way
    if phi_dot == "zero":
        assert abs(base.omega) <= 4.0 * math.pi + 1e-12
        assert base.omega == pytest.approx(-4.0 * wrap_angle(theta - math.atan2(-y, -x)))
    # theta = phi + 2 pi n steers exactly like theta = phi: no turn at all
    phi = base.phi
    aligned = PaperLaw(params).step(0.0, x, y, phi, {})
    spun = PaperLaw(params).step(0.0, x, y, phi + 2.0 * math.pi * n, {})
    if phi_dot == "zero":
        assert aligned.omega == 0.0
    assert spun.omega == pytest.approx(aligned.omega, abs=1e-9)


def test_heading_error_across_pi_turns_the_short_way() -> None:
    # phi = atan2(-0.01, -1) ~ -pi + 0.01; theta = pi - 0.01: the error is 0.02, not 2 pi - 0.02
    cmd = PaperLaw(RADIAL).step(0.0, 1.0, 0.01, math.pi - 0.01, {})
    err = (math.pi - 0.01) - math.atan2(-0.01, -1.0) - 2.0 * math.pi
    assert abs(err) < 0.05
    assert cmd.omega == pytest.approx(-4.0 * err, rel=1e-9)


# --- traps: bad input -----------------------------------------------------------------------------


NONFINITE = [math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("phi_dot", ["zero", "finite_difference", "analytic"])
@FEW
@given(
    w=worlds,
    rnd=st.randoms(use_true_random=False),
    bad=st.sampled_from(NONFINITE),
    which=st.sampled_from(["x", "y", "both"]),
)
def test_non_finite_neighbour_is_dropped_and_flagged(
    phi_dot: str, w: World, rnd: random.Random, bad: float, which: str
) -> None:
    p = random_inside(rnd, w.circles(), margin=0.01)
    assume(p is not None)
    assert p is not None
    x, y = p
    bad_pos = (bad if which != "y" else 1.0, bad if which != "x" else 1.0)
    with_bad: dict[int, tuple[float, float]] = {**w.neighbours, 99: bad_pos}
    params = w.params(phi_dot=phi_dot)
    ctrl_a, ctrl_b = PaperLaw(params), PaperLaw(params)
    for n in range(3):  # three updates: the phi_dot history must not pick up the NaN either
        t = 0.02 * n
        xa, ya = x + 0.001 * n, y - 0.0005 * n
        a = ctrl_a.step(t, xa, ya, 0.4, with_bad)
        b = ctrl_b.step(t, xa, ya, 0.4, w.neighbours)
        assert finite_command(a)
        assert a.status & Status.BAD_INPUT
        assert a.status & ~Status.BAD_INPUT == b.status
        for fa, fb in zip(a[:4], b[:4], strict=True):
            assert fa == pytest.approx(fb, rel=1e-12, abs=1e-15)


def test_non_finite_neighbour_becoming_finite_keeps_analytic_phi_dot_finite() -> None:
    params = _params(phi_dot="analytic")
    ctrl = PaperLaw(params)
    seq: list[Mapping[int, tuple[float, float]]] = [
        {2: (math.nan, math.nan)},
        {2: (-2.0, 1.0)},
        {2: (math.inf, 0.0)},
        {2: (-2.0, 1.1)},
    ]
    for n, nb in enumerate(seq):
        cmd = ctrl.step(0.01 * n, 1.0, -1.0, 0.2, nb)
        assert finite_command(cmd)
        assert bool(cmd.status & Status.BAD_INPUT) == (not math.isfinite(nb[2][0]))


# --- fuzz: every output finite --------------------------------------------------------------------


wide = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@st.composite
def neighbour_sets(draw: st.DrawFn, world: World) -> dict[int, tuple[float, float]]:
    out: dict[int, tuple[float, float]] = {}
    for j in draw(st.lists(st.integers(1, 6), max_size=4, unique=True)):
        kind = draw(st.sampled_from(["wide", "near", "goal", "bad"]))
        if kind == "wide":
            out[j] = (draw(wide), draw(wide))
        elif kind == "near":
            out[j] = (
                world.goal[0] + draw(st.floats(-2, 2)),
                world.goal[1] + draw(st.floats(-2, 2)),
            )
        elif kind == "goal":
            out[j] = world.goal
        else:
            out[j] = (draw(st.sampled_from([*NONFINITE, 0.0])), draw(st.sampled_from(NONFINITE)))
    return out


@st.composite
def positions(
    draw: st.DrawFn, world: World, nbrs: Mapping[int, tuple[float, float]]
) -> tuple[float, float]:
    """Anywhere, or on / just across / just inside a boundary, or at a centre, or the goal."""
    kind = draw(st.sampled_from(["wide", "boundary", "centre", "goal", "near-goal"]))
    if kind == "wide":
        return draw(wide), draw(wide)
    if kind == "goal":
        return world.goal
    if kind == "near-goal":
        return world.goal[0] + draw(st.floats(-1e-9, 1e-9)), world.goal[1]
    circles = world.circles() + [
        (px, py, world.r0 + 0.2, 1.0)
        for px, py in nbrs.values()
        if math.isfinite(px) and math.isfinite(py)
    ]
    px, py, d, _ = draw(st.sampled_from(circles))
    if kind == "centre":
        return px, py
    rad = d + draw(st.sampled_from([0.0, 1e-12, -1e-12, 1e-6, -1e-6, 0.01, -0.01]))
    return _polar(px, py, rad, draw(st.floats(-math.pi, math.pi)))


@settings(SETTINGS, max_examples=200)
@given(data=st.data(), w=worlds)
def test_fuzz_step_outputs_are_always_finite(data: st.DataObject, w: World) -> None:
    params = w.params(
        delta=data.draw(st.sampled_from([1.0, 1.5, 3.0, 10.0, 1000.0])),
        inverse=data.draw(st.booleans()),
        phi_dot=data.draw(st.sampled_from(["zero", "finite_difference", "analytic"])),
        k=data.draw(st.floats(0.01, 10.0)),
        lam=data.draw(st.floats(0.01, 50.0)),
    )
    ctrl = PaperLaw(params)
    t = 0.0
    for _ in range(data.draw(st.integers(1, 4))):
        nbrs = data.draw(neighbour_sets(w))
        x, y = data.draw(positions(w, nbrs))
        theta = data.draw(st.floats(-1e4, 1e4))
        t += data.draw(st.sampled_from([0.0, 0.01, 0.05, 1.0]))
        cmd = ctrl.step(t, x, y, theta, nbrs)
        assert finite_command(cmd), (cmd, status_names(cmd.status))
        assert 0.0 <= cmd.u <= params.k
        assert 0.0 <= cmd.V <= 1.0
        assert -math.pi <= cmd.phi <= math.pi or cmd.status & Status.HOLD_HEADING
        assert isinstance(cmd.status, int)
        assert cmd.status & ~sum(int(f) for f in Status) == 0


def test_control_is_a_memoryless_first_update() -> None:
    p = _params(phi_dot="finite_difference")
    ctrl = PaperLaw(p)
    ctrl.step(0.0, 1.0, 1.0, 0.0, {2: (-2.0, 0.0)})  # a history
    a = ctrl.step(0.01, 1.0, 1.2, 0.0, {2: (-2.0, 0.0)})
    b = control(p, 1.0, 1.2, 0.0, {2: (-2.0, 0.0)})
    assert b.omega == pytest.approx(-5.0 * wrap_angle(0.0 - b.phi))
    assert a.phi == pytest.approx(b.phi)
    ctrl.reset()
    c = ctrl.step(0.02, 1.0, 1.2, 0.0, {2: (-2.0, 0.0)})
    assert c == b


# --- phi_dot ------------------------------------------------------------------------------------


@SETTINGS
@given(w=worlds, rnd=st.randoms(use_true_random=False), theta=st.floats(-4.0, 4.0))
def test_phi_dot_zero(w: World, rnd: random.Random, theta: float) -> None:
    ctrl = PaperLaw(w.params(phi_dot="zero", lam=2.5))
    for n in range(3):
        p = random_inside(rnd, w.circles(), margin=0.01)
        assume(p is not None)
        assert p is not None
        cmd = ctrl.step(0.01 * n, p[0], p[1], theta, w.neighbours)
        assume(not cmd.status & Status.HOLD_HEADING)
        assert cmd.omega == pytest.approx(-2.5 * wrap_angle(theta - cmd.phi), rel=1e-12, abs=1e-12)


@SETTINGS
@given(
    w=worlds,
    rnd=st.randoms(use_true_random=False),
    theta=st.floats(-4.0, 4.0),
    dt=st.floats(1e-3, 0.5),
)
def test_phi_dot_finite_difference(w: World, rnd: random.Random, theta: float, dt: float) -> None:
    ctrl = PaperLaw(w.params(phi_dot="finite_difference", lam=2.0))
    p1 = random_inside(rnd, w.circles(), margin=0.01)
    assume(p1 is not None)
    assert p1 is not None
    p2 = (p1[0] + rnd.uniform(-0.05, 0.05), p1[1] + rnd.uniform(-0.05, 0.05))
    assume(all(boundary_gap(p2[0], p2[1], c) > 0.0 for c in w.circles()))
    first = ctrl.step(3.0, p1[0], p1[1], theta, w.neighbours)
    second = ctrl.step(3.0 + dt, p2[0], p2[1], theta, w.neighbours)
    assume(first.status == second.status == Status.OK)
    # first update: no history, phi_dot = 0
    assert first.omega == pytest.approx(-2.0 * wrap_angle(theta - first.phi), abs=1e-12)
    expected = -2.0 * wrap_angle(theta - second.phi) + wrap_angle(second.phi - first.phi) / dt
    assert second.omega == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_phi_dot_finite_difference_unwraps_across_pi() -> None:
    """phi goes from pi - a to -pi + a (radial world): the rate is 2a/dt, not (2a - 2 pi)/dt."""
    p = replace(RADIAL, phi_dot="finite_difference")
    ctrl = PaperLaw(p)
    dt = 0.01
    first = ctrl.step(0.0, 1.0, -0.05, 0.0, {})
    second = ctrl.step(dt, 1.0, 0.05, 0.0, {})
    phi1, phi2 = math.atan2(0.05, -1.0), math.atan2(-0.05, -1.0)
    assert first.phi == pytest.approx(phi1) and second.phi == pytest.approx(phi2)
    rate = 2.0 * math.atan2(0.05, 1.0) / dt
    assert second.omega == pytest.approx(-4.0 * wrap_angle(0.0 - phi2) + rate, rel=1e-9)


def test_phi_dot_finite_difference_restarts_after_hold_and_on_zero_dt() -> None:
    p = replace(RADIAL, phi_dot="finite_difference")
    ctrl = PaperLaw(p)
    ctrl.step(0.0, 1.0, 1.0, 0.0, {})
    ctrl.step(0.01, 0.0, 0.0, 0.0, {})  # at the goal: held
    cmd = ctrl.step(0.02, -1.0, 1.0, 0.0, {})
    assert cmd.omega == pytest.approx(-4.0 * wrap_angle(0.0 - cmd.phi))  # no stale history
    again = ctrl.step(0.02, -1.0, 2.0, 0.0, {})  # same t: dt = 0, no rate
    assert again.omega == pytest.approx(-4.0 * wrap_angle(0.0 - again.phi))


def _phi_along(
    w: World,
    x: float,
    y: float,
    vel: tuple[float, float],
    nbrs: Mapping[int, tuple[float, float]],
    nvel: Mapping[int, tuple[float, float]],
    s: float,
    delta: float,
    inverse: bool,
) -> float:
    """phi at time offset s, the agent and each neighbour moving at constant velocity."""
    moved = World(
        goal=w.goal,
        r0=w.r0,
        static=w.static,
        neighbours={j: (p[0] + s * nvel[j][0], p[1] + s * nvel[j][1]) for j, p in nbrs.items()},
        nradius=w.nradius,
    )
    _, dvx, dvy = lyapunov(
        x + s * vel[0], y + s * vel[1], w.goal[0], w.goal[1], moved.circles(), delta, inverse
    )
    return math.atan2(-dvy, -dvx)


@SETTINGS
@given(
    w=worlds,
    rnd=st.randoms(use_true_random=False),
    theta=st.floats(-math.pi, math.pi),
    delta=st.sampled_from(DELTAS),
    inverse=st.booleans(),
    h=st.sampled_from([0.01, 0.05]),
)
def test_phi_dot_analytic_matches_numerical_rate_of_phi(
    w: World, rnd: random.Random, theta: float, delta: float, inverse: bool, h: float
) -> None:
    """Two updates h apart, neighbours moving at known constant velocities: the analytic
    phi_dot equals a central difference of phi along (own velocity u (cos, sin) theta,
    neighbour velocities)."""
    p = random_inside(rnd, w.circles(), margin=0.15)
    assume(p is not None)
    assert p is not None
    x, y = p
    assume(math.hypot(x - w.goal[0], y - w.goal[1]) > 0.2)
    nvel = {j: (rnd.uniform(-1, 1), rnd.uniform(-1, 1)) for j in w.neighbours}
    before = {j: (q[0] - h * nvel[j][0], q[1] - h * nvel[j][1]) for j, q in w.neighbours.items()}
    params = w.params(phi_dot="analytic", delta=delta, inverse=inverse, k=0.8, lam=3.0)
    ctrl = PaperLaw(params)
    ctrl.step(10.0, x - 0.01, y + 0.01, theta, before)
    cmd = ctrl.step(10.0 + h, x, y, theta, w.neighbours)
    assume(cmd.status == Status.OK)
    phi_dot = cmd.omega + 3.0 * wrap_angle(theta - cmd.phi)
    u = 0.8 * math.tanh(math.hypot(x - w.goal[0], y - w.goal[1]))
    vel = (u * math.cos(theta), u * math.sin(theta))
    e = 1e-6
    ref = math.remainder(
        _phi_along(w, x, y, vel, w.neighbours, nvel, e, delta, inverse)
        - _phi_along(w, x, y, vel, w.neighbours, nvel, -e, delta, inverse),
        2.0 * math.pi,
    ) / (2.0 * e)
    assert phi_dot == pytest.approx(ref, rel=1e-3, abs=1e-4)


def test_phi_dot_analytic_first_update_takes_neighbours_as_still() -> None:
    """No history: a neighbour's velocity is zero; only the own motion turns phi."""
    rnd = random.Random(11)
    checked = 0
    while checked < 30:
        w = random_world(rnd, max_neighbours=3)
        p = random_inside(rnd, w.circles(), margin=0.15)
        if p is None or math.hypot(p[0] - w.goal[0], p[1] - w.goal[1]) < 0.2:
            continue
        theta = rnd.uniform(-3, 3)
        cmd = PaperLaw(w.params(phi_dot="analytic", lam=1.0)).step(
            0.0, p[0], p[1], theta, w.neighbours
        )
        if cmd.status != Status.OK:
            continue
        phi_dot = cmd.omega + wrap_angle(theta - cmd.phi)
        u = math.tanh(math.hypot(p[0] - w.goal[0], p[1] - w.goal[1]))
        vel = (u * math.cos(theta), u * math.sin(theta))
        still = {j: (0.0, 0.0) for j in w.neighbours}
        e = 1e-6
        ref = math.remainder(
            _phi_along(w, p[0], p[1], vel, w.neighbours, still, e, 1.5, False)
            - _phi_along(w, p[0], p[1], vel, w.neighbours, still, -e, 1.5, False),
            2.0 * math.pi,
        ) / (2.0 * e)
        assert phi_dot == pytest.approx(ref, rel=1e-3, abs=1e-4)
        checked += 1


def _grad_v_moving(
    w: World,
    x: float,
    y: float,
    vel: tuple[float, float],
    nvel: Mapping[int, tuple[float, float]],
    s: float,
    delta: float,
    inverse: bool,
) -> tuple[float, float]:
    """grad v (eq. 8) at time offset s, agent and neighbours moving at constant velocity."""
    circles = list(w.static) + [
        (q[0] + s * nvel[j][0], q[1] + s * nvel[j][1], w.r0 + w.nradius[j], 1.0)
        for j, q in w.neighbours.items()
    ]
    g = lbf_eval(x + s * vel[0], y + s * vel[1], w.goal[0], w.goal[1], circles, delta, inverse)
    return float(g.dvx), float(g.dvy)


def test_lbf_eval_on_duals_gives_the_time_derivative_of_the_gradient() -> None:
    """lbf_eval on Dual positions: the real parts are the float evaluation, the eps parts are
    d/dt grad v along the velocities (checked against a central difference)."""
    from agent.dual import Dual, dlog

    rnd = random.Random(3)
    checked = 0
    while checked < 40:
        w = random_world(rnd, max_neighbours=2)
        p = random_inside(rnd, w.circles(), margin=0.15)
        if p is None:
            continue
        x, y = p
        vx, vy = rnd.uniform(-1, 1), rnd.uniform(-1, 1)
        nv = {j: (rnd.uniform(-1, 1), rnd.uniform(-1, 1)) for j in w.neighbours}
        delta = rnd.choice(DELTAS)
        inverse = rnd.random() < 0.5
        dual_circles: list[Circle] = list(w.static) + [
            (Dual(q[0], nv[j][0]), Dual(q[1], nv[j][1]), w.r0 + w.nradius[j], 1.0)
            for j, q in w.neighbours.items()
        ]
        r = lbf_eval(
            Dual(x, vx), Dual(y, vy), w.goal[0], w.goal[1], dual_circles, delta, inverse, dlog
        )
        f = lbf_eval(x, y, w.goal[0], w.goal[1], w.circles(), delta, inverse)
        if not isinstance(r.dvx, Dual):
            continue
        assert r.v.re == pytest.approx(f.v, rel=1e-12)
        assert r.dvx.re == pytest.approx(f.dvx, rel=1e-12, abs=1e-14)

        e = 1e-6
        a = _grad_v_moving(w, x, y, (vx, vy), nv, e, delta, inverse)
        b = _grad_v_moving(w, x, y, (vx, vy), nv, -e, delta, inverse)
        ref = ((a[0] - b[0]) / (2 * e), (a[1] - b[1]) / (2 * e))
        assert _close((r.dvx.eps, r.dvy.eps), ref, rel=1e-5, abs_=1e-7)
        checked += 1


# --- agent.params: the paper's law built from the paper's scenario ---------------------------


def test_paper_params_from_the_paper_scenario() -> None:
    from agent.params import paper_params
    from fleet.core.config import load_scenario

    sc = load_scenario(PAPER_TOML)
    for a in sc.agents:
        p = paper_params(sc, a.id)
        assert p.goal == (a.goal[0], a.goal[1])
        assert (p.k, p.lam, p.radius) == (a.k, a.lam, a.radius)
        assert p.delta == sc.controller.delta
        assert p.inverse == (sc.controller.barrier == "inverse")
        assert p.phi_dot == sc.controller.phi_dot
        region = (sc.region.center[0], sc.region.center[1], sc.region.R0 - a.radius, -1.0)
        obstacles = [(ob.center[0], ob.center[1], a.radius + ob.radius, 1.0) for ob in sc.obstacles]
        assert list(p.static) == ([region] if a.proximity else []) + obstacles
        assert set(p.neighbour_radius) == set(sc.hears(a.id))
        # at its start, every agent gets a plain, defined command toward its goal
        others = {j: tuple(sc.agent(j).start) for j in sc.hears(a.id)}
        cmd = PaperLaw(paper_params(sc, a.id)).step(
            0.0, a.start[0], a.start[1], a.start_heading(), others
        )
        assert cmd.status == Status.OK
        assert finite_command(cmd) and cmd.u > 0.0 and 0.0 < cmd.V < 1.0
        # at its goal (others at their starts, away from it): V = 0, heading held
        at_goal = PaperLaw(paper_params(sc, a.id)).step(0.0, a.goal[0], a.goal[1], 0.0, others)
        assert abs(at_goal.V) <= 1e-15
        assert at_goal.u == 0.0 and at_goal.omega == 0.0
    leader = next(a for a in sc.agents if a.role == "leader")
    assert paper_params(sc, leader.id).neighbour_radius == {}


@pytest.mark.parametrize("scale", [1e-80, 1e153])
@pytest.mark.parametrize("barrier", ["log", "inverse"])
@pytest.mark.parametrize("phi_dot", ["finite_difference", "analytic"])
def test_absurd_coordinate_scales_give_a_defined_command(
    scale: float, barrier: str, phi_dot: str
) -> None:
    """Far outside any sane range the float math under/overflows; the command stays defined."""
    params = PaperParams(
        goal=(0.0, 0.0),
        k=1.0,
        lam=5.0,
        radius=0.2 * scale,
        delta=1.5,
        inverse=barrier == "inverse",
        phi_dot=phi_dot,
        hold_gradient=1e-300,
        static=((0.0, 0.0, 6.0 * scale, -1.0),),
        neighbour_radius={2: 0.2 * scale},
    )
    ctl = PaperLaw(params)
    for n in range(3):
        c = ctl.step(
            0.01 * n, 3.0 * scale, scale, 0.3, {2: (3.0 * scale + 0.4 * scale * (1 + 1e-12), scale)}
        )
        assert all(math.isfinite(v) for v in (c.u, c.omega, c.V, c.phi))
