"""law = "cbf_qp" (agent/cbf_qp.py): the nominal, the filter, its fallback, a whole run."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from hypothesis import given, settings
from hypothesis import strategies as st

from agent import cbf_qp
from agent.cbf_qp import (
    BAD_INPUT,
    CBF_ACTIVE,
    CBF_INFEASIBLE,
    GAIN,
    PROJECTION,
    SCALAR_ROWS,
    VELOCITY_WINDOW,
    CbfQpLaw,
)
from agent.law import LawSpec, Neighbour, law_class
from agent.lbf import PaperParams
from fleet.core.config import parse_scenario
from fleet.core.control import Command
from fleet.core.geometry import Circle
from fleet.core.wire import Summary
from fleet.record import viewer_sinks
from fleet.record.keeping import KeepingRecorder
from fleet.record.reader import read_record
from fleet.sim import choose_engine, run_sim

ROOT = Path(__file__).resolve().parents[2]
L = PROJECTION
R = 0.2  # every agent's radius here
TOL = 1e-6


def spec(
    goal: tuple[float, float] = (5.0, 0.0),
    k: float = 1.0,
    static: tuple[Circle, ...] = (),
    hears: tuple[int, ...] = (),
    heard_by: tuple[int, ...] | None = None,
) -> LawSpec:
    """Agent 1, radius R; it hears ``hears`` (radius R each), who hear it back by default."""
    params = PaperParams(
        goal=goal,
        k=k,
        lam=5.0,
        radius=R,
        delta=1.5,
        inverse=False,
        phi_dot="finite_difference",
        hold_gradient=1e-12,
        static=static,
        neighbour_radius=dict.fromkeys(hears, R),
    )
    back = hears if heard_by is None else heard_by
    return LawSpec(id=1, hears=hears, dt=0.01, params=params, heard_by=back)


def velocity(c: Command, theta: float) -> tuple[float, float]:
    """The point's velocity v a command makes: the inverse of u, omega = M(theta) v."""
    co, si = math.cos(theta), math.sin(theta)
    return c.u * co - L * c.omega * si, c.u * si + L * c.omega * co


def rows(
    s: LawSpec, x: float, y: float, theta: float, nbrs: list[Neighbour]
) -> list[tuple[float, float, float]]:
    """Every barrier row (ax, ay, b) of ax vx + ay vy <= b, recomputed from the docstring's
    definitions (a neighbour's velocity taken as 0: its first sight)."""
    px, py = x + L * math.cos(theta), y + L * math.sin(theta)
    circles: list[tuple[float, float, float, float, float]] = []
    for cx, cy, d, sg in s.params.static:
        big = d + L if sg > 0 else d - L
        circles.append((cx, cy, big, sg, 1.0))
    for n in nbrs:
        share = 0.5 if n.id in s.heard_by else 1.0
        circles.append((n.x, n.y, 2 * R + L, 1.0, share))
    out = []
    for cx, cy, big, sg, share in circles:
        dx, dy = px - cx, py - cy
        h = sg * (dx * dx + dy * dy - big * big)
        out.append((-2 * sg * dx, -2 * sg * dy, share * GAIN * h**3))
    return out


def test_cbf_qp_is_a_builtin_law() -> None:
    assert law_class("cbf_qp") is CbfQpLaw


def test_unconstrained_the_nominal_passes_unchanged_without_the_solver() -> None:
    far = (Neighbour(2, -20.0, 10.0, 0.0), Neighbour(3, 30.0, -30.0, 0.05))
    region: Circle = (0.0, 0.0, 100.0, -1.0)
    obstacle: Circle = (2.0, 5.0, 0.4, 1.0)
    law = CbfQpLaw(spec(static=(region, obstacle), hears=(2, 3)))
    # facing the goal, 5 m away: u = k tanh(5), omega = 0, phi = 0, V = the distance
    c = law.step(0.0, 0.0, 0.0, 0.0, far)
    assert c.status == 0  # no CBF_ACTIVE: the fast path, no solve
    assert c == Command(math.tanh(5.0), 0.0, 5.0, 0.0, 0)
    # facing away at 90 degrees: no forward speed, all of it turning the point
    c = law.step(0.0, 0.0, 0.0, math.pi / 2, far)
    assert c.status == 0
    assert abs(c.u) < 1e-15 and math.isclose(c.omega, -math.tanh(5.0) / L)
    # at the goal: a stop
    assert law.step(0.0, 5.0, 0.0, 1.0, far) == Command(0.0, 0.0, 0.0, 1.0, 0)


def test_nearly_head_on_the_command_is_filtered_and_meets_the_constraint() -> None:
    s = spec(hears=(2,))
    nbrs = [Neighbour(2, 0.7, 0.1, 0.0)]
    c = CbfQpLaw(s).step(0.0, 0.0, 0.0, 0.0, nbrs)
    assert c.status == CBF_ACTIVE
    vx, vy = velocity(c, 0.0)
    ((ax, ay, b),) = rows(s, 0.0, 0.0, 0.0, nbrs)
    nom = (math.tanh(5.0), 0.0)
    assert ax * nom[0] + ay * nom[1] > b  # the nominal broke it
    assert ax * vx + ay * vy <= b + TOL  # the solution meets it, and the speed bounds
    assert abs(vx) <= 1.0 and abs(vy) <= 1.0 and abs(c.u) <= 1.0
    # one row active: the optimum is the nominal's projection onto its half-plane
    excess = (ax * nom[0] + ay * nom[1] - b) / (ax * ax + ay * ay)
    want = (nom[0] - excess * ax, nom[1] - excess * ay)
    assert math.isclose(vx, want[0], abs_tol=TOL) and math.isclose(vy, want[1], abs_tol=TOL)
    assert vx < nom[0] and vy < 0.0  # slowed, and bent away (the neighbour is to the left)
    assert math.isclose(c.phi, math.atan2(vy, vx))


def test_a_neighbour_that_hears_back_takes_half_the_budget() -> None:
    nbrs = [Neighbour(2, 0.7, 0.1, 0.0)]
    half = CbfQpLaw(spec(hears=(2,))).step(0.0, 0.0, 0.0, 0.0, nbrs)
    whole = CbfQpLaw(spec(hears=(2,), heard_by=())).step(0.0, 0.0, 0.0, 0.0, nbrs)
    assert half.status == whole.status == CBF_ACTIVE
    # dh/dt >= -gain h^3 is shared by two who avoid each other: each may close half as fast;
    # a neighbour that does not hear back (and stands still, first seen) leaves it all to one
    assert half.u < whole.u


def test_a_deaf_neighbour_coming_closer_is_avoided_by_its_estimated_velocity() -> None:
    s = spec(goal=(0.0, 0.0), hears=(2,), heard_by=())
    law, still = CbfQpLaw(s), CbfQpLaw(s)
    # the agent stands on its goal; the neighbour is 0.65 m ahead, still or coming at 0.5 m/s
    here = Neighbour(2, 0.65, 0.0, 0.0)
    assert still.step(0.0, 0.0, 0.0, 0.0, [here]) == Command(0.0, 0.0, 0.0, 0.0, 0)
    assert still.step(VELOCITY_WINDOW, 0.0, 0.0, 0.0, [here]).status == 0
    law.step(0.0, 0.0, 0.0, 0.0, [Neighbour(2, 0.65 + 0.5 * VELOCITY_WINDOW, 0.0, 0.0)])
    c = law.step(VELOCITY_WINDOW, 0.0, 0.0, 0.0, [here])
    assert c.status == CBF_ACTIVE and c.u < 0.0  # it backs off
    # by dh/dt = 2 (p - c) . (v - w) >= -gain h^3, w = (-0.5, 0)
    vx, _ = velocity(c, 0.0)
    dx = L - 0.65
    h = dx * dx - (2 * R + L) ** 2
    assert 2 * dx * (vx + 0.5) >= -GAIN * h**3 - TOL


def test_conflicting_constraints_fall_back_to_a_stop() -> None:
    # overlapped by two neighbours from opposite sides: each row asks to move away from one
    s = spec(hears=(2, 3))
    nbrs = [Neighbour(2, L + 0.3, 0.0, 0.0), Neighbour(3, L - 0.3, 0.0, 0.0)]
    c = CbfQpLaw(s).step(0.0, 0.0, 0.0, 0.0, nbrs)
    assert c.status & CBF_INFEASIBLE and not c.status & CBF_ACTIVE
    assert (c.u, c.omega) == (0.0, 0.0)
    assert all(math.isfinite(v) for v in c[:4]) and c.V == 5.0 and c.phi == 0.0


def test_non_finite_input_is_ignored_or_a_stop_never_a_nan() -> None:
    law = CbfQpLaw(spec(hears=(2, 3)))
    c = law.step(0.0, 0.0, 0.0, 0.0, [Neighbour(2, math.nan, 0.0, 0.0), Neighbour(3, 9, 9, 0)])
    assert c.status == BAD_INPUT and math.isclose(c.u, math.tanh(5.0))
    c = law.step(0.0, math.inf, 0.0, 0.0, [])
    assert c.status == BAD_INPUT | CBF_INFEASIBLE and tuple(c[:4]) == (0.0, 0.0, 0.0, 0.0)


def test_the_same_inputs_make_the_same_floats() -> None:
    s = spec(static=((0.0, 0.0, 6.0, -1.0), (1.0, 0.3, 0.4, 1.0)), hears=(2, 3), heard_by=(3,))

    def run() -> list[Command]:
        law = CbfQpLaw(s)
        out = []
        for n in range(30):
            t = 0.01 * n
            nbrs = [Neighbour(2, 1.0 - 0.4 * t, -0.3, 0.0), Neighbour(3, 0.5, 0.5 - t, 0.01)]
            out.append(law.step(t, 0.02 * n, 0.0, 0.1, nbrs))
        return out

    first = run()
    assert any(c.status & CBF_ACTIVE for c in first)
    assert run() == first


def test_the_paper_scenario_reaches_every_goal_without_a_violation(tmp_path: Path) -> None:
    doc = tomllib.loads((ROOT / "configs" / "paper.toml").read_text(encoding="utf-8"))
    doc["controller"]["law"] = "cbf_qp"
    sc = parse_scenario(doc)
    assert choose_engine(sc) == "scalar"
    out = tmp_path / "cbf_qp.mcap"
    with KeepingRecorder(out, sc, mode="sim", sinks=viewer_sinks(sc)) as rec:
        res = run_sim(sc, rec)
        rec.finish(Summary(steps=rec.steps, reason=res.reason))
    assert res.reason == "all_reached" and res.ok, res.final_errors
    assert res.monitor.counts["violation"] == 0
    assert res.monitor.counts["controller_error"] == 0
    assert all(e <= sc.run.goal_tolerance for e in res.final_errors)
    data = read_record(out)
    statuses = {int(cmd[4]) for s in data.steps for cmd in s.cmd}
    assert CBF_ACTIVE in statuses and not any(st & CBF_INFEASIBLE for st in statuses)
    # the monitor's closest approach between agents stayed clear of touching
    lows = data.steps.min_c_agents  # each agent's least c_ij over the others, each step
    assert lows.size and not (lows < 0.0).any(), lows.min()


coord = st.floats(-5.0, 5.0, allow_nan=False)
nbr = st.tuples(coord, coord, st.floats(0.0, 0.5))


@settings(max_examples=200, derandomize=True, deadline=None, database=None)
@given(
    x=coord,
    y=coord,
    theta=st.floats(-10.0, 10.0),
    k=st.floats(0.05, 3.0),
    goal=st.tuples(coord, coord),
    others=st.lists(nbr, max_size=6),
    deaf=st.lists(st.booleans(), min_size=6, max_size=6),
    obstacle=st.tuples(coord, coord, st.floats(0.25, 2.0)),
    region=st.booleans(),
)
def test_any_state_gives_a_finite_command_that_meets_the_constraints(
    x: float,
    y: float,
    theta: float,
    k: float,
    goal: tuple[float, float],
    others: list[tuple[float, float, float]],
    deaf: list[bool],
    obstacle: tuple[float, float, float],
    region: bool,
) -> None:
    ids = tuple(range(2, 2 + len(others)))
    static: list[Circle] = [(*obstacle, 1.0)]
    if region:
        static.append((0.0, 0.0, 6.0, -1.0))
    back = tuple(j for j, d in zip(ids, deaf, strict=False) if not d)
    s = spec(goal=goal, k=k, static=tuple(static), hears=ids, heard_by=back)
    nbrs = [Neighbour(j, ox, oy, age) for j, (ox, oy, age) in zip(ids, others, strict=True)]
    c = CbfQpLaw(s).step(0.0, x, y, theta, nbrs)
    assert all(math.isfinite(v) for v in c[:4]), c
    assert abs(c.u) <= k
    if c.status & CBF_INFEASIBLE:
        assert (c.u, c.omega) == (0.0, 0.0)
        return
    vx, vy = velocity(c, theta)
    assert abs(vx) <= k + TOL and abs(vy) <= k + TOL
    for ax, ay, b in rows(s, x, y, theta, nbrs):
        # the solver's tolerance is relative to the problem's scale
        assert ax * vx + ay * vy <= b + TOL * (1.0 + abs(b) + abs(ax) + abs(ay)), (ax, ay, b)


@settings(max_examples=100, derandomize=True, deadline=None, database=None)
@given(
    x=coord,
    y=coord,
    theta=st.floats(-4.0, 4.0),
    others=st.lists(nbr, max_size=8),
    deaf=st.lists(st.booleans(), min_size=8, max_size=8),
)
def test_the_scalar_and_the_numpy_check_make_the_same_commands(
    x: float,
    y: float,
    theta: float,
    others: list[tuple[float, float, float]],
    deaf: list[bool],
) -> None:
    ids = tuple(range(2, 2 + len(others)))
    back = tuple(j for j, d in zip(ids, deaf, strict=False) if not d)
    s = spec(static=((0.0, 0.0, 5.8, -1.0), (1.0, -1.0, 0.4, 1.0)), hears=ids, heard_by=back)
    nbrs = [Neighbour(j, ox, oy, age) for j, (ox, oy, age) in zip(ids, others, strict=True)]
    moved = [Neighbour(n.id, n.x - 0.03, n.y + 0.01, n.age) for n in nbrs]
    out = []
    for rows_scalar in (0, 1000):  # every check by numpy, then every one scalar
        cbf_qp.SCALAR_ROWS = rows_scalar
        try:
            law = CbfQpLaw(s)
            out.append([law.step(0.0, x, y, theta, nbrs), law.step(0.2, x, y, theta, moved)])
        finally:
            cbf_qp.SCALAR_ROWS = SCALAR_ROWS
    assert out[0] == out[1]


def _clarabel(
    ax: list[float], ay: list[float], b: list[float], nx: float, ny: float
) -> tuple[float, float] | None:
    """The same QP by Clarabel, the interior-point solver this law used before: the
    reference."""
    import clarabel
    import numpy as np
    import scipy.sparse as sparse

    m = len(b)
    p = sparse.csc_matrix(np.diag([2.0, 2.0]))
    a = sparse.csc_matrix(np.column_stack((ax, ay)))
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    res = clarabel.DefaultSolver(
        p, np.array([-2.0 * nx, -2.0 * ny]), a, np.array(b), [clarabel.NonnegativeConeT(m)],
        settings,
    ).solve()  # fmt: skip
    if res.status not in (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved):
        return None
    return float(res.x[0]), float(res.x[1])


#: a row's coefficient: 0, or of a size the law's rows have (a coefficient of 1e-28 is one
#: Clarabel's tolerance treats as 0 and the closed form does not)
coef = st.one_of(st.just(0.0), st.floats(-3.0, -1e-3), st.floats(1e-3, 3.0))
row = st.tuples(coef, coef, st.floats(-2.0, 4.0))


@settings(max_examples=300, derandomize=True, deadline=None, database=None)
@given(
    rows_=st.lists(row, min_size=1, max_size=10),
    nx=st.floats(-4.0, 4.0),
    ny=st.floats(-4.0, 4.0),
    # a heading whose speed rows are within 1e-9 rad of the box's makes near-parallel rows,
    # whose exact optimum Clarabel's tolerance does not see (they are tested with the law)
    theta=st.floats(-4.0, 4.0).filter(lambda t: abs(math.sin(4.0 * t)) > 1e-9 or t == 0.0),
)
def test_the_closed_form_qp_is_clarabels_optimum(
    rows_: list[tuple[float, float, float]], nx: float, ny: float, theta: float
) -> None:
    """project() against Clarabel on random problems with the law's box and speed rows: both
    feasible or both not (Clarabel's own tolerance is looser: where it finds a point that
    breaks a row by more than project's, project finds none); project's meets every row and is
    no farther from the nominal than Clarabel's, so it is the optimum (Clarabel's is up to
    1.2e-4 off on degenerate rows, within 1e-3 always)."""
    c, s = math.cos(theta), math.sin(theta)
    ax = [r[0] for r in rows_] + [1.0, 0.0, -1.0, 0.0, c, -c]
    ay = [r[1] for r in rows_] + [0.0, 1.0, 0.0, -1.0, s, -s]
    b = [r[2] for r in rows_] + [1.0] * 6
    got = cbf_qp.project(ax, ay, b, nx, ny)
    ref = _clarabel(ax, ay, b, nx, ny)

    def meets(v: tuple[float, float]) -> bool:
        return all(
            xa * v[0] + ya * v[1] <= bb + 1e-9 * (1.0 + abs(bb) + abs(xa * v[0]) + abs(ya * v[1]))
            for xa, ya, bb in zip(ax, ay, b, strict=True)
        )

    if ref is None:
        # Clarabel says infeasible: no point meets every row, so project finds none
        assert got is None
        return
    if got is None:
        # infeasible beyond project's tolerance: Clarabel's answer breaks a row by more
        assert not meets(ref), ref
        return
    assert meets(got)
    assert math.hypot(got[0] - nx, got[1] - ny) <= math.hypot(ref[0] - nx, ref[1] - ny) + 1e-7
    assert math.hypot(got[0] - ref[0], got[1] - ref[1]) <= 1e-3, (got, ref)
