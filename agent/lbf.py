"""The Lyapunov-like barrier function (LBF) controller, eqs. (2)-(11). Pure math, no I/O.

Every constraint an agent knows is a circle constraint written once:

    c = s * (|r - p|^2 - d^2),  grad c = 2 s (r - p)

with ``s = +1`` for collision avoidance (eq. 2: another agent, or a static obstacle with
``d = r_i + r_obstacle``, Remark 2) and ``s = -1`` for proximity (eq. 5: ``p`` the centre of
O, ``d = R0 - r_i``). Per constraint, with the goal ``r_d`` (eqs. 3, 6, 4, 7):

    b = -ln c  (or 1/c, footnote 1)
    rho = b(r) - b(r_d) - grad b(r_d) . (r - r_d),   grad rho = grad b(r) - grad b(r_d)
    V_k = rho^2,                                      grad V_k = 2 rho grad rho

combined (eqs. 8, 9) in a scaled form that cannot overflow for large delta:

    M = max V_k,  w_k = V_k / M,  S = sum w_k^delta
    v = M S^(1/delta),  grad v = S^(1/delta - 1) sum w_k^(delta - 1) grad V_k
    V = v / (1 + v),    grad V = grad v / (1 + v)^2

The control (eqs. 10, 11) is u = k tanh(|r - r_d|), omega = -lambda wrap(theta - phi) + phi_dot
with phi = atan2(-dV/dy, -dV/dx). The traps of the paper's notes each get a defined output and a
:class:`Status` flag instead of a NaN or an exception; see :func:`lbf_eval` and :func:`control`.

The gradient code is written once for any number type (floats, or :class:`agent.dual.Dual` for
the analytic phi-dot); on floats it is plain scalar math, which beats numpy on 2-vectors.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntFlag
from typing import Any, NamedTuple

from agent.dual import Dual, dlog

TWO_PI = 2.0 * math.pi
INF = math.inf


class Status(IntFlag):
    """What the controller did this step, beyond the plain law. Recorded every step."""

    OK = 0
    HOLD_HEADING = 1  # |grad v| below the threshold (the goal, or a saddle): heading held
    BLOCKED_GOAL = 2  # a constraint covers the goal: that term falls back to the plain barrier
    OVERSHOOT = 4  # a constraint is already violated (c <= 0): steer along grad c, out of it
    SATURATED = 8  # a term overflowed the float range: steer by the dominant terms alone
    BAD_INPUT = 16  # a non-finite neighbour position was ignored


def status_names(status: int) -> list[str]:
    """The flag names set in ``status`` (empty for OK)."""
    return [f.name for f in Status if f.value and status & f.value and f.name]


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    w = math.fmod(a + math.pi, TWO_PI)
    if w < 0.0:
        w += TWO_PI
    w -= math.pi
    if w == -math.pi:
        return math.pi
    return w


# A circle constraint: (px, py, d, s) with s = +1 (stay out: collision) or -1 (stay in: region).
Circle = tuple[Any, Any, float, float]


def circle_c(x: float, y: float, circle: Circle) -> float:
    """The constraint value c of eq. (2) (s = +1) or eq. (5) (s = -1)."""
    px, py, d, s = circle
    dx = x - px
    dy = y - py
    return float(s * (dx * dx + dy * dy - d * d))


class LbfValue(NamedTuple):
    """The combined function of eq. (8) at one position and its gradient there."""

    v: Any  # v_i of eq. (8); +inf when SATURATED or OVERSHOOT
    dvx: Any
    dvy: Any
    status: int
    escx: float  # when OVERSHOOT: the sum of unit grad c over the violated constraints
    escy: float


def lbf_eval(
    x: Any,
    y: Any,
    gx: float,
    gy: float,
    circles: Sequence[Circle],
    delta: float,
    inverse: bool = False,
    log: Callable[[Any], Any] = math.log,
) -> LbfValue:
    """Evaluate v_i (eq. 8) and its gradient w.r.t. the agent's own position ``(x, y)``.

    ``circles`` are the constraints the agent knows; ``(gx, gy)`` its goal. With no
    constraints, v is the (defined) value 0 everywhere.
    """
    status = 0
    escx = 0.0
    escy = 0.0
    terms: list[tuple[Any, Any, Any]] = []  # (V_k, dV_k/dx, dV_k/dy)
    ex = x - gx
    ey = y - gy
    for px, py, d, s in circles:
        dx = x - px
        dy = y - py
        dd = d * d
        c = s * (dx * dx + dy * dy - dd)
        gcx = 2.0 * s * dx
        gcy = 2.0 * s * dy
        if c <= 0.0:
            # overshoot: past the boundary, ln c is undefined; escape along grad c
            status |= Status.OVERSHOOT
            n = math.hypot(float(gcx), float(gcy))
            if n > 0.0:
                escx += float(gcx) / n
                escy += float(gcy) / n
            continue
        qx = gx - px
        qy = gy - py
        cg = s * (qx * qx + qy * qy - dd)
        if cg <= 0.0:
            # blocked goal: the recentring point is outside the set; use the bare barrier,
            # shifted to vanish where c >= 1, so the term only pushes away
            status |= Status.BLOCKED_GOAL
            if inverse:
                b = 1.0 / c
                if b <= 1.0:
                    continue
                rho = b - 1.0
                k = -1.0 / (c * c)
            else:
                if c >= 1.0:
                    continue
                rho = -log(c)
                k = -1.0 / c
            grx = k * gcx
            gry = k * gcy
        else:
            gcgx = 2.0 * s * qx
            gcgy = 2.0 * s * qy
            if inverse:
                rho = 1.0 / c - 1.0 / cg
                k = -1.0 / (c * c)
                kg = -1.0 / (cg * cg)
            else:
                rho = -log(c / cg)
                k = -1.0 / c
                kg = -1.0 / cg
            # rho = b - b_d - grad b_d . (r - r_d)
            rho = rho - (kg * gcgx * ex + kg * gcgy * ey)
            grx = k * gcx - kg * gcgx
            gry = k * gcy - kg * gcgy
        terms.append((rho * rho, 2.0 * rho * grx, 2.0 * rho * gry))

    if status & Status.OVERSHOOT:
        return LbfValue(INF, 0.0, 0.0, status, escx, escy)
    if not terms:
        return LbfValue(0.0, 0.0, 0.0, status, 0.0, 0.0)
    m = terms[0][0]
    for t in terms:
        if t[0] > m:
            m = t[0]
    mf = float(m)
    if mf == 0.0:
        return LbfValue(0.0, 0.0, 0.0, status, 0.0, 0.0)
    if not math.isfinite(mf) or not all(
        math.isfinite(float(t[1])) and math.isfinite(float(t[2])) for t in terms
    ):
        return _saturated(terms, status)
    ssum: Any = 0.0
    sx: Any = 0.0
    sy: Any = 0.0
    dm1 = delta - 1.0
    for vk, vx, vy in terms:
        w = vk / m
        wd1 = w**dm1
        ssum = ssum + wd1 * w
        sx = sx + wd1 * vx
        sy = sy + wd1 * vy
    scale = ssum ** (1.0 / delta - 1.0)
    v = m * ssum ** (1.0 / delta)
    return LbfValue(v, scale * sx, scale * sy, status, 0.0, 0.0)


def _saturated(terms: list[tuple[Any, Any, Any]], status: int) -> LbfValue:
    """An overflowed combination: the direction of the largest terms' gradients alone."""
    big = max(float(t[0]) for t in terms)
    gx = 0.0
    gy = 0.0
    for vk, vx, vy in terms:
        if float(vk) >= big:
            fx, fy = float(vx), float(vy)
            n = math.hypot(fx, fy) if math.isfinite(fx) and math.isfinite(fy) else INF
            if math.isfinite(n) and n > 0.0:
                gx += fx / n
                gy += fy / n
            elif not math.isfinite(n):
                # both components huge: keep their signs and ratio as well as we can
                gx += math.copysign(1.0, fx) if fx != 0.0 else 0.0
                gy += math.copysign(1.0, fy) if fy != 0.0 else 0.0
    return LbfValue(INF, gx, gy, status | Status.SATURATED, 0.0, 0.0)


def lyapunov(
    x: float,
    y: float,
    gx: float,
    gy: float,
    circles: Sequence[Circle],
    delta: float,
    inverse: bool = False,
) -> tuple[float, float, float]:
    """V_i of eq. (9) and its closed-form gradient ``(V, dV/dx, dV/dy)``."""
    r = lbf_eval(x, y, gx, gy, circles, delta, inverse)
    if not math.isfinite(r.v):
        return 1.0, 0.0, 0.0
    den = (1.0 + r.v) ** 2
    return r.v / (1.0 + r.v), r.dvx / den, r.dvy / den


class Command(NamedTuple):
    """One control update: eqs. (10)/(11) plus what the caller records."""

    u: float
    omega: float
    V: float
    phi: float
    status: int


@dataclass(frozen=True)
class ControllerParams:
    """Everything an agent's controller knows that does not change during a run."""

    goal: tuple[float, float]
    k: float
    lam: float
    radius: float
    delta: float
    inverse: bool
    phi_dot: str  # "finite_difference" | "analytic" | "zero"
    hold_gradient: float
    static: tuple[Circle, ...]  # the region (if encoded) and the obstacles
    neighbour_radius: Mapping[int, float] = field(default_factory=dict)


@dataclass
class AgentController:
    """The per-agent LBF controller with the little state phi-dot needs.

    The same object runs inside ``fleet sim`` and inside an agent process, so that both make
    the same floats from the same inputs.
    """

    params: ControllerParams
    _phi_prev: float | None = None
    _t_prev: float | None = None
    _nbr_prev: dict[int, tuple[float, float]] = field(default_factory=dict)

    def reset(self) -> None:
        self._phi_prev = None
        self._t_prev = None
        self._nbr_prev = {}

    def circles(self, neighbours: Mapping[int, tuple[float, float]]) -> tuple[list[Circle], int]:
        """The constraints for this update, and BAD_INPUT if a neighbour was dropped."""
        p = self.params
        out: list[Circle] = list(p.static)
        status = 0
        for j, (nx, ny) in neighbours.items():
            if not (math.isfinite(nx) and math.isfinite(ny)):
                status |= Status.BAD_INPUT
                continue
            out.append((nx, ny, p.radius + p.neighbour_radius.get(j, p.radius), 1.0))
        return out, status

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Mapping[int, tuple[float, float]]
    ) -> Command:
        """One update at sim time ``t`` from the own pose and the neighbours heard now."""
        p = self.params
        circles, bad = self.circles(neighbours)
        r = lbf_eval(x, y, p.goal[0], p.goal[1], circles, p.delta, p.inverse)
        status = r.status | bad
        dist = math.hypot(x - p.goal[0], y - p.goal[1])
        u = p.k * math.tanh(dist)
        dt_prev = (t - self._t_prev) if self._t_prev is not None else 0.0
        phi_dot = 0.0
        if status & Status.OVERSHOOT:
            if r.escx == 0.0 and r.escy == 0.0:
                phi = theta
                status |= Status.HOLD_HEADING
            else:
                phi = math.atan2(r.escy, r.escx)
        elif math.hypot(r.dvx, r.dvy) < p.hold_gradient:
            phi = theta
            status |= Status.HOLD_HEADING
        else:
            phi = math.atan2(-r.dvy, -r.dvx)
            if p.phi_dot == "finite_difference":
                if self._phi_prev is not None and dt_prev > 0.0:
                    phi_dot = wrap_angle(phi - self._phi_prev) / dt_prev
            elif p.phi_dot == "analytic" and not status & Status.SATURATED:
                phi_dot = self._analytic_phi_dot(t, x, y, theta, u, circles, neighbours, dt_prev)
        omega = -p.lam * wrap_angle(theta - phi) + phi_dot
        if status & (Status.HOLD_HEADING | Status.OVERSHOOT):
            self._phi_prev = None
        else:
            self._phi_prev = phi
        self._t_prev = t
        if p.phi_dot == "analytic":
            self._nbr_prev = {j: (nx, ny) for j, (nx, ny) in neighbours.items()}
        v = r.v
        big_v = 1.0 if not math.isfinite(v) else v / (1.0 + v)
        return Command(u, omega, big_v, phi, int(status))

    def _analytic_phi_dot(
        self,
        t: float,
        x: float,
        y: float,
        theta: float,
        u: float,
        circles: list[Circle],
        neighbours: Mapping[int, tuple[float, float]],
        dt_prev: float,
    ) -> float:
        """d phi / dt from the exact time derivative of grad v (Hessian times velocities).

        Own velocity: u along theta. Neighbour velocity: from successive positions, zero for
        a neighbour not heard at the previous update.
        """
        p = self.params
        dual_circles: list[Circle] = list(p.static)
        for j, (nx, ny) in neighbours.items():
            if not (math.isfinite(nx) and math.isfinite(ny)):
                continue
            vx = vy = 0.0
            prev = self._nbr_prev.get(j)
            if prev is not None and dt_prev > 0.0:
                vx = (nx - prev[0]) / dt_prev
                vy = (ny - prev[1]) / dt_prev
            rad = p.radius + p.neighbour_radius.get(j, p.radius)
            dual_circles.append((Dual(nx, vx), Dual(ny, vy), rad, 1.0))
        xd = Dual(x, u * math.cos(theta))
        yd = Dual(y, u * math.sin(theta))
        r = lbf_eval(xd, yd, p.goal[0], p.goal[1], dual_circles, p.delta, p.inverse, dlog)
        if not isinstance(r.dvx, Dual) or not isinstance(r.dvy, Dual):
            return 0.0
        gx, gy = -r.dvx.re, -r.dvy.re
        gdx, gdy = -r.dvx.eps, -r.dvy.eps
        n2 = gx * gx + gy * gy
        if n2 == 0.0 or not math.isfinite(n2):
            return 0.0
        rate = (gx * gdy - gy * gdx) / n2
        return rate if math.isfinite(rate) else 0.0


def control(
    params: ControllerParams,
    x: float,
    y: float,
    theta: float,
    neighbours: Mapping[int, tuple[float, float]],
) -> Command:
    """A single, memoryless update (phi-dot taken as zero on a first update)."""
    return AgentController(params).step(0.0, x, y, theta, neighbours)
