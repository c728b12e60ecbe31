"""Eq. (1), the unicycle, stepped exactly for a constant command (world.kinematics), and the
world model that applies it (world.model.WorldModel.advance)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from world import kinematics
from world.kinematics import step_all, step_many, step_pose

SETTINGS = settings(max_examples=100, derandomize=True, deadline=None, database=None)
PAPER_TOML = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"
TWO_PI = 2.0 * math.pi


def wrapped_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, TWO_PI))


def rk4_reference(
    x: np.ndarray,
    y: np.ndarray,
    th: np.ndarray,
    u: np.ndarray,
    om: np.ndarray,
    dt: float,
    n: int = 10_000,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (1) integrated by classical RK4 with n substeps (theta not wrapped). The
    displacement is accumulated from zero and added at the end, so that rounding in the
    10,000 additions stays at the scale of u*dt, not of |x|."""
    h = dt / n
    x0, y0 = x, y
    x, y, th = np.zeros_like(x0, dtype=float), np.zeros_like(y0, dtype=float), th.astype(float)

    def f(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return u * np.cos(t), u * np.sin(t)

    for _ in range(n):
        k1x, k1y = f(th)
        k2x, k2y = f(th + 0.5 * h * om)
        k4x, k4y = f(th + h * om)
        # theta' = omega is constant, so k2 = k3
        x += h / 6.0 * (k1x + 4.0 * k2x + k4x)
        y += h / 6.0 * (k1y + 4.0 * k2y + k4y)
        th = th + h * om
    return x0 + x, y0 + y, th


def _omega_cases(rng: np.random.Generator, dt: float, n: int) -> np.ndarray:
    """omega with omega*dt spanning 0, tiny, either side of the series switch, and large."""
    a = np.concatenate(
        [
            [
                0.0,
                -0.0,
                1e-15,
                -1e-12,
                1e-9,
                3e-7,
                -5e-5,
                9.99e-5,
                -9.99e-5,
                1.0001e-4,
                -1.0001e-4,
                1e-3,
                0.1,
                -1.0,
                math.pi,
                -math.pi,
                TWO_PI,
                10.0,
                -37.0,
                100.0,
            ],
            rng.uniform(-3.0, 3.0, n),
            rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-14.0, 2.0, n),
        ]
    )
    return a / dt


@pytest.mark.parametrize("dt", [0.01, 0.05, 1.0])
def test_step_pose_is_the_exact_solution_of_eq_1(dt: float) -> None:
    rng = np.random.default_rng(int(dt * 1000))
    om = _omega_cases(rng, dt, 40)
    m = om.size
    x = rng.uniform(-20.0, 20.0, m)
    y = rng.uniform(-20.0, 20.0, m)
    th = rng.uniform(-10.0, 10.0, m)
    u = rng.uniform(-2.0, 2.0, m)
    u[:3] = (0.0, 1.0, 1.0)
    xr, yr, thr = rk4_reference(x, y, th, u, om, dt)
    for i in range(m):
        px, py, pth = step_pose(
            float(x[i]), float(y[i]), float(th[i]), float(u[i]), float(om[i]), dt
        )
        scale = 1e-11 * (1.0 + abs(u[i]) * dt)
        assert abs(px - xr[i]) <= scale, (i, om[i] * dt)
        assert abs(py - yr[i]) <= scale, (i, om[i] * dt)
        assert -math.pi < pth <= math.pi
        assert wrapped_diff(pth, float(thr[i])) <= 1e-9


@SETTINGS
@given(
    x=st.floats(-100, 100),
    y=st.floats(-100, 100),
    th=st.floats(-50, 50),
    u=st.floats(-3, 3),
    dt=st.floats(1e-4, 1.0),
)
def test_straight_line_when_omega_is_zero(
    x: float, y: float, th: float, u: float, dt: float
) -> None:
    px, py, pth = step_pose(x, y, th, u, 0.0, dt)
    assert px == pytest.approx(x + u * dt * math.cos(th), abs=1e-13)
    assert py == pytest.approx(y + u * dt * math.sin(th), abs=1e-13)
    assert wrapped_diff(pth, th) <= 1e-12


@SETTINGS
@given(
    x=st.floats(-100, 100),
    y=st.floats(-100, 100),
    th=st.floats(-50, 50),
    u=st.floats(-3, 3),
    om=st.floats(-200, 200),
    dt=st.floats(1e-4, 1.0),
)
def test_arc_geometry(x: float, y: float, th: float, u: float, om: float, dt: float) -> None:
    """For omega != 0 the path is an arc of radius |u/omega| about the centre of curvature,
    swept by the angle omega*dt."""
    px, py, pth = step_pose(x, y, th, u, om, dt)
    assert -math.pi < pth <= math.pi
    assert wrapped_diff(pth, th + om * dt) <= 1e-10
    if abs(om * dt) > 1e-3 and abs(u) > 1e-3:
        rad = u / om
        cx, cy = x - rad * math.sin(th), y + rad * math.cos(th)
        dist = math.hypot(px - cx, py - cy)
        assert dist == pytest.approx(abs(rad), rel=1e-9, abs=1e-10)
    # the chord never exceeds the arc length
    assert math.hypot(px - x, py - y) <= abs(u) * dt * (1.0 + 1e-12) + 1e-14


@SETTINGS
@given(
    x=st.floats(-10, 10),
    y=st.floats(-10, 10),
    th=st.floats(-4, 4),
    u=st.floats(-3, 3),
    om=st.floats(-50, 50),
    t1=st.floats(1e-4, 0.5),
    t2=st.floats(1e-4, 0.5),
)
def test_steps_compose(
    x: float, y: float, th: float, u: float, om: float, t1: float, t2: float
) -> None:
    """The exact flow of a constant command is a semigroup: t1 then t2 is t1 + t2."""
    a = step_pose(*step_pose(x, y, th, u, om, t1), u, om, t2)
    b = step_pose(x, y, th, u, om, t1 + t2)
    assert a[0] == pytest.approx(b[0], abs=1e-12)
    assert a[1] == pytest.approx(b[1], abs=1e-12)
    assert wrapped_diff(a[2], b[2]) <= 1e-12


def test_series_branch_is_continuous_with_the_closed_form() -> None:
    """Either side of the small-angle switch the step changes smoothly (no jump)."""
    dt = 1.0
    for th in (0.3, -2.0, 3.1):
        for switch in (1e-4, -1e-4):
            below = step_pose(1.0, 2.0, th, 1.5, math.nextafter(switch, 0.0), dt)
            above = step_pose(1.0, 2.0, th, 1.5, switch, dt)
            above2 = step_pose(1.0, 2.0, th, 1.5, switch * (1 + 1e-12), dt)
            assert below[0] == pytest.approx(above[0], abs=1e-14)
            assert below[1] == pytest.approx(above[1], abs=1e-14)
            assert above[0] == pytest.approx(above2[0], abs=1e-14)


@SETTINGS
@given(th=st.floats(-1e4, 1e4), om=st.floats(-1e3, 1e3), dt=st.floats(1e-4, 1.0))
def test_theta_is_wrapped(th: float, om: float, dt: float) -> None:
    _, _, pth = step_pose(0.0, 0.0, th, 1.0, om, dt)
    assert -math.pi < pth <= math.pi
    assert wrapped_diff(pth, th + om * dt) <= 1e-9


def test_theta_wrap_edges() -> None:
    # landing exactly on +-pi gives +pi, never -pi
    for th in (math.pi, -math.pi, 3.0 * math.pi, -3.0 * math.pi):
        pth = step_pose(0.0, 0.0, th, 0.0, 0.0, 0.1)[2]
        assert -math.pi < pth <= math.pi
    assert step_pose(0.0, 0.0, -math.pi, 0.0, 0.0, 0.1)[2] == math.pi
    assert step_pose(0.0, 0.0, 0.0, 0.0, -math.pi, 1.0)[2] == math.pi
    assert step_pose(0.0, 0.0, 0.5, 0.0, 0.0, 1.0) == (0.0, 0.0, 0.5)  # u = 0, omega = 0


# --- step_many, step_all ---------------------------------------------------------------------


def _many_cases(seed: int, n: int, dt: float) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    om = _omega_cases(rng, dt, n)
    m = om.size
    th = rng.uniform(-20.0, 20.0, m)
    th[:6] = (math.pi, -math.pi, 0.0, 3 * math.pi, -TWO_PI, 1e-17)
    return (
        rng.uniform(-100.0, 100.0, m),
        rng.uniform(-100.0, 100.0, m),
        th,
        rng.uniform(-3.0, 3.0, m),
        om,
    )


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.7])
def test_step_many_agrees_with_step_pose(dt: float) -> None:
    x, y, th, u, om = _many_cases(7, 500, dt)
    xs, ys, ts = step_many(x, y, th, u, om, dt)
    assert xs.shape == ys.shape == ts.shape == x.shape
    for i in range(x.size):
        px, py, pth = step_pose(
            float(x[i]), float(y[i]), float(th[i]), float(u[i]), float(om[i]), dt
        )
        assert abs(xs[i] - px) <= 1e-12
        assert abs(ys[i] - py) <= 1e-12
        assert -math.pi < ts[i] <= math.pi
        assert wrapped_diff(float(ts[i]), pth) <= 1e-12


def _poses(n: int, seed: int) -> tuple[list[tuple[float, float, float]], list[tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    x, y, th, u, om = _many_cases(seed, n, 0.01)
    idx = rng.permutation(x.size)[:n]
    poses = [(float(x[i]), float(y[i]), float(th[i])) for i in idx]
    cmds = [(float(u[i]), float(om[i])) for i in idx]
    return poses, cmds


@pytest.mark.parametrize("n", [0, 1, 5, kinematics.VECTOR_THRESHOLD - 1])
def test_step_all_small_fleet_is_step_pose(n: int) -> None:
    poses, cmds = _poses(n, 11 + n)
    out = step_all(poses, cmds, 0.01)
    assert out == [
        step_pose(p[0], p[1], p[2], c[0], c[1], 0.01) for p, c in zip(poses, cmds, strict=True)
    ]
    assert all(type(v) is float for pose in out for v in pose)


@pytest.mark.parametrize("n", [kinematics.VECTOR_THRESHOLD, 200])
def test_step_all_large_fleet_is_step_many(n: int) -> None:
    poses, cmds = _poses(n, 13 + n)
    out = step_all(poses, cmds, 0.01)
    arr, cmd = np.array(poses), np.array(cmds)
    xs, ys, ts = step_many(arr[:, 0], arr[:, 1], arr[:, 2], cmd[:, 0], cmd[:, 1], 0.01)
    assert out == list(zip(xs.tolist(), ys.tolist(), ts.tolist(), strict=True))
    assert all(type(v) is float for pose in out for v in pose)
    for (px, py, pth), p, c in zip(out, poses, cmds, strict=True):
        ref = step_pose(p[0], p[1], p[2], c[0], c[1], 0.01)
        assert abs(px - ref[0]) <= 1e-12 and abs(py - ref[1]) <= 1e-12
        assert wrapped_diff(pth, ref[2]) <= 1e-12


@pytest.mark.parametrize(
    ("n_poses", "n_cmds"),
    [
        (3, 2),
        (3, 4),
        (kinematics.VECTOR_THRESHOLD, kinematics.VECTOR_THRESHOLD - 1),
        (kinematics.VECTOR_THRESHOLD, 1),
    ],
)
def test_step_all_rejects_a_command_count_mismatch(n_poses: int, n_cmds: int) -> None:
    """One command per agent, on both paths. (A single command for a large fleet must not be
    broadcast silently to every agent.)"""
    poses = [(0.1 * i, 0.0, 0.0) for i in range(n_poses)]
    cmds = [(1.0, 0.5)] * n_cmds
    with pytest.raises(ValueError):
        step_all(poses, cmds, 0.01)


# --- the world model ---------------------------------------------------------------------------


def test_world_model_advance_applies_step_all() -> None:
    from fleet.core.config import load_scenario
    from world.model import WorldModel

    sc = load_scenario(PAPER_TOML)
    wm = WorldModel(sc)
    assert wm.step == 0 and wm.t == 0.0
    assert wm.poses == [(a.start[0], a.start[1], a.start_heading()) for a in sc.agents]
    rng = np.random.default_rng(5)
    for k in range(1, 6):
        cmds = [(float(rng.uniform(0, 1)), float(rng.uniform(-3, 3))) for _ in sc.agents]
        before = list(wm.poses)
        wm.advance(cmds)
        assert wm.poses == step_all(before, cmds, sc.run.dt)
        assert wm.step == k
        assert wm.t == pytest.approx(k * sc.run.dt)
        assert wm.positions == [(p[0], p[1]) for p in wm.poses]
