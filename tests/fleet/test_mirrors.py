"""The paper's law's mirrors (fleet.fast.mirrors.MIRRORS) make the reference's commands.

One test walks the table: every mirror against the first entry, the scalar reference, on every
command (u, omega, V, phi, status) of generated cases and of the traps of the paper's notes
(a blocked goal, an overshoot past a boundary, no gradient, a large delta, an overflow, a
float error, a non-finite neighbour), with both barriers and every phi-dot method a mirror
implements: bit for bit where the mirror says so, else to 1e-9. Another checks that the table
holds every function and class of the modules that hold the law, so that a mirror cannot be
added without its entry.
"""

from __future__ import annotations

import inspect
import math
import struct
from typing import Any

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from agent.lbf import PaperParams, Status
from fleet.core.control import Command
from fleet.core.geometry import Circle
from fleet.fast.mirrors import MIRRORS, MODULES, NOT_MIRRORS, Case, Mirror, Update

TOL = 1e-9
BARRIERS = (False, True)
PHI_DOTS = ("zero", "finite_difference", "analytic")
REGION: Circle = (0.0, 0.0, 5.8, -1.0)
DT = 0.01


def params(
    static: tuple[Circle, ...] = (REGION,),
    radii: dict[int, float] | None = None,
    *,
    goal: tuple[float, float] = (0.0, 0.0),
    radius: float = 0.2,
    delta: float = 1.5,
    inverse: bool = False,
    phi_dot: str = "finite_difference",
    hold: float = 1e-12,
    k: float = 1.0,
    lam: float = 5.0,
) -> PaperParams:
    return PaperParams(
        goal=goal,
        k=k,
        lam=lam,
        radius=radius,
        delta=delta,
        inverse=inverse,
        phi_dot=phi_dot,
        hold_gradient=hold,
        static=static,
        neighbour_radius=dict(radii or {}),
    )


def moving(
    x: float,
    y: float,
    theta: float,
    nbrs: dict[int, tuple[float, float]],
    steps: int = 3,
    scale: float = 1.0,
) -> tuple[Update, ...]:
    """``steps`` updates: the agent 1 cm a step along its heading, turning, the neighbours
    drifting (every coordinate times ``scale``)."""
    out = []
    for n in range(steps):
        th = theta + 0.05 * n
        px = (x + 0.01 * n * math.cos(theta)) * scale
        py = (y + 0.01 * n * math.sin(theta)) * scale
        heard = {
            j: ((nx + 0.005 * n) * scale, (ny - 0.003 * n) * scale) for j, (nx, ny) in nbrs.items()
        }
        out.append(Update(n * DT, px, py, th, heard))
    return tuple(out)


def scaled(c: Circle, scale: float) -> Circle:
    return (c[0] * scale, c[1] * scale, c[2] * scale, c[3])


#: (name, the status flag the reference must show at some update, the case's geometry as
#: (static circles, neighbour radii, updates) and extra params); each is run with both
#: barriers and every phi-dot method
GEOMETRIES: list[tuple[str, int, Any]] = [
    ("neighbour on the goal", Status.BLOCKED_GOAL,
     ((REGION,), {1: 0.2}, moving(0.5, 0.3, 2.0, {1: (0.05, 0.0)}), {})),
    ("obstacle over the goal", Status.BLOCKED_GOAL,
     ((REGION, (0.1, 0.0, 0.5, 1.0)), {}, moving(0.9, 0.2, 3.0, {}), {})),
    ("overshoot into a neighbour", Status.OVERSHOOT,
     ((REGION,), {1: 0.2, 2: 0.2}, moving(1.0, 1.0, 0.0, {1: (1.1, 1.0), 2: (3.0, 3.0)}), {})),
    ("overshoot out of the disc O", Status.OVERSHOOT,
     ((REGION,), {}, moving(6.0, 0.0, 0.0, {}), {})),
    ("overshoot into an obstacle", Status.OVERSHOOT,
     ((REGION, (2.0, 2.0, 0.5, 1.0)), {}, moving(2.1, 2.0, 1.0, {}), {})),
    ("on the goal: no gradient", Status.HOLD_HEADING,
     ((REGION, (2.0, 2.0, 0.5, 1.0)), {1: 0.2}, moving(0.0, 0.0, 0.5, {1: (3.0, 0.0)}, 1), {})),
    ("no constraint at all", Status.HOLD_HEADING,
     ((), {}, moving(0.0, 0.0, 0.5, {}, 2), {})),
    ("a non-finite neighbour", Status.BAD_INPUT,
     ((REGION,), {1: 0.2, 2: 0.2}, moving(1.0, 0.0, 0.0, {1: (math.nan, 1.0), 2: (2.0, 0.5)}),
      {})),
    ("large delta", Status.OK,
     ((REGION, (1.5, 1.0, 0.4, 1.0)), {1: 0.2, 2: 0.2, 3: 0.2},
      moving(1.0, 0.0, 0.3, {1: (1.6, 0.1), 2: (0.5, -0.8), 3: (-1.0, 1.0)}), {"delta": 1000.0})),
    ("absurdly small coordinates", Status.SATURATED,
     ((scaled(REGION, 1e-160), (2e-160, 2e-160, 5e-161, 1.0)), {1: 2e-161},
      moving(1.0, 0.5, 0.3, {1: (1.6, 0.1)}, scale=1e-160), {"radius": 2e-161})),
    ("absurdly large coordinates", Status.OK,
     ((scaled(REGION, 1e153),), {1: 2e152},
      moving(1.0, 0.5, 0.3, {1: (1.6, 0.1)}, scale=1e153), {"radius": 2e152})),
]  # fmt: skip

TRAPS: list[tuple[str, int, Case]] = [
    (
        f"{name}, {'inverse' if inverse else 'log'}, {phi_dot}",
        flag,
        Case(params(static, radii, inverse=inverse, phi_dot=phi_dot, **extra), updates),
    )
    for name, flag, (static, radii, updates, extra) in GEOMETRIES
    for inverse in BARRIERS
    for phi_dot in PHI_DOTS
]


@st.composite
def cases(draw: st.DrawFn) -> Case:
    """One agent inside (or outside) a disc O, among obstacles and neighbours placed near it
    or near its goal, so that the traps come up often: a goal covered, a constraint violated,
    the agent on its goal; neighbours that come and go; any delta, barrier and phi-dot."""
    coord = st.floats(-3.0, 3.0)
    near = st.floats(-0.8, 0.8)
    gx, gy = draw(coord), draw(coord)
    r0 = draw(st.floats(0.1, 0.3))
    static: list[Circle] = []
    if draw(st.booleans()):
        static.append((gx + draw(near), gy + draw(near), draw(st.floats(1.0, 6.0)) - r0, -1.0))
    for _ in range(draw(st.integers(0, 3))):
        ox, oy = (gx, gy) if draw(st.booleans()) else (draw(coord), draw(coord))
        static.append((ox + draw(near), oy + draw(near), r0 + draw(st.floats(0.05, 0.6)), 1.0))
    radii = {j: draw(st.floats(0.1, 0.3)) for j in range(1, draw(st.integers(0, 4)) + 1)}
    at_goal = draw(st.integers(0, 5)) == 0
    x, y = (gx, gy) if at_goal else (gx + draw(coord), gy + draw(coord))
    theta = draw(st.floats(-math.pi, math.pi))
    anchors = {j: draw(st.sampled_from(["agent", "goal", "anywhere"])) for j in radii}
    start = {}
    for j, anchor in anchors.items():
        ax, ay = {"agent": (x, y), "goal": (gx, gy)}.get(anchor, (draw(coord), draw(coord)))
        start[j] = (ax + draw(near), ay + draw(near))
    if radii and draw(st.integers(0, 9)) == 0:
        start[next(iter(radii))] = (math.nan, 0.0)
    updates = []
    for n in range(draw(st.integers(1, 4))):
        heard = {
            j: (p[0] + 0.004 * n, p[1] - 0.002 * n)
            for j, p in start.items()
            if n == 0 or draw(st.integers(0, 4)) > 0  # now and then a neighbour not heard
        }
        step = 0.0 if at_goal else 0.01 * n
        updates.append(
            Update(n * DT, x + step * math.cos(theta), y + step * math.sin(theta), theta, heard)
        )
    law = params(
        tuple(static),
        radii,
        goal=(gx, gy),
        radius=r0,
        delta=draw(st.sampled_from([1.0, 1.5, 3.0, 10.0, 1000.0])),
        inverse=draw(st.booleans()),
        phi_dot=draw(st.sampled_from(PHI_DOTS)),
        hold=draw(st.sampled_from([1e-12, 1e-3, 0.3])),
        k=draw(st.floats(0.1, 2.0)),
        lam=draw(st.floats(0.5, 10.0)),
    )
    return Case(law, tuple(updates))


def bits(v: float) -> bytes:
    return struct.pack("<d", v)


def agrees(want: Command, got: Command, exact: bool) -> bool:
    if want.status != got.status:
        return False
    pairs = zip(want[:4], got[:4], strict=True)
    if exact:
        return all(bits(a) == bits(b) for a, b in pairs)
    return all(abs(a - b) <= TOL for a, b in pairs)


def check_mirrors(case: Case) -> None:
    reference, *mirrors = MIRRORS
    want = reference.run(case)
    assert len(want) == len(case.updates)
    assert all(all(math.isfinite(v) for v in c[:4]) for c in want), want
    for mirror in mirrors:
        if case.params.phi_dot not in mirror.phi_dot:
            continue
        got = mirror.run(case)
        assert len(got) == len(want), mirror.name
        for n, (a, b) in enumerate(zip(want, got, strict=True)):
            assert agrees(a, b, mirror.exact), (mirror.name, n, a, b)


def _with_traps(test: Any) -> Any:
    for _, _, case in reversed(TRAPS):
        test = example(case=case)(test)
    return test


@_with_traps
@settings(
    max_examples=300,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(case=cases())
def test_every_mirror_makes_the_reference_commands(case: Case) -> None:
    check_mirrors(case)


@pytest.mark.parametrize(("name", "flag", "case"), TRAPS, ids=[t[0] for t in TRAPS])
def test_the_traps_are_traps(name: str, flag: int, case: Case) -> None:
    """The trap examples above show what they are named for, in the reference's statuses."""
    statuses = [c.status for c in MIRRORS[0].run(case)]
    if flag:
        assert any(st & flag for st in statuses), (name, statuses)
    else:
        assert not any(st & (Status.SATURATED | Status.OVERSHOOT) for st in statuses), statuses


def test_the_table_holds_every_function_of_the_law_modules() -> None:
    """A function or class of agent/lbf.py, fleet/fast/kernel.py or fleet/fast/vector.py is
    part of a mirror in MIRRORS or listed in NOT_MIRRORS; and every name the table lists is
    one of theirs."""
    listed = [p for m in MIRRORS for p in m.parts] + list(NOT_MIRRORS)
    found: list[Any] = []
    for mod in MODULES:
        for name, obj in vars(mod).items():
            fn = getattr(obj, "py_func", obj)
            if not (inspect.isfunction(fn) or inspect.isclass(fn)):
                continue
            if getattr(fn, "__module__", None) != mod.__name__:
                continue  # imported, not its own
            found.append(obj)
            assert any(obj is p for p in listed), (
                f"{mod.__name__}.{name}: add it to a mirror's parts in fleet.fast.mirrors.MIRRORS "
                "(or to NOT_MIRRORS if it does not compute the law)"
            )
    for p in listed:
        assert any(p is o for o in found), f"{p!r} is listed but is none of the modules' own"
    names = [m.name for m in MIRRORS]
    assert len(set(names)) == len(names) and all(isinstance(m, Mirror) for m in MIRRORS)
    assert all(m.phi_dot <= set(PHI_DOTS) and m.phi_dot for m in MIRRORS)
