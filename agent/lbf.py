"""The paper's law (:class:`PaperLaw`): the Lyapunov-like barrier function (LBF) control of
eqs. (2)-(11). Pure math, no I/O.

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
:meth:`PaperLaw.step` takes a float-only shortcut to the same values (the same
operations in the same order, static constraints' goal side precomputed, plain-int flags);
:func:`lbf_eval_float` exposes it.

The law has mirrors (this module's float path, the fast engine's numba kernel and its numpy
steps) that must make the same commands: :data:`fleet.fast.mirrors.MIRRORS` lists them all,
and one test (tests/fleet/test_mirrors.py) holds each to the reference, :func:`lbf_eval`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntFlag
from typing import TYPE_CHECKING, Any, NamedTuple

from agent.dual import Dual, dlog
from fleet.core.control import Command
from fleet.core.geometry import Circle
from fleet.core.robots import STEERED

if TYPE_CHECKING:
    from agent.law import Neighbour

TWO_PI = 2.0 * math.pi
INF = math.inf


class Status(IntFlag):
    """What the law did this step, beyond its plain equations. Recorded every step."""

    OK = 0
    HOLD_HEADING = 1  # |grad v| below the threshold (the goal, or a saddle): heading held
    BLOCKED_GOAL = 2  # a constraint covers the goal: that term falls back to the plain barrier
    OVERSHOOT = 4  # a constraint is already violated (c <= 0): steer along grad c, out of it
    SATURATED = 8  # a term overflowed the float range: steer by the dominant terms alone
    BAD_INPUT = 16  # a non-finite neighbour position was ignored


# The same flags as plain ints: IntFlag arithmetic is slow on the per-step path.
_HOLD = 1
_BLOCKED = 2
_OVERSHOOT = 4
_SATURATED = 8
_BAD = 16


def _as_status(status: int) -> int:
    """The flags as a :class:`Status` when any is set (as ``|=`` on Status made them), else 0."""
    return Status(status) if status else 0


def status_names(status: int) -> list[str]:
    """The flag names set in ``status`` (empty for OK)."""
    return [f.name for f in Status if f.value and status & f.value and f.name]


class LbfValue(NamedTuple):
    """The combined function of eq. (8) at one position and its gradient there."""

    v: Any  # v_i of eq. (8); +inf when SATURATED or OVERSHOOT
    dvx: Any
    dvy: Any
    status: int
    escx: float  # when OVERSHOOT: the sum of unit grad c over the violated constraints
    escy: float


#: one term of eq. (8): (V_k, dV_k/dx, dV_k/dy), floats or duals
_Term = tuple[Any, Any, Any]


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
    terms: list[_Term] = []
    ex = x - gx
    ey = y - gy
    for circle in circles:
        flags, term, esc = _circle_term(x, y, gx, gy, ex, ey, circle, inverse, log)
        status |= flags
        if esc is not None:
            escx += esc[0]
            escy += esc[1]
        if term is not None:
            terms.append(term)
    if status & _OVERSHOOT:
        return LbfValue(INF, 0.0, 0.0, _as_status(status), escx, escy)
    return _combine(terms, status, delta)


def _circle_term(
    x: Any,
    y: Any,
    gx: float,
    gy: float,
    ex: Any,
    ey: Any,
    circle: Circle,
    inverse: bool,
    log: Callable[[Any], Any],
) -> tuple[int, _Term | None, tuple[float, float] | None]:
    """One constraint of :func:`lbf_eval`: its status flags, its term (None: none), and, when
    it is violated, its share of the escape direction (the unit grad c)."""
    px, py, d, s = circle
    dx = x - px
    dy = y - py
    dd = d * d
    c = s * (dx * dx + dy * dy - dd)
    gcx = 2.0 * s * dx
    gcy = 2.0 * s * dy
    if c <= 0.0:
        # overshoot: past the boundary, ln c is undefined; escape along grad c
        n = math.hypot(float(gcx), float(gcy))
        return _OVERSHOOT, None, ((float(gcx) / n, float(gcy) / n) if n > 0.0 else None)
    qx = gx - px
    qy = gy - py
    cg = s * (qx * qx + qy * qy - dd)
    if cg <= 0.0:
        return _BLOCKED, _blocked_term(c, gcx, gcy, inverse, log), None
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
    return 0, (rho * rho, 2.0 * rho * grx, 2.0 * rho * gry), None


def _blocked_term(c: Any, gcx: Any, gcy: Any, inverse: bool, log: Callable[[Any], Any]) -> Any:
    """A constraint that covers the goal (blocked goal: the recentring point is outside the
    set): the bare barrier, shifted to vanish where c >= 1, so the term only pushes away.
    Its term, or None where it vanishes (lbf_eval's, and the float path's)."""
    if inverse:
        b = 1.0 / c
        if b <= 1.0:
            return None
        rho = b - 1.0
        k = -1.0 / (c * c)
    else:
        if c >= 1.0:
            return None
        rho = -log(c)
        k = -1.0 / c
    r2 = 2.0 * rho
    return rho * rho, r2 * (k * gcx), r2 * (k * gcy)


def _combine(terms: list[_Term], status: int, delta: float) -> LbfValue:
    """v (eq. 8) and its gradient from the terms, in the scaled form of the module's
    docstring; an overflowed combination goes to :func:`_saturated`."""
    if not terms:
        return LbfValue(0.0, 0.0, 0.0, _as_status(status), 0.0, 0.0)
    m = terms[0][0]
    for t in terms:
        if t[0] > m:
            m = t[0]
    mf = float(m)
    if mf == 0.0:
        return LbfValue(0.0, 0.0, 0.0, _as_status(status), 0.0, 0.0)
    if not math.isfinite(mf) or not all(
        math.isfinite(float(t[1])) and math.isfinite(float(t[2])) for t in terms
    ):
        return _saturated(terms, status)
    ssum, sx, sy = _sums(terms, m, delta - 1.0)
    scale = ssum ** (1.0 / delta - 1.0)
    v = m * ssum ** (1.0 / delta)
    return LbfValue(v, scale * sx, scale * sy, _as_status(status), 0.0, 0.0)


def _sums(terms: Sequence[_Term], m: Any, dm1: float) -> tuple[Any, Any, Any]:
    """The scaled sums of eq. (8), w_k = V_k / M: sum w_k^delta and sum w_k^(delta - 1)
    grad V_k (``dm1 = delta - 1``)."""
    ssum: Any = 0.0
    sx: Any = 0.0
    sy: Any = 0.0
    for vk, vx, vy in terms:
        w = vk / m
        wd1 = w**dm1
        ssum = ssum + wd1 * w
        sx = sx + wd1 * vx
        sy = sy + wd1 * vy
    return ssum, sx, sy


def _saturated(terms: list[_Term], status: int) -> LbfValue:
    """An overflowed combination: the direction of the largest terms' gradients alone."""
    big = max(float(t[0]) for t in terms)
    gx = 0.0
    gy = 0.0
    for vk, vx, vy in terms:
        if float(vk) >= big:
            fx, fy = float(vx), float(vy)
            if math.isnan(fx) or math.isnan(fy):
                continue
            ix, iy = math.isinf(fx), math.isinf(fy)
            if ix or iy:
                # an overflowed component dominates a finite one: keep only the infinite ones
                gx += math.copysign(1.0, fx) if ix else 0.0
                gy += math.copysign(1.0, fy) if iy else 0.0
                continue
            n = math.hypot(fx, fy)
            if math.isinf(n):  # both finite but huge: scale down first (exact, a power of 2)
                fx, fy = math.ldexp(fx, -600), math.ldexp(fy, -600)
                n = math.hypot(fx, fy)
            if n > 0.0:
                gx += fx / n
                gy += fy / n
    return LbfValue(INF, gx, gy, Status(status | _SATURATED), 0.0, 0.0)


# --- the float fast path ------------------------------------------------------------------
#
# The same arithmetic as :func:`lbf_eval`, operation for operation (so the same floats), for
# the common cases only: every constraint satisfied (no OVERSHOOT), no static constraint over
# the goal, finite inputs and a finite combination (no SATURATED); a neighbour on the goal
# (BLOCKED_GOAL) is handled. Whatever else happens it returns None, and the caller uses
# :func:`lbf_eval`, whose answer is then the answer. The goal-side constants of a constraint
# that does not move (the region, the obstacles) are computed once per law object:
# ``(px, py, d*d, s, 2 s, cg, kg gcg_x, kg gcg_y, 1/cg)``. Tests hold the two to equality.

_Pre = tuple[float, float, float, float, float, float, float, float, float]


def _precompute(
    circles: Sequence[Circle], gx: float, gy: float, inverse: bool
) -> list[_Pre] | None:
    """Goal-side constants of float circles, or None when one of them blocks the goal."""
    out: list[_Pre] = []
    for px, py, d, s in circles:
        dd = d * d
        qx = gx - px
        qy = gy - py
        cg = s * (qx * qx + qy * qy - dd)
        if not cg > 0.0:
            return None
        gcgx = 2.0 * s * qx
        gcgy = 2.0 * s * qy
        if inverse and cg * cg == 0.0:
            # lbf_eval divides by this only for an unviolated constraint, and then raises;
            # computed ahead of time it must not: leave such circles to lbf_eval
            return None
        kg = -1.0 / (cg * cg) if inverse else -1.0 / cg
        out.append((px, py, dd, s, 2.0 * s, cg, kg * gcgx, kg * gcgy, 1.0 / cg))
    return out


def _fast_eval(
    x: float,
    y: float,
    gx: float,
    gy: float,
    pre: Sequence[_Pre],
    nbrs: Mapping[int, tuple[float, float]],
    ndd: Mapping[int, float],
    dd0: float,
    inverse: bool,
    dm1: float,
    e_scale: float,
    e_v: float,
) -> tuple[float, float, float, int] | None:
    """``(v, dv/dx, dv/dy, status)`` as :func:`lbf_eval` makes them, or None (use lbf_eval).

    ``pre``: precomputed static circles; ``nbrs``: neighbour positions, collision circles
    (s = +1) of ``d*d = ndd.get(id, dd0)``; ``dm1 = delta - 1``, ``e_scale = 1/delta - 1``,
    ``e_v = 1/delta``. The status is 0 or BLOCKED_GOAL (a neighbour on the goal).
    """
    log = math.log
    ex = x - gx
    ey = y - gy
    terms: list[tuple[float, float, float]] = []
    m = -1.0
    status = 0
    for px, py, dd, s, s2, cg, a, b, icg in pre:
        dx = x - px
        dy = y - py
        c = s * (dx * dx + dy * dy - dd)
        if not 0.0 < c < INF:
            return None
        if inverse:
            rho = 1.0 / c - icg
            k = -1.0 / (c * c)
        else:
            rho = -log(c / cg)
            k = -1.0 / c
        rho = rho - (a * ex + b * ey)
        r2 = 2.0 * rho
        vk = rho * rho
        if vk > m:
            m = vk
        terms.append((vk, r2 * (k * (s2 * dx) - a), r2 * (k * (s2 * dy) - b)))
    for j, (px, py) in nbrs.items():
        dd = ndd.get(j, dd0)
        dx = x - px
        dy = y - py
        c = dx * dx + dy * dy - dd
        # c <= 0: OVERSHOOT; c infinite or NaN: a non-finite neighbour (BAD_INPUT), or overflow
        if not 0.0 < c < INF:
            return None
        qx = gx - px
        qy = gy - py
        cg = qx * qx + qy * qy - dd
        if cg > 0.0:
            if inverse:
                rho = 1.0 / c - 1.0 / cg
                k = -1.0 / (c * c)
                kg = -1.0 / (cg * cg)
            else:
                rho = -log(c / cg)
                k = -1.0 / c
                kg = -1.0 / cg
            a = kg * (2.0 * qx)
            b = kg * (2.0 * qy)
            rho = rho - (a * ex + b * ey)
            r2 = 2.0 * rho
            vk = rho * rho
            if vk > m:
                m = vk
            terms.append((vk, r2 * (k * (2.0 * dx) - a), r2 * (k * (2.0 * dy) - b)))
        elif cg <= 0.0:
            status = _BLOCKED  # a neighbour on the goal: the bare barrier (as lbf_eval)
            term = _blocked_term(c, 2.0 * dx, 2.0 * dy, inverse, log)
            if term is not None:
                if term[0] > m:
                    m = term[0]
                terms.append(term)
        else:
            return None  # cg is NaN
    # m == 0 (at the goal), no terms (m < 0), m infinite: lbf_eval's special cases
    if not 0.0 < m < INF:
        return None
    ssum, sx, sy = _sums(terms, m, dm1)
    # a NaN term, or any non-finite gradient component, makes one of these non-finite
    z = ssum + sx + sy
    if z - z != 0.0:
        return None
    scale = ssum**e_scale
    return m * ssum**e_v, scale * sx, scale * sy, status


def lbf_eval_float(
    x: float,
    y: float,
    gx: float,
    gy: float,
    circles: Sequence[Circle],
    delta: float,
    inverse: bool = False,
) -> LbfValue:
    """:func:`lbf_eval` on plain floats: the same values, by a shorter road when it can.

    The trailing collision circles (s = +1) go the way a law's neighbours go, the rest
    the way its static constraints go (see :meth:`PaperLaw.step`)."""
    k = len(circles)
    while k > 0 and circles[k - 1][3] == 1.0:
        k -= 1
    pre = _precompute(circles[:k], gx, gy, inverse)
    if pre is not None:
        nbrs = {n: (c[0], c[1]) for n, c in enumerate(circles[k:])}
        ndd = {n: c[2] * c[2] for n, c in enumerate(circles[k:])}
        dm1, e_scale, e_v = delta - 1.0, 1.0 / delta - 1.0, 1.0 / delta
        r = _fast_eval(x, y, gx, gy, pre, nbrs, ndd, 0.0, inverse, dm1, e_scale, e_v)
        if r is not None:
            return LbfValue(r[0], r[1], r[2], _as_status(r[3]), 0.0, 0.0)
    return lbf_eval(x, y, gx, gy, circles, delta, inverse)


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


@dataclass(frozen=True)
class PaperParams:
    """The paper's law's parameters: everything it knows of its agent that does not change
    during a run. Every law gets them (:attr:`agent.law.LawSpec.params`)."""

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


#: phi-dot methods as small ints, for the per-step branch (and the fast engine's arrays)
PHI_DOT_MODES = {"zero": 0, "finite_difference": 1, "analytic": 2}

# What the float path needs from PaperParams, computed once per params object:
# (params, gx, gy, k, -lambda, hold_gradient, phi-dot mode, inverse, precomputed static
#  circles or None, {neighbour id: d*d}, default d*d, delta - 1, 1/delta - 1, 1/delta)
_Fast = tuple[
    "PaperParams",
    float,
    float,
    float,
    float,
    float,
    int,
    bool,
    "list[_Pre] | None",
    dict[int, float],
    float,
    float,
    float,
    float,
]


def _fast_params(p: PaperParams, float_path: bool = True) -> _Fast:
    gx, gy = p.goal
    pre = None
    if float_path and all(isinstance(v, float | int) for c in p.static for v in c):
        pre = _precompute(p.static, gx, gy, p.inverse)
    ndd: dict[int, float] = {}
    for j, rj in p.neighbour_radius.items():
        d = p.radius + rj
        ndd[j] = d * d
    d0 = p.radius + p.radius
    return (
        p,
        gx,
        gy,
        p.k,
        -p.lam,
        p.hold_gradient,
        PHI_DOT_MODES.get(p.phi_dot, -1),
        p.inverse,
        pre,
        ndd,
        d0 * d0,
        p.delta - 1.0,
        1.0 / p.delta - 1.0,
        1.0 / p.delta,
    )


_new_command = tuple.__new__  # Command(...) without NamedTuple.__new__'s keyword handling
# module-level names for the per-step path (one lookup instead of two)
_PI = math.pi
_NEG_PI = -math.pi
_atan2 = math.atan2
_fmod = math.fmod
_hypot = math.hypot
_isfinite = math.isfinite
_tanh = math.tanh


@dataclass
class PaperLaw:
    """The paper's law for one agent, with the little state phi-dot needs.

    The same object runs inside ``fleet sim`` and inside an agent process, so that both make
    the same floats from the same inputs. A law (:class:`agent.law.Law`), built from the
    spec's ``params`` (:func:`agent.law.load_law`).
    """

    #: the robots it drives (fleet/core/robots.py): every steered one, as a unicycle (a car it
    #: cannot park); not a point mass, which its (u, omega) does not command
    MODELS = STEERED

    params: PaperParams
    _phi_prev: float | None = None
    _t_prev: float | None = None
    _nbr_prev: dict[int, tuple[float, float]] = field(default_factory=dict)
    #: False: every update by :func:`lbf_eval`, never the float path (the reference the float
    #: path mirrors, as fleet.fast.mirrors runs it); the same floats either way
    float_path: bool = field(default=True, kw_only=True)
    # derived from params alone (rebuilt if params is replaced): see _fast_params
    _fast: _Fast | None = field(default=None, init=False, repr=False, compare=False)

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
                status |= _BAD
                continue
            out.append((nx, ny, p.radius + p.neighbour_radius.get(j, p.radius), 1.0))
        return out, _as_status(status)

    def step(
        self,
        t: float,
        x: float,
        y: float,
        theta: float,
        neighbours: Mapping[int, tuple[float, float]] | Sequence[Neighbour],
    ) -> Command:
        """One update at sim time ``t`` from the own pose and the neighbours heard now: their
        positions by id (the fast path's input), or the law interface's Neighbour list."""
        if type(neighbours) is not dict and not isinstance(neighbours, Mapping):
            neighbours = {n.id: (n.x, n.y) for n in neighbours}
        f = self._fast
        if f is None or f[0] is not self.params:
            f = self._fast = _fast_params(self.params, self.float_path)
        p, gx, gy, k, neg_lam, hold, mode, inverse, pre, ndd, dd0, dm1, e_scale, e_v = f
        fast = None
        try:
            if pre is not None:
                fast = _fast_eval(
                    x, y, gx, gy, pre, neighbours, ndd, dd0, inverse, dm1, e_scale, e_v
                )
            if fast is not None:
                v, dvx, dvy, status = fast
                escx = escy = 0.0
            else:
                circles, bad = self.circles(neighbours)
                r = lbf_eval(x, y, gx, gy, circles, p.delta, inverse)
                v, dvx, dvy, st, escx, escy = r
                status = int(st) | int(bad)
        except (ArithmeticError, ValueError):
            # coordinates far outside any sane range (a log of 0, 1/c^2 underflowing to a
            # division by zero): a defined, flagged command instead of an exception
            v, dvx, dvy, escx, escy = INF, 0.0, 0.0, 0.0, 0.0
            status = _SATURATED
        u = k * _tanh(_hypot(x - gx, y - gy))
        t_prev = self._t_prev
        dt_prev = (t - t_prev) if t_prev is not None else 0.0
        phi_dot = 0.0
        if status & _OVERSHOOT:
            if escx == 0.0 and escy == 0.0:
                phi = theta
                status |= _HOLD
            else:
                phi = _atan2(escy, escx)
        elif _hypot(dvx, dvy) < hold:
            phi = theta
            status |= _HOLD
        else:
            phi = _atan2(-dvy, -dvx)
            if mode == 1:
                phi_prev = self._phi_prev
                if phi_prev is not None and dt_prev > 0.0:
                    # wrap_angle(phi - phi_prev), inline
                    w = _fmod(phi - phi_prev + _PI, TWO_PI)
                    if w < 0.0:
                        w += TWO_PI
                    w -= _PI
                    if w == _NEG_PI:
                        w = _PI
                    phi_dot = w / dt_prev
            elif mode == 2 and not status & _SATURATED:
                circles, _ = self.circles(neighbours)
                try:
                    phi_dot = self._analytic_phi_dot(
                        t, x, y, theta, u, circles, neighbours, dt_prev
                    )
                except (ArithmeticError, ValueError):
                    phi_dot = 0.0  # derivative out of float range: lean on lambda
        # wrap_angle(theta - phi), inline
        w = _fmod(theta - phi + _PI, TWO_PI)
        if w < 0.0:
            w += TWO_PI
        w -= _PI
        if w == _NEG_PI:
            w = _PI
        omega = neg_lam * w + phi_dot
        self._phi_prev = None if status & (_HOLD | _OVERSHOOT) else phi
        self._t_prev = t
        if mode == 2:
            self._nbr_prev = {j: (nx, ny) for j, (nx, ny) in neighbours.items()}
        big_v = v / (1.0 + v) if _isfinite(v) else 1.0
        return _new_command(Command, (u, omega, big_v, phi, status))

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
    params: PaperParams,
    x: float,
    y: float,
    theta: float,
    neighbours: Mapping[int, tuple[float, float]],
) -> Command:
    """A single, memoryless update (phi-dot taken as zero on a first update)."""
    return PaperLaw(params).step(0.0, x, y, theta, neighbours)
