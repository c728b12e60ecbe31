"""The fast engine's loop kernel: whole steps of a run (sense, control, monitor, move) in loops
over arrays, compiled by numba when it is installed (``pip install -e '.[fast]'``).

The kernels read the structures of :mod:`fleet.fast.arrays`: the run's constants
(:class:`~fleet.fast.arrays.ScenarioArrays`, the law's part a
:class:`~fleet.fast.arrays.LawArrays`), its :class:`~fleet.fast.arrays.State` and the record's
:class:`~fleet.fast.arrays.Rows`, each a named tuple of arrays. Each function repeats,
operation for operation, the scalar code it stands for, so that both make the same floats from
the same inputs:

  :func:`lbf`         agent.lbf.lbf_eval (every case: blocked goal, overshoot, saturation,
                      a float error turned into SATURATED as PaperLaw.step does)
  :func:`command`     agent.lbf.PaperLaw.step, every phi-dot method
  :func:`phi_dot_analytic`  its _analytic_phi_dot (lbf_eval on agent.dual numbers)
  :func:`sense`       fleet.core.geometry.RangeFilter.up, and WorldModel.sense's noise
  :func:`transmit`    world.radio.Radio.transmit with the link model (each link's MT19937
                      stream, :func:`mt_random`; the messages in flight), in place of sense
  :func:`remember`    agent.memory.NeighbourMemory, and the monitor's and the radio's
                      per-link counts
  :func:`scan`        the numbers fleet.supervisor.monitor.Monitor.observe computes, and
                      whether the step is *quiet*: one where observe would emit no event
  :func:`pairs`       its agent pairs, as fleet.core.grid finds them: a cell list rebuilt
                      at every step (O(N x neighbours), no table of every pair), each
                      agent's least c made exact by rings of cells (:func:`least_rings`)
  :func:`hypot`       CPython's math.hypot (libm's differs in the last bit now and then)
  :func:`advance`     world.kinematics.step_all (its scalar loop)

The paper's law's part (:func:`commands`, and :func:`command`, :func:`lbf` and
:func:`phi_dot_analytic` under it) is one of the law's mirrors, listed with the others in
:data:`fleet.fast.mirrors.MIRRORS` and held to them by one test.

:func:`run` steps until a step that is not quiet (the driver then gives that step to the real
Monitor), a full record batch, or the last step; :data:`run_par` is the same loop with the
commands across threads (:data:`commands_par`: the same body as :func:`commands`). Compiled
without fast-math, on the C library's log, pow, tanh, atan2, sin and cos, as CPython's math:
the records of both engines are the same bit for bit. Without numba these are plain Python
functions (correct, slow); the driver then uses the numpy steps of :mod:`fleet.fast.vector`
inside the same loop.
"""

from __future__ import annotations

import importlib
import math
import types
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

from fleet.core.wire import AIR_FATES
from fleet.fast.arrays import (
    LOS_BLOCK,
    LOS_OFF,
    MAC_CSMA,
    MAC_NONE,
    CbfArrays,
    LawArrays,
    MonitorArrays,
    RadioArrays,
    RadioState,
    Rows,
    SafeArrays,
    ScenarioArrays,
    State,
)
from world import air as air_consts

# status flags, as agent.lbf
HOLD = 1
BLOCKED = 2
OVERSHOOT = 4
SATURATED = 8
BAD = 16
#: beside SATURATED: a float error in lbf_eval (PaperLaw.step's defined answer to it)
FLOAT_ERROR = 1024

# what run() stopped at
EVENT = 1  # a step that is not quiet, or the last one: computed, not yet moved on from
BATCH = 2  # the record buffer is full or the chunk of steps is done: the next step is k

# what one constraint came to, in lbf and phi_dot_analytic
TERM = 0  # a term of eq. (8)
SKIP = 1  # no term: a blocked goal's barrier, which vanishes where c >= 1
OVER = 2  # violated (c <= 0): OVERSHOOT, escape along grad c
ERR = 3  # lbf_eval raised here (a division by zero, a log of 0): a float error

#: a goal distance this close to the tolerance counts as "maybe reached": the driver asks
#: the monitor (whose hypot may round differently from the kernel's)
NEAR = 1.0 + 1e-12
#: x*x + y*y above (b * HOLD_MARGIN)^2 means hypot(x, y) > b, whatever the rounding (for
#: b > 1e-150, whose square is a normal float): the exact hypot is needed only below
HOLD_MARGIN = 1.0 + 1e-6

try:
    numba: Any = importlib.import_module("numba")
except ImportError:  # the optional extra is not installed
    numba = None

HAVE_NUMBA = numba is not None


Fn = TypeVar("Fn", bound=Callable[..., Any])


def _jit(fn: Fn) -> Fn:
    """Compiled (cached beside this file) when numba is there; IEEE semantics throughout
    (no fast-math: the floats must be the scalar engine's)."""
    if numba is None:
        return fn
    out: Fn = numba.njit(cache=True, error_model="numpy", nogil=True)(fn)
    return out


def _jit_inline(fn: Fn) -> Fn:
    """Compiled into its callers (numba IR inlining): no call, so that splitting a step into
    named pieces costs nothing at run time."""
    if numba is None:
        return fn
    out: Fn = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always")(fn)
    return out


def _jit_kernel(fn: Fn) -> Fn:
    """:func:`_jit` without numba's reference counting (``_nrt=False``), for a step that
    reads and writes the arrays it is given and makes none (numba refuses to compile one
    that would need it; the caller's structures hold the arrays for the whole call). With
    it, every array a per-agent or per-term loop reads from a named tuple is counted up and
    down at each turn, and a decrement, which may free, keeps the compiler from holding
    anything across it: the paper's commands took 6.4 us a call with it, 1.3 without (and
    2.5-3.5 in the positional kernel before; best of 5, in a numba loop)."""
    if numba is None:
        return fn
    out: Fn = numba.njit(cache=True, error_model="numpy", nogil=True, _nrt=False)(fn)
    return out


def _jit_par(fn: Fn) -> Fn:
    if numba is None:
        return fn
    out: Fn = numba.njit(cache=True, error_model="numpy", nogil=True, parallel=True)(fn)
    return out


prange: Any = numba.prange if numba is not None else range
INF = math.inf
PI = math.pi
TWO_PI = 2.0 * math.pi
SMALL = 1e-4  # world.kinematics._SMALL


DBL_MIN = 2.2250738585072014e-308
SPLIT = 134217729.0  # 2^27 + 1, Dekker's split


@_jit
def _two_product(x: float, y: float) -> tuple[float, float]:
    """x*y and its exact rounding error (Dekker), as CPython's dl_mul makes them."""
    z = x * y
    c = SPLIT * x
    hx = c - (c - x)
    tx = x - hx
    c = SPLIT * y
    hy = c - (c - y)
    ty = y - hy
    return z, ((hx * hy - z) + hx * ty + tx * hy) + tx * ty


@_jit
def hypot(x: float, y: float) -> float:
    """CPython's math.hypot (its vector_norm for two numbers), not libm's: the two differ in
    the last bit now and then, and the scalar engine uses CPython's."""
    ax = abs(x)
    ay = abs(y)
    if math.isinf(ax) or math.isinf(ay):
        return INF
    if math.isnan(ax) or math.isnan(ay):
        return math.nan
    mx = ax if ax > ay else ay
    if mx == 0.0:
        return mx
    e = math.frexp(mx)[1]
    if e < -1023:
        return DBL_MIN * hypot(ax / DBL_MIN, ay / DBL_MIN)
    scale = math.ldexp(1.0, -e)
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    v = ax * scale
    hi, lo = _two_product(v, v)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    v = ay * scale
    hi, lo = _two_product(v, v)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi, lo = _two_product(-h, h)
    s = csum + hi
    frac2 += (csum - s) + hi
    csum = s
    frac1 += lo
    h += (csum - 1.0 + (frac1 + frac2)) / (2.0 * h)
    return h / scale


# --- the paper's law: lbf_eval ----------------------------------------------------------------
#
# Each loop reads the arrays it needs from its structures before it starts, so that its body
# is the arithmetic alone (and see _jit_kernel).


@_jit_inline
def _blocked_term(
    cc: float, gcx: float, gcy: float, inverse: bool
) -> tuple[int, float, float, float]:
    """A constraint that covers the goal: lbf_eval's bare barrier, shifted to vanish where
    c >= 1; ``(code, rho, grad rho)``, code TERM, SKIP or ERR."""
    if inverse:
        b = 1.0 / cc
        if b <= 1.0:
            return SKIP, 0.0, 0.0, 0.0
        rho = b - 1.0
        c2 = cc * cc
        if c2 == 0.0:
            return ERR, 0.0, 0.0, 0.0
        k = -1.0 / c2
    else:
        if cc >= 1.0:
            return SKIP, 0.0, 0.0, 0.0
        if cc == 0.0:
            return ERR, 0.0, 0.0, 0.0
        rho = -math.log(cc)
        k = -1.0 / cc
    return TERM, rho, k * gcx, k * gcy


@_jit_inline
def _recentred_term(
    cc: float,
    cg: float,
    icg: float,
    a: float,
    b: float,
    gcx: float,
    gcy: float,
    ex: float,
    ey: float,
    inverse: bool,
) -> tuple[int, float, float, float]:
    """A constraint with its goal side (cg, icg = 1/cg, (a, b) = kg grad c at the goal):
    lbf_eval's recentred barrier (eqs. 3, 6); ``(code, rho, grad rho)``, code TERM or ERR."""
    if inverse:
        c2 = cc * cc
        if c2 == 0.0:
            return ERR, 0.0, 0.0, 0.0
        rho = 1.0 / cc - icg
        k = -1.0 / c2
    else:
        q = cc / cg
        if q == 0.0:
            return ERR, 0.0, 0.0, 0.0
        rho = -math.log(q)
        k = -1.0 / cc
    rho = rho - (a * ex + b * ey)
    return TERM, rho, k * gcx - a, k * gcy - b


@_jit_inline
def _static_terms(
    i: int, x: float, y: float, law: LawArrays, scr: Any
) -> tuple[int, int, float, float]:
    """Agent ``i``'s static circles at (x, y) as lbf_eval makes their terms (into scr rows
    0-2), their goal side precomputed (fleet.fast.arrays): ``(terms, status, escx, escy)``,
    FLOAT_ERROR in the status where lbf_eval raised."""
    st_s = law.st_s
    st_px = law.st_px
    st_py = law.st_py
    st_dd = law.st_dd
    st_cg = law.st_cg
    st_a = law.st_a
    st_b = law.st_b
    st_icg = law.st_icg
    st_err = law.st_err
    inverse = law.inverse
    ex = x - law.gx[i]
    ey = y - law.gy[i]
    status = 0
    escx = 0.0
    escy = 0.0
    nt = 0
    for c in range(law.st_off[i], law.st_off[i + 1]):
        s = st_s[c]
        dx = x - st_px[c]
        dy = y - st_py[c]
        cc = s * (dx * dx + dy * dy - st_dd[c])
        gcx = 2.0 * s * dx
        gcy = 2.0 * s * dy
        if cc <= 0.0:
            status |= OVERSHOOT
            n = hypot(gcx, gcy)
            if n > 0.0:
                escx += gcx / n
                escy += gcy / n
            continue
        code, rho, grx, gry = ERR, 0.0, 0.0, 0.0
        if st_cg[c] <= 0.0:
            status |= BLOCKED
            code, rho, grx, gry = _blocked_term(cc, gcx, gcy, inverse)
        elif not st_err[c]:
            code, rho, grx, gry = _recentred_term(
                cc, st_cg[c], st_icg[c], st_a[c], st_b[c], gcx, gcy, ex, ey, inverse
            )
        if code == TERM:
            scr[0, nt] = rho * rho
            scr[1, nt] = 2.0 * rho * grx
            scr[2, nt] = 2.0 * rho * gry
            nt += 1
        elif code == ERR:
            status |= FLOAT_ERROR
    return nt, status, escx, escy


@_jit_inline
def _link_terms(
    i: int,
    x: float,
    y: float,
    law: LawArrays,
    hx: Any,
    hy: Any,
    use: Any,
    scr: Any,
    acc: tuple[int, int, float, float],
) -> tuple[int, int, float, float]:
    """The neighbours agent ``i`` uses now (``use``, per link), at the positions last heard
    over each link (hx, hy), as :func:`_static_terms` (s = +1), their goal side computed here
    as fleet.fast.arrays computes a static circle's. ``acc``: the terms, status and escape
    direction so far (:func:`_static_terms`'), which they add to."""
    nt, status, escx, escy = acc
    ln_dd = law.ln_dd
    inverse = law.inverse
    gx = law.gx[i]
    gy = law.gy[i]
    ex = x - gx
    ey = y - gy
    for n_ in range(law.ln_off[i], law.ln_off[i + 1]):
        if not use[n_]:
            continue
        nx = hx[n_]
        ny = hy[n_]
        if not (math.isfinite(nx) and math.isfinite(ny)):
            status |= BAD
            continue
        dd = ln_dd[n_]
        dx = x - nx
        dy = y - ny
        cc = dx * dx + dy * dy - dd
        gcx = 2.0 * dx
        gcy = 2.0 * dy
        if cc <= 0.0:
            status |= OVERSHOOT
            n = hypot(gcx, gcy)
            if n > 0.0:
                escx += gcx / n
                escy += gcy / n
            continue
        qx = gx - nx
        qy = gy - ny
        cg = qx * qx + qy * qy - dd
        g2 = cg * cg
        code, rho, grx, gry = ERR, 0.0, 0.0, 0.0
        if cg <= 0.0:
            status |= BLOCKED
            code, rho, grx, gry = _blocked_term(cc, gcx, gcy, inverse)
        elif not (inverse and g2 == 0.0):
            kg = -1.0 / g2 if inverse else -1.0 / cg
            code, rho, grx, gry = _recentred_term(
                cc, cg, 1.0 / cg, kg * (2.0 * qx), kg * (2.0 * qy), gcx, gcy, ex, ey, inverse
            )
        if code == TERM:
            scr[0, nt] = rho * rho
            scr[1, nt] = 2.0 * rho * grx
            scr[2, nt] = 2.0 * rho * gry
            nt += 1
        elif code == ERR:
            status |= FLOAT_ERROR
    return nt, status, escx, escy


@_jit_inline
def _combine(
    scr: Any, nt: int, status: int, dm1: float, e_scale: float, e_v: float
) -> tuple[float, float, float, int, float, float]:
    """v of eq. (8) and its gradient from the ``nt`` terms in scr, scaled (lbf_eval's)."""
    if nt == 0:
        return 0.0, 0.0, 0.0, status, 0.0, 0.0
    m = scr[0, 0]
    for t in range(nt):
        if scr[0, t] > m:
            m = scr[0, t]
    if m == 0.0:
        return 0.0, 0.0, 0.0, status, 0.0, 0.0
    finite = math.isfinite(m)
    if finite:
        for t in range(nt):
            if not (math.isfinite(scr[1, t]) and math.isfinite(scr[2, t])):
                finite = False
                break
    if not finite:
        return _saturated(scr, nt, status)
    ssum = 0.0
    sx = 0.0
    sy = 0.0
    for t in range(nt):
        w = scr[0, t] / m
        wd1 = w**dm1
        ssum = ssum + wd1 * w
        sx = sx + wd1 * scr[1, t]
        sy = sy + wd1 * scr[2, t]
    scale = ssum**e_scale
    v = m * ssum**e_v
    return v, scale * sx, scale * sy, status, 0.0, 0.0


@_jit_inline
def lbf(
    i: int, x: float, y: float, law: LawArrays, hx: Any, hy: Any, use: Any, scr: Any
) -> tuple[float, float, float, int, float, float]:
    """``(v, dv/dx, dv/dy, status, escx, escy)`` of agent ``i`` at (x, y), as lbf_eval makes
    them from its static circles and the neighbours it uses (``use``: per link, the memory's
    positions no older than the timeout, see :func:`remember`), at the positions last heard
    over each link (hx, hy: per link); scr: scratch rows 0-2. A float error (lbf_eval
    raised) is SATURATED | FLOAT_ERROR."""
    acc = _static_terms(i, x, y, law, scr)
    nt, status, escx, escy = _link_terms(i, x, y, law, hx, hy, use, scr, acc)
    if status & FLOAT_ERROR:  # lbf_eval raised: PaperLaw.step's defined answer
        return INF, 0.0, 0.0, SATURATED | FLOAT_ERROR, 0.0, 0.0
    if status & OVERSHOOT:
        return INF, 0.0, 0.0, status, escx, escy
    return _combine(scr, nt, status, law.dm1, law.e_scale, law.e_v)


@_jit
def _saturated(scr: Any, nt: int, status: int) -> tuple[float, float, float, int, float, float]:
    """agent.lbf._saturated: the direction of the largest terms' gradients alone."""
    big = scr[0, 0]
    for t in range(nt):
        if scr[0, t] > big:
            big = scr[0, t]
    gx = 0.0
    gy = 0.0
    for t in range(nt):
        if scr[0, t] >= big:
            fx = scr[1, t]
            fy = scr[2, t]
            if math.isnan(fx) or math.isnan(fy):
                continue
            ix = math.isinf(fx)
            iy = math.isinf(fy)
            if ix or iy:
                if ix:
                    gx += math.copysign(1.0, fx)
                if iy:
                    gy += math.copysign(1.0, fy)
                continue
            n = hypot(fx, fy)
            if math.isinf(n):
                fx = math.ldexp(fx, -600)
                fy = math.ldexp(fy, -600)
                n = hypot(fx, fy)
            if n > 0.0:
                gx += fx / n
                gy += fy / n
    return INF, gx, gy, status | SATURATED, 0.0, 0.0


@_jit
def _dpow(a: float, ae: float, p: float) -> tuple[float, float, bool]:
    """agent.dual.Dual.__pow__: (value, derivative, ok); not ok where Python raises."""
    if p == 0.0:
        return 1.0, 0.0, True
    if a == 0.0:
        return 0.0, (0.0 if p > 1.0 else (ae if p == 1.0 else 0.0)), True
    val = a**p
    if math.isinf(val) and not math.isinf(a):
        return 0.0, 0.0, False  # OverflowError
    return val, p * val / a * ae, True


@_jit
def _rdiv(o: float, a: float, ae: float) -> tuple[float, float, bool]:
    """o / Dual(a, ae) for a float o (Dual.__rtruediv__)."""
    a2 = a * a
    if a == 0.0 or a2 == 0.0:
        return 0.0, 0.0, False  # ZeroDivisionError
    return o / a, -o * ae / a2, True


# --- the paper's law: the analytic phi-dot (lbf_eval on dual numbers) ------------------------
#
# A dual number is a pair (re, e) here; each operation is agent.dual.Dual's, in its order, with
# float and dual operands told apart as Python tells them. A constraint comes to TERM (rho and
# grad rho, each with its derivative), SKIP (no term), or STOP: where the scalar code returns
# 0 or raises, so does phi_dot_analytic.

STOP = -1


@_jit_inline
def _dual_blocked(
    cc: float, cce: float, gcx: float, gcxe: float, gcy: float, gcye: float, inverse: bool
) -> tuple[int, float, float, float, float, float, float]:
    """:func:`_blocked_term` on duals: ``(code, rho, rho', gx, gx', gy, gy')``."""
    if inverse:
        b, be, ok = _rdiv(1.0, cc, cce)
        if not ok:
            return STOP, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if b <= 1.0:
            return SKIP, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        rho = b - 1.0
        rhoe = be
        k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
    else:
        if cc >= 1.0:
            return SKIP, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        rho = -math.log(cc)
        rhoe = -(cce / cc)
        k, ke, ok = _rdiv(-1.0, cc, cce)
    if not ok:
        return STOP, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return TERM, rho, rhoe, k * gcx, k * gcxe + ke * gcx, k * gcy, k * gcye + ke * gcy


@_jit_inline
def _dual_static_terms(
    i: int, x: float, y: float, ux: float, uy: float, law: LawArrays, scr: Any
) -> tuple[bool, int]:
    """Agent ``i``'s static circles as :func:`_static_terms`, on duals (the agent moving at
    (ux, uy), the circles still), into scr rows 0-5: ``(stop, terms)``."""
    st_s = law.st_s
    st_px = law.st_px
    st_py = law.st_py
    st_dd = law.st_dd
    st_cg = law.st_cg
    st_a = law.st_a
    st_b = law.st_b
    st_icg = law.st_icg
    st_err = law.st_err
    inverse = law.inverse
    ex = x - law.gx[i]
    ey = y - law.gy[i]
    nt = 0
    for c in range(law.st_off[i], law.st_off[i + 1]):
        s = st_s[c]
        dx = x - st_px[c]
        dy = y - st_py[c]
        sm = dx * dx + dy * dy
        sme = (dx * ux + ux * dx) + (dy * uy + uy * dy)
        sm = sm - st_dd[c]
        cc = sm * s
        cce = sme * s
        s2 = 2.0 * s
        gcx = dx * s2
        gcxe = ux * s2
        gcy = dy * s2
        gcye = uy * s2
        if cc <= 0.0 or (st_cg[c] > 0.0 and st_err[c]):
            return True, nt  # overshoot: lbf_eval's answer has no derivative; or it raised
        if st_cg[c] <= 0.0:
            code, rho, rhoe, grx, grxe, gry, grye = _dual_blocked(
                cc, cce, gcx, gcxe, gcy, gcye, inverse
            )
            if code == STOP:
                return True, nt
            if code == SKIP:
                continue
        else:
            if inverse:
                r1, r1e, ok = _rdiv(1.0, cc, cce)
                if not ok:
                    return True, nt
                rho = r1 - st_icg[c]
                rhoe = r1e
                k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
            else:
                q = cc / st_cg[c]
                qe = cce / st_cg[c]
                if q == 0.0:
                    return True, nt  # log(0): ValueError
                rho = -math.log(q)
                rhoe = -(qe / q)
                k, ke, ok = _rdiv(-1.0, cc, cce)
            if not ok:
                return True, nt
            a = st_a[c]
            b = st_b[c]
            rho = rho - (ex * a + ey * b)
            rhoe = rhoe - (ux * a + uy * b)
            grx = k * gcx - a
            grxe = k * gcxe + ke * gcx
            gry = k * gcy - b
            grye = k * gcye + ke * gcy
        _dual_add_term(scr, nt, rho, rhoe, grx, grxe, gry, grye)
        nt += 1
    return False, nt


@_jit_inline
def _dual_recentred(
    cc: float, cce: float, cg: float, cge: float, inverse: bool
) -> tuple[bool, float, float, float, float, float, float]:
    """rho's barrier part and the gains k, kg of a link's constraint on duals (the goal side
    moving with the neighbour): ``(ok, rho, rho', k, k', kg, kg')``."""
    if inverse:
        r1, r1e, ok = _rdiv(1.0, cc, cce)
        if not ok:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        r2_, r2e_, ok = _rdiv(1.0, cg, cge)
        if not ok:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        rho = r1 - r2_
        rhoe = r1e - r2e_
        k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
        if not ok:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        kg, kge, ok = _rdiv(-1.0, cg * cg, cg * cge + cge * cg)
    else:
        g2 = cg * cg
        if cg == 0.0 or g2 == 0.0:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        q = cc / cg
        qe = (cce * cg - cc * cge) / g2
        if q == 0.0:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        rho = -math.log(q)
        rhoe = -(qe / q)
        k, ke, ok = _rdiv(-1.0, cc, cce)
        if not ok:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        kg, kge, ok = _rdiv(-1.0, cg, cge)
    return ok, rho, rhoe, k, ke, kg, kge


@_jit_inline
def _dual_link_term(
    dd: float,
    inverse: bool,
    x: float,
    y: float,
    ux: float,
    uy: float,
    gx: float,
    gy: float,
    nx: float,
    ny: float,
    vx: float,
    vy: float,
) -> tuple[int, float, float, float, float, float, float]:
    """A link's term of :func:`_link_terms` on duals: the agent moving at (ux, uy), the
    neighbour (touching at ``dd = d*d``) at (vx, vy); ``(code, rho, rho', gx, gx', gy, gy')``."""
    dx = x - nx
    dxe = ux - vx
    dy = y - ny
    dye = uy - vy
    sm = dx * dx + dy * dy
    sme = (dx * dxe + dxe * dx) + (dy * dye + dye * dy)
    sm = sm - dd
    cc = sm * 1.0
    cce = sme * 1.0
    gcx = dx * 2.0
    gcxe = dxe * 2.0
    gcy = dy * 2.0
    gcye = dye * 2.0
    if cc <= 0.0:
        return STOP, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    qx = gx - nx
    qxe = -vx
    qy = gy - ny
    qye = -vy
    cg = qx * qx + qy * qy
    cge = (qx * qxe + qxe * qx) + (qy * qye + qye * qy)
    cg = cg - dd
    cg = cg * 1.0
    cge = cge * 1.0
    if cg <= 0.0:
        return _dual_blocked(cc, cce, gcx, gcxe, gcy, gcye, inverse)
    ok, rho, rhoe, k, ke, kg, kge = _dual_recentred(cc, cce, cg, cge, inverse)
    if not ok:
        return STOP, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    gcgx = qx * 2.0
    gcgxe = qxe * 2.0
    gcgy = qy * 2.0
    gcgye = qye * 2.0
    a = kg * gcgx
    ae = kg * gcgxe + kge * gcgx
    b = kg * gcgy
    be = kg * gcgye + kge * gcgy
    ex = x - gx
    ey = y - gy
    t1 = a * ex
    t1e = a * ux + ae * ex
    t2 = b * ey
    t2e = b * uy + be * ey
    rho = rho - (t1 + t2)
    rhoe = rhoe - (t1e + t2e)
    grx = k * gcx - a
    grxe = (k * gcxe + ke * gcx) - ae
    gry = k * gcy - b
    grye = (k * gcye + ke * gcy) - be
    return TERM, rho, rhoe, grx, grxe, gry, grye


@_jit_inline
def _dual_add_term(
    scr: Any,
    nt: int,
    rho: float,
    rhoe: float,
    grx: float,
    grxe: float,
    gry: float,
    grye: float,
) -> None:
    """Term ``nt`` (V_k, grad V_k, with their derivatives) into scr rows 0-5."""
    scr[0, nt] = rho * rho
    scr[1, nt] = rho * rhoe + rhoe * rho
    r2 = rho * 2.0
    r2e = rhoe * 2.0
    scr[2, nt] = r2 * grx
    scr[3, nt] = r2 * grxe + r2e * grx
    scr[4, nt] = r2 * gry
    scr[5, nt] = r2 * grye + r2e * gry


@_jit_inline
def _dual_sums(
    scr: Any, nt: int, mr: float, me: float, dm1: float
) -> tuple[bool, float, float, float, float, float, float]:
    """The scaled sums of eq. (8) on duals, M = (mr, me): ``(ok, S, S', Sx, Sx', Sy, Sy')``."""
    vr = scr[0]
    ve = scr[1]
    xr = scr[2]
    xe = scr[3]
    yr = scr[4]
    ye = scr[5]
    m2 = mr * mr
    if m2 == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ssum = 0.0
    ssume = 0.0
    sx = 0.0
    sxe = 0.0
    sy = 0.0
    sye = 0.0
    for t in range(nt):
        w = vr[t] / mr
        we = (ve[t] * mr - vr[t] * me) / m2
        wd, wde, ok = _dpow(w, we, dm1)
        if not ok:
            return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        p1 = wd * w
        p1e = wd * we + wde * w
        p2 = wd * xr[t]
        p2e = wd * xe[t] + wde * xr[t]
        p3 = wd * yr[t]
        p3e = wd * ye[t] + wde * yr[t]
        if t == 0:  # 0.0 + Dual: Dual(re + 0.0, eps)
            ssum = p1 + 0.0
            ssume = p1e
            sx = p2 + 0.0
            sxe = p2e
            sy = p3 + 0.0
            sye = p3e
        else:
            ssum = ssum + p1
            ssume = ssume + p1e
            sx = sx + p2
            sxe = sxe + p2e
            sy = sy + p3
            sye = sye + p3e
    return True, ssum, ssume, sx, sxe, sy, sye


@_jit_inline
def _dual_rate(scr: Any, nt: int, dm1: float, e_scale: float) -> float:
    """d phi / dt from the ``nt`` dual terms in scr: the rate of atan2(-dv/dy, -dv/dx)."""
    if nt == 0:
        return 0.0
    vr = scr[0]
    mi = 0
    for t in range(nt):
        if vr[t] > vr[mi]:
            mi = t
    mr = vr[mi]
    me = scr[1, mi]
    if mr == 0.0 or not math.isfinite(mr):
        return 0.0
    for t in range(nt):
        if not (math.isfinite(scr[2, t]) and math.isfinite(scr[4, t])):
            return 0.0  # saturated: floats, no derivative
    ok, ssum, ssume, sx, sxe, sy, sye = _dual_sums(scr, nt, mr, me, dm1)
    if not ok:
        return 0.0
    sc, sce, ok = _dpow(ssum, ssume, e_scale)
    if not ok:
        return 0.0
    dvx = sc * sx
    dvxe = sc * sxe + sce * sx
    dvy = sc * sy
    dvye = sc * sye + sce * sy
    gx_ = -dvx
    gy_ = -dvy
    gdx = -dvxe
    gdy = -dvye
    n2 = gx_ * gx_ + gy_ * gy_
    if n2 == 0.0 or not math.isfinite(n2):
        return 0.0
    rate = (gx_ * gdy - gy_ * gdx) / n2
    return rate if math.isfinite(rate) else 0.0


@_jit_inline
def _dual_link_terms(
    i: int,
    x: float,
    y: float,
    ux: float,
    uy: float,
    law: LawArrays,
    s: State,
    dt_prev: float,
    scr: Any,
    nt: int,
) -> tuple[bool, int]:
    """The neighbours agent ``i`` uses, on duals (each moving at the velocity of its
    successive positions used), after the ``nt`` terms there: ``(stop, terms)``."""
    ln_dd = law.ln_dd
    inverse = law.inverse
    gx = law.gx[i]
    gy = law.gy[i]
    use = s.use
    hx = s.hx
    hy = s.hy
    prev_has = s.prev_has
    prev_hx = s.prev_hx
    prev_hy = s.prev_hy
    for n_ in range(law.ln_off[i], law.ln_off[i + 1]):
        if not use[n_]:
            continue
        nx = hx[n_]
        ny = hy[n_]
        if not (math.isfinite(nx) and math.isfinite(ny)):
            continue
        vx = 0.0
        vy = 0.0
        if prev_has[n_] and dt_prev > 0.0:
            vx = (nx - prev_hx[n_]) / dt_prev
            vy = (ny - prev_hy[n_]) / dt_prev
        code, rho, rhoe, grx, grxe, gry, grye = _dual_link_term(
            ln_dd[n_], inverse, x, y, ux, uy, gx, gy, nx, ny, vx, vy
        )
        if code == STOP:
            return True, nt
        if code == TERM:
            _dual_add_term(scr, nt, rho, rhoe, grx, grxe, gry, grye)
            nt += 1
    return False, nt


@_jit_kernel
def phi_dot_analytic(
    i: int,
    x: float,
    y: float,
    ux: float,
    uy: float,
    law: LawArrays,
    s: State,
    dt_prev: float,
    scr: Any,
) -> float:
    """PaperLaw._analytic_phi_dot: lbf_eval on dual numbers (own velocity ux, uy; each
    neighbour's from its successive positions used), the operations and their order those of
    agent.dual.Dual, float and dual operands told apart as Python tells them; 0 where the
    scalar one returns 0 or raises."""
    stop, nt = _dual_static_terms(i, x, y, ux, uy, law, scr)
    if stop:
        return 0.0
    stop, nt = _dual_link_terms(i, x, y, ux, uy, law, s, dt_prev, scr, nt)
    if stop:
        return 0.0
    return _dual_rate(scr, nt, law.dm1, law.e_scale)


@_jit
def _wrap(a: float) -> float:
    """fleet.core.geometry.wrap_angle, as PaperLaw.step inlines it."""
    w: float = np.fmod(a + PI, TWO_PI)
    if w < 0.0:
        w += TWO_PI
    w -= PI
    if w == -PI:
        w = PI
    return w


@_jit_inline
def _heading(
    i: int,
    t: float,
    x: float,
    y: float,
    theta: float,
    u: float,
    law: LawArrays,
    s: State,
    r: tuple[float, float, int, float, float],
    scr: Any,
) -> tuple[float, float, int]:
    """phi, phi-dot and the status of agent ``i`` from its lbf value ``r = (dvx, dvy,
    status, escx, escy)``: PaperLaw.step's escape, hold and phi-dot."""
    dvx, dvy, status, escx, escy = r
    hold = law.hold
    hold2 = (hold * HOLD_MARGIN) * (hold * HOLD_MARGIN) if hold > 1e-150 else INF
    tp = s.t_prev[i]
    dt_prev = (t - tp) if not math.isnan(tp) else 0.0
    phi_dot = 0.0
    if status & OVERSHOOT:
        if escx == 0.0 and escy == 0.0:
            phi = theta
            status |= HOLD
        else:
            phi = math.atan2(escy, escx)
    elif dvx * dvx + dvy * dvy <= hold2 and hypot(dvx, dvy) < hold:
        # (the sum of squares is a cheap lower bound's test: hypot only near the threshold)
        phi = theta
        status |= HOLD
    else:
        phi = math.atan2(-dvy, -dvx)
        if law.mode == 1:
            pp = s.phi_prev[i]
            if not math.isnan(pp) and dt_prev > 0.0:
                phi_dot = _wrap(phi - pp) / dt_prev
        elif law.mode == 2 and not status & SATURATED:
            ux = u * math.cos(theta)
            uy = u * math.sin(theta)
            phi_dot = phi_dot_analytic(i, x, y, ux, uy, law, s, dt_prev, scr)
    return phi, phi_dot, status


@_jit_inline
def _keep_heard(lo: int, hi: int, s: State) -> None:
    """Links lo:hi's positions used now, for the analytic phi-dot's next velocities."""
    use = s.use
    hx = s.hx
    hy = s.hy
    prev_has = s.prev_has
    prev_hx = s.prev_hx
    prev_hy = s.prev_hy
    for n_ in range(lo, hi):
        prev_has[n_] = use[n_]
        if use[n_]:
            prev_hx[n_] = hx[n_]
            prev_hy[n_] = hy[n_]


@_jit_inline
def command(i: int, t: float, law: LawArrays, s: State, cv: Any, cphi: Any, cst: Any) -> None:
    """PaperLaw.step for agent ``i`` at time ``t``, from its pose in ``s`` and the links'
    positions it uses now (``s.use``: in range, or held, :func:`remember`; ``s.hx``, ``s.hy``:
    the positions last heard over each link). Its own state is ``s.phi_prev[i]`` and
    ``s.t_prev[i]`` (NaN for None); the command goes to ``s.cu``, ``s.com`` (u, omega) and
    cv, cphi, cst (V, phi, status) at ``i``. Scratch: ``s.scr[i]``, or ``s.scr[0]`` when
    there is one block."""
    if s.off[i]:  # killed or frozen: no command (STOP), and its law's state stays as it is
        s.cu[i] = 0.0
        s.com[i] = 0.0
        cv[i] = 0.0
        cphi[i] = 0.0
        cst[i] = 0
        return
    scr = s.scr[i % s.scr.shape[0]]
    x = s.px[i]
    y = s.py[i]
    theta = s.pth[i]
    gx = law.gx[i]
    gy = law.gy[i]
    v, dvx, dvy, status, escx, escy = lbf(i, x, y, law, s.hx, s.hy, s.use, scr)
    if status & FLOAT_ERROR:
        status = SATURATED
    u = law.k[i] * math.tanh(hypot(x - gx, y - gy))
    phi, phi_dot, status = _heading(
        i, t, x, y, theta, u, law, s, (dvx, dvy, status, escx, escy), scr
    )
    omega = law.neg_lam[i] * _wrap(theta - phi) + phi_dot
    s.phi_prev[i] = math.nan if status & (HOLD | OVERSHOOT) else phi
    s.t_prev[i] = t
    if law.mode == 2:  # the neighbours used now, for the next update's velocities
        _keep_heard(law.ln_off[i], law.ln_off[i + 1], s)
    s.cu[i] = u
    s.com[i] = omega
    cv[i] = v / (1.0 + v) if math.isfinite(v) else 1.0
    cphi[i] = phi
    cst[i] = status


def commands(t: float, law: LawArrays, s: State, cv: Any, cphi: Any, cst: Any) -> None:
    """Every agent's command (into ``s.cu``, ``s.com`` and cv, cphi, cst): one after the
    other (:data:`commands`), or across threads (:data:`commands_par`, with a scratch block
    per agent: each agent's own arithmetic is the serial one, so the floats do not depend on
    the threads). One body, two compiled entry points."""
    for i in prange(s.px.shape[0]):
        command(i, t, law, s, cv, cphi, cst)


# --- the world, the radio, the memory and the monitor -----------------------------------------


@_jit_inline
def _in_range(n: int, radio: RadioArrays, s: State) -> bool:
    """RangeFilter.up of link n (is its distance below 2 R0?), into ``s.up[n]``."""
    a = radio.ln_i[n]
    b = radio.ln_j[n]
    dx = s.px[a] - s.px[b]
    dy = s.py[a] - s.py[b]
    ok: bool = dx * dx + dy * dy < radio.r2
    s.up[n] = ok
    return ok


@_jit_kernel
def sense(radio: RadioArrays, s: State) -> None:
    """RangeFilter.up (is each allowed link's distance below 2 R0?) and WorldModel.sense:
    the position each link that is up carries, with the noise drawn in link order (the
    world's normal(0, noise, 2) per heard neighbour, from s.nbuf: the same stream)."""
    px = s.px
    py = s.py
    hx = s.hx
    hy = s.hy
    nbuf = s.nbuf
    ln_j = radio.ln_j
    noise = radio.noise
    pos = s.npos[0]
    for n in range(ln_j.shape[0]):
        b = ln_j[n]
        if _in_range(n, radio, s):
            if noise > 0.0:
                hx[n] = px[b] + nbuf[pos]
                hy[n] = py[b] + nbuf[pos + 1]
                pos += 2
            else:
                hx[n] = px[b]
                hy[n] = py[b]
    s.npos[0] = pos


# --- the link model: world.radio.Radio, message by message --------------------------------

MT_N = 624
MT_M = 397


@_jit_inline
def _mt_word(mt: Any, mti: Any, n: int) -> int:
    """The next 32-bit word of link n's MT19937 stream (row n of ``mt``, the index of the next
    word in ``mti[n]``), as CPython's random module makes it (genrand_uint32)."""
    i = mti[n]
    if i >= MT_N:
        for kk in range(MT_N):
            w = (mt[n, kk] & 0x80000000) | (mt[n, (kk + 1) % MT_N] & 0x7FFFFFFF)
            v = mt[n, (kk + MT_M) % MT_N] ^ (w >> 1)
            if w & 1:
                v ^= 0x9908B0DF
            mt[n, kk] = v
        i = 0
    y: int = mt[n, i]
    mti[n] = i + 1
    y ^= y >> 11
    y ^= (y << 7) & 0x9D2C5680
    y ^= (y << 15) & 0xEFC60000
    y ^= y >> 18
    return y


@_jit_inline
def mt_random(mt: Any, mti: Any, n: int) -> float:
    """random.Random.random() of link n's stream: 53 bits from two words (genrand_res53)."""
    a = _mt_word(mt, mti, n) >> 5
    b = _mt_word(mt, mti, n) >> 6
    return (a * 67108864.0 + b) * (1.0 / 9007199254740992.0)


@_jit
def mt_draws(mt: Any, mti: Any, n: int, out: Any) -> None:
    """``out``'s length of link n's draws (for tests: the stream against random.Random)."""
    for q in range(out.shape[0]):
        out[q] = mt_random(mt, mti, n)


@_jit_inline
def _fate(radio: RadioArrays, s: State, n: int, a: int, b: int) -> float:
    """world.radio.Radio._fate of link n's next message (hearer a, source b): -1.0 if it is
    lost, else its delay in s. Four draws, always, in its order."""
    mt = s.mt
    mti = s.mti
    u_loss = mt_random(mt, mti, n)
    u_state = mt_random(mt, mti, n)
    u_edge = mt_random(mt, mti, n)
    u_jit = mt_random(mt, mti, n)
    if s.bad[n]:
        s.bad[n] = u_state >= radio.lp_good[n]
    else:
        s.bad[n] = u_state < radio.lp_bad[n]
    lost = s.bad[n] or u_loss < radio.lp_loss[n]
    edge = radio.lp_edge[n]
    if edge > 0.0:
        start = radio.lp_start[n]
        d = hypot(s.px[a] - s.px[b], s.py[a] - s.py[b]) / radio.wr
        f = (d - start) / (1.0 - start)
        f = 0.0 if f < 0.0 else 1.0 if f > 1.0 else f
        lost = lost or u_edge < edge * f * f
    if lost:
        return -1.0
    return _delay(radio, n, u_jit)


@_jit_inline
def _stamp(radio: RadioArrays, n: int, ts: float) -> float:
    """The stamp of a position sent at sim time ``ts`` over link n: ts, or with skewed
    clocks what the sender's clock read then (agent.memory.clock_time)."""
    if not radio.skewed:
        return ts
    b = radio.ln_j[n]
    return ts + radio.ck_off[b] + radio.ck_drift[b] * 1e-6 * ts  # type: ignore[no-any-return]


@_jit_inline
def _receive(s: State, n: int, x: float, y: float, ts: float) -> None:
    """NeighbourMemory.receive of one position over link n, sent at ``ts``: kept if it is the
    newest by send time."""
    old = s.mem_t[n]
    if math.isnan(old) or ts > old:
        s.mem_t[n] = ts
        s.hx[n] = x
        s.hy[n] = y


#: the air's constants (world.air), and its fates (fleet.core.wire.AIR_FATES' indices)
SLOT = air_consts.SLOT
DIFS = air_consts.DIFS
CW = air_consts.CW
CW_BITS = CW.bit_length()
FATE_COLLIDED = AIR_FATES.index("collided")
FATE_CORRUPTED = AIR_FATES.index("corrupted")
FATE_QUEUED_DROP = AIR_FATES.index("queued_drop")

# --- the medium: world.medium.Medium and the radio's duplicates --------------------------


@_jit_inline
def _std_normal(mt: Any, mti: Any, p: int) -> float:
    """world.medium.std_normal from row p of a stream: Box-Muller from two uniforms."""
    u1 = mt_random(mt, mti, p)
    u2 = mt_random(mt, mti, p)
    return math.sqrt(-2.0 * math.log(1.0 - u1)) * math.cos(2.0 * math.pi * u2)


@_jit_inline
def _shadow(radio: RadioArrays, s: State, rs: RadioState, n: int, a: int, b: int, k: int) -> float:
    """world.medium.Shadowing.value of link n's pair at step k (hearer a, source b)."""
    if radio.sigma <= 0.0:
        return 0.0
    if radio.ln_swap[n]:
        a, b = b, a
    p = radio.ln_pair[n]
    if rs.sh_k[p] < 0:
        x = radio.sigma * _std_normal(rs.sh_mt, rs.sh_mti, p)
    elif rs.sh_k[p] != k:
        moved = hypot(s.px[a] - rs.sh_ax[p], s.py[a] - rs.sh_ay[p]) + hypot(
            s.px[b] - rs.sh_bx[p], s.py[b] - rs.sh_by[p]
        )
        rho = math.exp(-moved / radio.sh_dist)
        x = rho * rs.sh_x[p] + math.sqrt(1.0 - rho * rho) * radio.sigma * _std_normal(
            rs.sh_mt, rs.sh_mti, p
        )
    else:
        return rs.sh_x[p]  # type: ignore[no-any-return]
    rs.sh_x[p] = x
    rs.sh_k[p] = k
    rs.sh_ax[p] = s.px[a]
    rs.sh_ay[p] = s.py[a]
    rs.sh_bx[p] = s.px[b]
    rs.sh_by[p] = s.py[b]
    return x


@_jit_inline
def _crossed(radio: RadioArrays, ax: float, ay: float, bx: float, by: float) -> int:
    """How many obstacle discs the segment from (ax, ay) to (bx, by) crosses, as
    fleet.core.geometry.segment_blockers finds them."""
    ux = bx - ax
    uy = by - ay
    uu = ux * ux + uy * uy
    lo_x, hi_x = (ax, bx) if ax < bx else (bx, ax)
    lo_y, hi_y = (ay, by) if ay < by else (by, ay)
    out = 0
    for q in range(radio.ob_x.shape[0]):
        cx = radio.ob_x[q]
        cy = radio.ob_y[q]
        r = radio.ob_r[q]
        if cx + r <= lo_x or cx - r >= hi_x or cy + r <= lo_y or cy - r >= hi_y:
            continue
        wx = cx - ax
        wy = cy - ay
        t = 0.0 if uu == 0.0 else (wx * ux + wy * uy) / uu
        t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
        dx = wx - t * ux
        dy = wy - t * uy
        if dx * dx + dy * dy < r * r:
            out += 1
    return out


@_jit_kernel
def _through(radio: RadioArrays, s: State, rs: RadioState, n: int, a: int, b: int, k: int) -> bool:
    """world.radio.Radio._through (Medium.judge) of link n's message at step k (hearer a,
    source b): line of sight, then the SNR; counted as the scalar radio counts it."""
    crossed = 0
    if radio.los != LOS_OFF:
        crossed = _crossed(radio, s.px[b], s.py[b], s.px[a], s.py[a])
        if crossed > 0 and radio.los == LOS_BLOCK:
            rs.blocked_los[n] += 1
            return False
    if not radio.pathloss:
        return True
    d = hypot(s.px[a] - s.px[b], s.py[a] - s.py[b])
    d0 = radio.d0
    snr = radio.budget - (radio.slope * math.log10(d / d0) if d > d0 else 0.0)
    snr -= _shadow(radio, s, rs, n, a, b, k)
    if crossed > 0:
        snr -= crossed * radio.ob_loss
    rs.snr_sum[n] += snr
    rs.snr_n[n] += 1
    if snr < radio.snr_min:
        s.lost[n] += 1
        return False
    return True


@_jit_inline
def _delay(radio: RadioArrays, n: int, u_jit: float) -> float:
    """world.radio._delay of link n: latency plus the exponential jitter of the draw u_jit."""
    delay: float = radio.lp_latency[n]
    jitter = radio.lp_jitter[n]
    if jitter > 0.0:
        delay += -jitter * math.log(1.0 - u_jit)
    return delay


@_jit_inline
def _copy_delay(radio: RadioArrays, s: State, n: int) -> float:
    """world.radio.Radio._copy_delay: a duplicate's two draws, whatever becomes of the
    message; its copy's delay, or -1.0 when there is none."""
    u_dup = mt_random(s.mt, s.mti, n)
    u_jit = mt_random(s.mt, s.mti, n)
    if u_dup >= radio.duplicate:
        return -1.0
    return _delay(radio, n, u_jit)


@_jit_inline
def _land(
    radio: RadioArrays,
    s: State,
    rs: RadioState,
    n: int,
    x: float,
    y: float,
    ts: float,
    age: float,
    dup: bool,
) -> None:
    """world.radio.Radio._land for a hearer on the air: counted (a copy as duplicated; the
    medium on, an original's delay kept) and received."""
    if dup:
        rs.duplicated[n] += 1
    else:
        s.delivered[n] += 1
        if radio.timing:
            rs.delay_sum[n] += age
            rs.delay_n[n] += 1
    _receive(s, n, x, y, _stamp(radio, n, ts))


@_jit_inline
def _arrive(
    radio: RadioArrays,
    s: State,
    rs: RadioState,
    n: int,
    x: float,
    y: float,
    k: int,
    t: float,
    dt: float,
    delay: float,
    dup: bool,
    fl: int,
) -> int:
    """world.radio.Radio._arrive: a message (or a copy) of step k's position arrives
    ``delay`` s after step k: now (at sim time ``t``, age 0, as the scalar radio hands it
    out), or put in flight to step k + floor(delay / dt + 0.5); the messages in flight after
    it."""
    steps = math.floor(delay / dt + 0.5)
    if steps == 0:
        _land(radio, s, rs, n, x, y, t - 0.0, 0.0, dup)
        return fl
    s.pd_k[fl] = k + steps
    s.pd_n[fl] = n
    s.pd_x[fl] = x
    s.pd_y[fl] = y
    s.pd_ks[fl] = k
    s.pd_dup[fl] = dup
    return fl + 1


@_jit_inline
def _send(
    radio: RadioArrays,
    s: State,
    rs: RadioState,
    n: int,
    x: float,
    y: float,
    k: int,
    t: float,
    dt: float,
    waited: float,
    collided: bool,
    fl: int,
) -> int:
    """world.radio.Radio._send: one message on link n of the source's position (x, y) of step
    k, sent now (sim time t); ``waited``: s in the queue and on the air; ``collided``: lost in
    a collision at the hearer. Every draw is made whatever becomes of it: the link model's
    four, a duplicate's two, bit errors' one. The messages in flight after it."""
    a = radio.ln_i[n]
    b = radio.ln_j[n]
    s.sent[n] += 1
    delay = _fate(radio, s, n, a, b)
    copy = _copy_delay(radio, s, n) if radio.duplicate > 0.0 else -1.0
    u_ber = mt_random(s.mt, s.mti, n) if radio.ber > 0.0 else 1.0
    fates = rs.fates.shape[0] > 0
    if fates:
        rs.fates[n] = 0
    if (radio.los != LOS_OFF or radio.pathloss) and not _through(radio, s, rs, n, a, b, k):
        return fl
    if collided:
        rs.collided[n] += 1
        if fates:
            rs.fates[n] = FATE_COLLIDED
        return fl
    if radio.ber > 0.0 and u_ber < radio.per[b]:
        rs.corrupted[n] += 1
        if fates:
            rs.fates[n] = FATE_CORRUPTED
        return fl
    if delay < 0.0:
        s.lost[n] += 1
        return fl
    fl = _arrive(radio, s, rs, n, x, y, k, t, dt, delay + waited, False, fl)
    if copy >= 0.0:
        fl = _arrive(radio, s, rs, n, x, y, k, t, dt, copy + waited, True, fl)
    return fl


@_jit_inline
def _noisy(radio: RadioArrays, s: State, x: float, y: float) -> tuple[float, float]:
    """A message's position with its noise drawn (the next two of s.nbuf), if any."""
    if radio.noise > 0.0:
        pos = s.npos[0]
        x = x + s.nbuf[pos]
        y = y + s.nbuf[pos + 1]
        s.npos[0] = pos + 2
    return x, y


@_jit_kernel
def transmit(k: int, dt: float, radio: RadioArrays, s: State, rs: RadioState) -> None:
    """:func:`sense` and world.radio.Radio.transmit with the link model or faults, for step
    k: each link in range whose two agents are on the air and which no fault cuts
    (``s.cut``, set by the driver for the faults on at k; else it is counted blocked) sends
    its source's position (with the noise drawn in link order), which with the link model is
    lost, delivered now, or put in flight to arrive ``floor(delay / dt + 0.5)`` steps later
    (without it: delivered now), and with duplicates may arrive a second time; the medium
    (line of sight, path loss) may stop it first. With the air (:func:`_air_step`), each
    link carries instead the broadcasts of its source that end within step k. Then the
    messages due at step k arrive, in the order they were sent (after those of now, as the
    radio hands them out), or are blocked if their hearer is off (``s.off``). Each delivery
    goes into the neighbour memory (hx, hy and mem_t), and is counted with the messages sent
    and lost. The driver has made room for the step's messages in flight (:func:`room`)."""
    px = s.px
    py = s.py
    ln_i = radio.ln_i
    ln_j = radio.ln_j
    t = k * dt
    fl = s.pd_len[0]
    if radio.air:
        fl = _transmit_air(k, dt, radio, s, rs, fl)
    else:
        for n in range(ln_i.shape[0]):
            if not _in_range(n, radio, s):
                continue
            if s.cut[n]:
                s.blocked[n] += 1
                continue
            b = ln_j[n]
            x, y = _noisy(radio, s, px[b], py[b])
            if not radio.model:
                s.sent[n] += 1
                s.delivered[n] += 1
                _receive(s, n, x, y, _stamp(radio, n, t - 0.0))
                continue
            fl = _send(radio, s, rs, n, x, y, k, t, dt, 0.0, False, fl)
    kept = 0
    for e in range(fl):
        if s.pd_k[e] == k:
            n = s.pd_n[e]
            dup = s.pd_dup[e]
            if s.off[ln_i[n]]:
                if not dup:
                    s.blocked[n] += 1
                continue
            age = t - s.pd_ks[e] * dt
            _land(radio, s, rs, n, s.pd_x[e], s.pd_y[e], t - age, age, dup)
        else:
            s.pd_k[kept] = s.pd_k[e]
            s.pd_n[kept] = s.pd_n[e]
            s.pd_x[kept] = s.pd_x[e]
            s.pd_y[kept] = s.pd_y[e]
            s.pd_ks[kept] = s.pd_ks[e]
            s.pd_dup[kept] = s.pd_dup[e]
            kept += 1
    s.pd_len[0] = kept


# --- the air: world.air.Air, broadcast by broadcast --------------------------------------


@_jit_inline
def _tries_before(rs: RadioState, p: int, q: int) -> bool:
    """Is csma's try p before try q (by time, then sequence: heapq's tuple order)?"""
    if rs.tr_at[p] != rs.tr_at[q]:
        return rs.tr_at[p] < rs.tr_at[q]  # type: ignore[no-any-return]
    return rs.tr_seq[p] < rs.tr_seq[q]  # type: ignore[no-any-return]


@_jit_inline
def _tries_swap(rs: RadioState, p: int, q: int) -> None:
    rs.tr_at[p], rs.tr_at[q] = rs.tr_at[q], rs.tr_at[p]
    rs.tr_seq[p], rs.tr_seq[q] = rs.tr_seq[q], rs.tr_seq[p]
    rs.tr_a[p], rs.tr_a[q] = rs.tr_a[q], rs.tr_a[p]


@_jit_kernel
def _try_at(rs: RadioState, a: int, at: float) -> None:
    """world.air.Air._try_at: radio a's next try at ``at``, on the heap."""
    rs.tr_seq_n[0] += 1
    m = rs.tr_len[0]
    rs.tr_at[m] = at
    rs.tr_seq[m] = rs.tr_seq_n[0]
    rs.tr_a[m] = a
    rs.tr_len[0] = m + 1
    while m > 0:
        up = (m - 1) // 2
        if not _tries_before(rs, m, up):
            break
        _tries_swap(rs, m, up)
        m = up
    rs.trying[a] = True


@_jit_kernel
def _pop_try(rs: RadioState) -> tuple[float, int]:
    """The first try off the heap: its time and radio."""
    at = rs.tr_at[0]
    a = rs.tr_a[0]
    last = rs.tr_len[0] - 1
    rs.tr_len[0] = last
    if last > 0:
        rs.tr_at[0] = rs.tr_at[last]
        rs.tr_seq[0] = rs.tr_seq[last]
        rs.tr_a[0] = rs.tr_a[last]
        m = 0
        while True:
            c = 2 * m + 1
            if c >= last:
                break
            if c + 1 < last and _tries_before(rs, c + 1, c):
                c += 1
            if not _tries_before(rs, c, m):
                break
            _tries_swap(rs, m, c)
            m = c
    return at, a


@_jit_kernel
def _backoff_slots(rs: RadioState, a: int) -> int:
    """random.Random.randrange(CW) of radio a's stream: getrandbits(CW's bits) until below
    CW (CPython's _randbelow_with_getrandbits)."""
    shift = 32 - CW_BITS
    r: int = _mt_word(rs.air_mt, rs.air_mti, a) >> shift
    while r >= CW:
        r = _mt_word(rs.air_mt, rs.air_mti, a) >> shift
    return r


@_jit_kernel
def _put(radio: RadioArrays, rs: RadioState, a: int, start: float) -> None:
    """world.air.Air._put: radio a's oldest broadcast goes on the air at ``start``."""
    h = rs.q_head[a]
    m = rs.tx_len[0]
    rs.tx_sender[m] = a
    rs.tx_k[m] = rs.q_k[a, h]
    rs.tx_x[m] = rs.q_x[a, h]
    rs.tx_y[m] = rs.q_y[a, h]
    rs.tx_start[m] = start
    end = start + radio.tau[a]
    rs.tx_end[m] = end
    rs.tx_settled[m] = False
    rs.tx_len[0] = m + 1
    rs.q_head[a] = (h + 1) % rs.q_ready.shape[1]
    rs.q_len[a] -= 1
    rs.busy[a] = end


@_jit_inline
def _head_ready(rs: RadioState, a: int) -> float:
    return rs.q_ready[a, rs.q_head[a]]  # type: ignore[no-any-return]


@_jit_kernel
def _listen(radio: RadioArrays, s: State, rs: RadioState, t1: float) -> None:
    """world.air.Air._listen (csma): every radio's tries, in time order, up to ``t1``."""
    off = s.off
    for a in range(rs.q_len.shape[0]):
        if rs.q_len[a] > 0 and not off[a] and not rs.trying[a]:
            _try_at(rs, a, max(rs.busy[a], _head_ready(rs, a)))
    while rs.tr_len[0] > 0 and rs.tr_at[0] < t1:
        at, a = _pop_try(rs)
        rs.trying[a] = False
        if off[a] or rs.q_len[a] == 0:
            continue
        busy_until = -1.0
        for m in range(rs.tx_len[0]):
            o = rs.tx_sender[m]
            if o != a and rs.near[a, o] and rs.tx_start[m] + SLOT <= at < rs.tx_end[m]:
                busy_until = max(busy_until, rs.tx_end[m])
        if busy_until >= 0.0:
            backoff = _backoff_slots(rs, a) * SLOT
            _try_at(rs, a, busy_until + DIFS + backoff)
            continue
        _put(radio, rs, a, at)
        if rs.q_len[a] > 0:
            _try_at(rs, a, max(rs.busy[a], _head_ready(rs, a)))


@_jit_kernel
def _air_step(k: int, dt: float, radio: RadioArrays, s: State, rs: RadioState) -> int:
    """world.air.Air.step for step k: queue every live radio's broadcast, put on the air what
    starts before step k + 1 (and ``rs.dropped`` the radios whose queue dropped one), and the
    broadcasts that end by then in the order they ended (``rs.st_idx``): their number."""
    t0 = k * dt
    t1 = (k + 1) * dt
    contended = radio.mac != MAC_NONE
    off = s.off
    nr = rs.q_len.shape[0]
    ring = rs.q_ready.shape[1]
    for a in range(nr):
        rs.dropped[a] = False
        if off[a]:
            continue
        ready = t0 + mt_random(rs.air_mt, rs.air_mti, a) * dt if contended else t0
        if rs.q_len[a] >= radio.qcap:
            rs.q_head[a] = (rs.q_head[a] + 1) % ring
            rs.q_len[a] -= 1
            rs.dropped[a] = True
        e = (rs.q_head[a] + rs.q_len[a]) % ring
        rs.q_ready[a, e] = ready
        rs.q_k[a, e] = k
        rs.q_x[a, e] = s.px[a]
        rs.q_y[a, e] = s.py[a]
        rs.q_len[a] += 1
    if contended:
        r2 = radio.r2
        for i in range(nr):
            for j in range(nr):
                dx = s.px[i] - s.px[j]
                dy = s.py[i] - s.py[j]
                rs.near[i, j] = i == j or dx * dx + dy * dy < r2
    if radio.mac == MAC_CSMA:
        _listen(radio, s, rs, t1)
    else:
        for a in range(nr):
            if off[a]:
                continue
            while rs.q_len[a] > 0:
                start = max(rs.busy[a], _head_ready(rs, a))
                if start >= t1:
                    break
                _put(radio, rs, a, start)
    # settled: those that end by t1, in the order they end (a stable insertion sort)
    ns = 0
    for m in range(rs.tx_len[0]):
        if not rs.tx_settled[m] and rs.tx_end[m] <= t1:
            q = ns
            while q > 0 and rs.tx_end[rs.st_idx[q - 1]] > rs.tx_end[m]:
                rs.st_idx[q] = rs.st_idx[q - 1]
                q -= 1
            rs.st_idx[q] = m
            ns += 1
    for q in range(ns):
        rs.tx_settled[rs.st_idx[q]] = True
    return ns


@_jit_kernel
def _collided(rs: RadioState, m: int, r: int) -> bool:
    """Was broadcast m lost at receiver r: in range of (or being) the sender of another
    broadcast that overlapped it in time (world.air.Air._collisions)?"""
    me = rs.tx_sender[m]
    lo = rs.tx_start[m]
    hi = rs.tx_end[m]
    for o in range(rs.tx_len[0]):
        so = rs.tx_sender[o]
        if so != me and rs.tx_start[o] < hi and lo < rs.tx_end[o] and rs.near[r, so]:
            return True
    return False


@_jit_kernel
def _transmit_air(k: int, dt: float, radio: RadioArrays, s: State, rs: RadioState, fl: int) -> int:
    """world.radio.Radio._transmit_air: each link in range carries the broadcasts of its
    source that end within step k, each with the position of its own step (the messages in
    flight after them); then the air forgets what no later broadcast can overlap."""
    ns = _air_step(k, dt, radio, s, rs)
    ln_i = radio.ln_i
    t = k * dt
    for n in range(ln_i.shape[0]):
        rs.carry[n] = False
        if not _in_range(n, radio, s):
            continue
        if s.cut[n]:
            s.blocked[n] += 1
        else:
            rs.carry[n] = True
    for a in range(rs.q_len.shape[0]):
        if rs.dropped[a]:
            for e in range(radio.src_off[a], radio.src_off[a + 1]):
                n = radio.src_links[e]
                if rs.carry[n]:
                    rs.queued_drop[n] += 1
                    rs.fates[n] = FATE_QUEUED_DROP
    contended = radio.mac != MAC_NONE
    for q in range(ns):
        m = rs.st_idx[q]
        a = rs.tx_sender[m]
        ks = rs.tx_k[m]
        waited = rs.tx_end[m] - ks * dt
        for e in range(radio.src_off[a], radio.src_off[a + 1]):
            n = radio.src_links[e]
            if not rs.carry[n]:
                continue
            x, y = _noisy(radio, s, rs.tx_x[m], rs.tx_y[m])
            hit = contended and _collided(rs, m, ln_i[n])
            fl = _send(radio, s, rs, n, x, y, ks, t, dt, waited, hit, fl)
    horizon = (k + 1) * dt - radio.tau_max
    kept = 0
    for m in range(rs.tx_len[0]):
        if rs.tx_settled[m] and rs.tx_end[m] <= horizon:
            continue
        rs.tx_sender[kept] = rs.tx_sender[m]
        rs.tx_k[kept] = rs.tx_k[m]
        rs.tx_x[kept] = rs.tx_x[m]
        rs.tx_y[kept] = rs.tx_y[m]
        rs.tx_start[kept] = rs.tx_start[m]
        rs.tx_end[kept] = rs.tx_end[m]
        rs.tx_settled[kept] = rs.tx_settled[m]
        kept += 1
    rs.tx_len[0] = kept
    return fl


@_jit
def room(radio: RadioArrays, rs: RadioState) -> tuple[int, int, int]:
    """The most step's next messages can need: (messages in flight, with copies; noise
    draws; broadcasts on the air). A link carries one message a step, or with the air one per
    broadcast of its source that can end (one on the air, those queued, the new one)."""
    nl = radio.ln_i.shape[0]
    sends = nl
    txs = 0
    if radio.air:
        sends = 0
        for a in range(rs.q_len.shape[0]):
            sends += (rs.q_len[a] + 2) * (radio.src_off[a + 1] - radio.src_off[a])
            txs += rs.q_len[a] + 2
        txs += rs.tx_len[0]
    msgs = 2 * sends if radio.duplicate > 0.0 else sends
    return msgs, 2 * sends, txs


#: Monitor._links' link states, as numbers
LINK_UP = 0
OUT_OF_RANGE = 1
SILENT = 2


@_jit_kernel
def links_quiet(t: float, radio: RadioArrays, s: State) -> bool:
    """The link model's part of :func:`scan`: Monitor._links' state of each link at time t
    (up and used; out of range; in range but silent, from the grace of neighbour_timeout
    on) into ``s.lstate``, and False if one changed to or from up (a drop or a
    restoration: an event)."""
    up = s.up
    use = s.use
    lstate = s.lstate
    off = s.off
    ln_i = radio.ln_i
    late = t >= radio.timeout
    quiet = True
    for n in range(up.shape[0]):
        prev = lstate[n]
        if not up[n]:
            st = OUT_OF_RANGE
        elif not use[n] and not off[ln_i[n]]:  # a stopped hearer's links: by range alone
            st = SILENT if late else prev
        else:
            st = LINK_UP
        if st != prev:
            lstate[n] = st
            if prev == LINK_UP or st == LINK_UP:
                quiet = False
    return quiet


@_jit_kernel
def remember(t: float, dt: float, radio: RadioArrays, s: State, age: Any) -> None:
    """agent.memory.NeighbourMemory of every agent, per link, behind the perfect radio
    (WorldModel._perfect): a link in range delivers its position now, with age 0, so sent at
    ``t`` (``s.mem_t``; NaN: never delivered), and :func:`sense` has written it to hx, hy; the
    hearer uses the newest position of each neighbour while ``t - mem_t <= timeout``:
    ``s.use``, and ``age`` the age of each in steps, floor(age / dt + 0.5) (0 where not used;
    also ``s.ln_age``, which the laws read). With skewed clocks (``radio.skewed``), a stamp
    is its sender's clock and an age the hearer's clock less it, 0 if negative, as
    NeighbourMemory.usable has it.
    A held link (out of range, used) keeps its last position in hx, hy, as they are written
    only when a link is up.

    Also the run's per-link counts: ``s.sent`` (= delivered) as the radio counts them, and
    the age statistics of the positions used as Monitor._count_ages makes them (a sum in step
    order, a count, the largest from 0)."""
    timeout = radio.timeout
    perfect = not (radio.model or radio.faults)  # else transmit has filled the memory
    off = s.off
    ln_i = radio.ln_i
    up = s.up
    use = s.use
    mem_t = s.mem_t
    sent = s.sent
    age_sum = s.age_sum
    age_n = s.age_n
    age_max = s.age_max
    skewed = radio.skewed
    for n in range(up.shape[0]):
        if perfect and up[n]:
            mem_t[n] = _stamp(radio, n, t)  # t - age, with age 0.0
            sent[n] += 1
        if skewed:
            i = ln_i[n]
            a = t + radio.ck_off[i] + radio.ck_drift[i] * 1e-6 * t - mem_t[n]
            if a < 0.0:
                a = 0.0  # stamped in the hearer's future: new
        else:
            a = t - mem_t[n]
        ok = a <= timeout and not off[ln_i[n]]  # False for NaN; a stopped hearer uses none
        use[n] = ok
        if ok:
            st = math.floor(a / dt + 0.5)
            age[n] = st
            s.ln_age[n] = st
            age_sum[n] += st
            age_n[n] += 1
            if st > age_max[n]:
                age_max[n] = st
        else:
            age[n] = 0


@_jit_inline
def _arc(a: float) -> tuple[float, float]:
    """The exact arc step's coefficients for a turn of ``a`` rad: sin(a)/a and
    (1 - cos a)/a (their series below world.kinematics._SMALL), as world.kinematics and
    agent.safe.chord compute them (the same constant)."""
    if abs(a) < SMALL:
        a2 = a * a
        return 1.0 - a2 / 6.0, a * (0.5 - a2 / 24.0)
    h = math.sin(0.5 * a)
    return math.sin(a) / a, 2.0 * h * h / a


@_jit_kernel
def advance(s: State, dt: float) -> None:
    """world.kinematics.step_all's scalar loop: one exact arc step of every agent."""
    px = s.px
    py = s.py
    pth = s.pth
    cu = s.cu
    com = s.com
    for i in range(px.shape[0]):
        theta = pth[i]
        a = com[i] * dt
        sn, c = _arc(a)
        ct = math.cos(theta)
        st = math.sin(theta)
        d = cu[i] * dt
        w = np.fmod(theta + a + PI, TWO_PI)
        if w < 0.0:
            w += TWO_PI
        w -= PI
        if w == -PI:
            w = PI
        px[i] = px[i] + d * (ct * sn - st * c)
        py[i] = py[i] + d * (st * sn + ct * c)
        pth[i] = w


# --- the monitor's agent pairs: a cell list ---------------------------------------------------
#
# The agents are put in square cells of side h (a counting sort by a hash of the cell, rebuilt
# at every step: no table as large as the fleet's extent); two agents closer than h are in the
# same cell or in two that touch, so the pairs of each agent with the agents of its 3 x 3
# cells hold every pair with c below h^2 - (2 r_max)^2. Every c is computed with the monitor's
# floats (dx * dx + dy * dy - d * d, d = r_a + r_b): the cells change which pairs are looked
# at, never a value. A step with an agent whose position is not finite looks at every pair.

#: cell coordinates are clipped to this (cells that far out are merged: more candidates only)
CELL_CLIP = float(2**40)
#: the cell side is inflated by this much (and by the coordinates' rounding), so that a pair
#: in no two touching cells is farther apart than the side's bound whatever the rounding
CELL_SLACK = 1e-9


@_jit_inline
def _cell(v: float, h: float) -> int:
    """The cell coordinate of ``v``: floor(v / h), clipped to +-CELL_CLIP."""
    q = v / h
    if q > CELL_CLIP:
        q = CELL_CLIP
    elif q < -CELL_CLIP:
        q = -CELL_CLIP
    return math.floor(q)


@_jit_inline
def _bucket(par: Any, cx: int, cy: int) -> int:
    """Cell (cx, cy)'s bucket (``par``: s.cell_par, see :func:`build_cells`): its place in
    the box of the cells in use when they are few (``par[0]``; the empty bucket ``par[5]``
    outside it), else a hash of it."""
    b: int = ((cx * 73856093) ^ (cy * 19349663)) & par[6]
    if par[0]:
        rx = cx - par[1]
        ry = cy - par[2]
        b = par[5] if rx < 0 or ry < 0 or rx >= par[3] or ry >= par[4] else rx * par[4] + ry
    return b


@_jit_kernel
def build_cells(s: State, h: float) -> tuple[int, int, int, int, int]:
    """The finite agents in cells of side ``h``, bucket by bucket (each bucket's agents in
    index order): ``(finite agents, least and largest cell x, least and largest cell y)``.

    The buckets are the cells of the agents' box, row by row, when it has no more cells than
    there are buckets (a fleet in its disc: neighbouring cells are neighbours in memory), else
    a hash of the cell. ``s.cell_par``: (box?, cell x and y of its corner, its width and
    height in cells, the empty bucket, the hash's mask)."""
    px = s.px
    py = s.py
    cell_x = s.cell_x
    cell_y = s.cell_y
    cell_b = s.cell_b
    start = s.cell_start
    cur = s.cell_cur
    order = s.cell_order
    par = s.cell_par
    nb = cur.shape[0]
    nf = 0
    x0 = y0 = 1 << 62
    x1 = y1 = -(1 << 62)
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        cell_b[i] = -1
        if math.isfinite(x) and math.isfinite(y):
            cx = _cell(x, h)
            cy = _cell(y, h)
            cell_x[i] = cx
            cell_y[i] = cy
            cell_b[i] = 0
            nf += 1
            x0 = min(x0, cx)
            x1 = max(x1, cx)
            y0 = min(y0, cy)
            y1 = max(y1, cy)
    wx = x1 - x0 + 1
    wy = y1 - y0 + 1
    par[0] = 1 if nf > 0 and wx <= nb and wy <= nb and wx * wy <= nb else 0
    par[1] = x0
    par[2] = y0
    par[3] = wx
    par[4] = wy
    par[5] = nb
    par[6] = nb - 1
    for t in range(nb + 2):
        start[t] = 0
    for i in range(px.shape[0]):
        if cell_b[i] >= 0:
            b = _bucket(par, cell_x[i], cell_y[i])
            cell_b[i] = b
            start[b + 1] += 1
    for t in range(nb + 1):
        start[t + 1] += start[t]
    for t in range(nb):
        cur[t] = start[t]
    for i in range(px.shape[0]):
        b = cell_b[i]
        if b >= 0:
            order[cur[b]] = i
            cur[b] += 1
    return nf, x0, x1, y0, y1


@_jit_inline
def _pair_c(m: MonitorArrays, s: State, a: int, b: int) -> float:
    """c_ab of eq. (2), d = r_a + r_b: the monitor's floats."""
    dx = s.px[a] - s.px[b]
    dy = s.py[a] - s.py[b]
    d = m.rad[a] + m.rad[b]
    c: float = dx * dx + dy * dy - d * d
    return c


@_jit_inline
def _take(s: State, a: int, b: int, c: float, thr: float, k: int) -> int:
    """Pair (a, b)'s c into both agents' least c (a NaN stays), and b into agent a's partners
    (s.tmp_b, s.tmp_c: ``k`` of them so far) when c < thr or NaN; the partners' count."""
    least = s.least
    if c < least[a] or c != c:
        least[a] = c
    if c < least[b] or c != c:
        least[b] = c
    if not c >= thr:
        s.tmp_b[k] = b
        s.tmp_c[k] = c
        k += 1
    return k


@_jit_inline
def _partners(m: MonitorArrays, s: State, a: int, thr: float, every: bool) -> int:
    """Agent ``a``'s pairs with the agents b > a of its 3 x 3 cells (``every``: with every
    agent b > a) into the least c, and its partners (c < thr or NaN) into s.tmp_b, s.tmp_c,
    sorted by b: how many."""
    k = 0
    if every:
        for b in range(a + 1, s.px.shape[0]):
            k = _take(s, a, b, _pair_c(m, s, a, b), thr, k)
        return k
    if s.cell_b[a] < 0:
        return 0
    cell_x = s.cell_x
    cell_y = s.cell_y
    start = s.cell_start
    order = s.cell_order
    par = s.cell_par
    for dx in range(-1, 2):
        qx = cell_x[a] + dx
        for dy in range(-1, 2):
            qy = cell_y[a] + dy
            bk = _bucket(par, qx, qy)
            for t in range(start[bk], start[bk + 1]):
                b = order[t]
                if b > a and cell_x[b] == qx and cell_y[b] == qy:
                    k = _take(s, a, b, _pair_c(m, s, a, b), thr, k)
    tb = s.tmp_b
    tc = s.tmp_c
    for p in range(1, k):  # insertion sort by b (a handful)
        vb = tb[p]
        vc = tc[p]
        q = p - 1
        while q >= 0 and tb[q] > vb:
            tb[q + 1] = tb[q]
            tc[q + 1] = tc[q]
            q -= 1
        tb[q + 1] = vb
        tc[q + 1] = vc
    return k


@_jit_inline
def _ring(m: MonitorArrays, s: State, i: int, k: int, best: float) -> float:
    """``best`` lowered by agent i's pairs with the agents of the cells k cells from its own
    (the ring of side 2 k + 1 around it)."""
    cell_x = s.cell_x
    cell_y = s.cell_y
    start = s.cell_start
    order = s.cell_order
    par = s.cell_par
    cx = cell_x[i]
    cy = cell_y[i]
    for side in range(4):
        e0 = -k if side < 2 else 1 - k
        e1 = k + 1 if side < 2 else k
        for e in range(e0, e1):
            if side < 2:
                qx = cx + e
                qy = cy + (k if side == 0 else -k)
            else:
                qx = cx + (k if side == 2 else -k)
                qy = cy + e
            bk = _bucket(par, qx, qy)
            for t in range(start[bk], start[bk + 1]):
                j = order[t]
                if cell_x[j] == qx and cell_y[j] == qy:
                    c = _pair_c(m, s, min(i, j), max(i, j))
                    if c < best:
                        best = c
    return best


@_jit_kernel
def least_rings(m: MonitorArrays, s: State, h: float, bound: float, box: Any) -> None:
    """Each finite agent's least c (s.least, from its 3 x 3 cells) made exact where it is
    above ``bound`` (no pair below it there: every pair outside the 3 x 3 cells has c >=
    bound), by the rings of cells around it, until no agent farther out can be nearer."""
    least = s.least
    rad = m.rad
    rmax = m.rmax
    x0, x1, y0, y1 = box
    for i in range(s.px.shape[0]):
        best = least[i]
        if s.cell_b[i] < 0 or best <= bound or best != best:
            continue
        cx = s.cell_x[i]
        cy = s.cell_y[i]
        kmax = max(cx - x0, x1 - cx, cy - y0, y1 - cy)
        reach = rad[i] + rmax
        k = 1
        while k < kmax:
            # rings 0..k seen: every other agent is at least k h away
            far = k * h * (1.0 - CELL_SLACK)
            if far > reach and best <= far * far - reach * reach:
                break
            k += 1
            best = _ring(m, s, i, k, best)
        least[i] = best


@_jit_inline
def _viol_step(s: State, a: int, k: int, nv: int, pos: int, same: bool) -> tuple[int, int, bool]:
    """Agent a's violated pairs (its partners with c < 0 or NaN) into s.viol_new (``nv`` so
    far), matched against the violated set of the last step (``pos``: its next key)."""
    n = s.px.shape[0]
    old_n = s.viol_n[0]
    cap = s.viol_new.shape[0]
    for p in range(k):
        if s.tmp_c[p] >= 0.0:
            continue
        key = a * n + s.tmp_b[p]
        if pos < old_n and s.viol_key[pos] == key:
            pos += 1
        else:
            same = False
        if nv < cap:
            s.viol_new[nv] = key
        nv += 1
    return nv, pos, same


@_jit_inline
def _near_rows(s: State, a: int, k: int, near_c: float, rows: Rows, at: int) -> int:
    """Agent a's near pairs (partners with c < near_c or NaN) into the row buffers from
    ``at`` (as far as they hold them): the next offset."""
    cap = rows.near_a.shape[0]
    for p in range(k):
        c = s.tmp_c[p]
        if c >= near_c:
            continue
        if at < cap:
            rows.near_a[at] = a
            rows.near_b[at] = s.tmp_b[p]
            rows.near_v[at] = c
        at += 1
    return at


@_jit_kernel
def pairs(m: MonitorArrays, s: State, rec: bool, rows: Rows, row: int) -> tuple[bool, float]:
    """The agent pairs' part of :func:`scan`: ``(quiet, the least c)``, quiet when no c is
    NaN and the violated pairs are the last step's (s.viol_*, updated); with ``rec``, each
    agent's least c and the near pairs into row ``row`` of the buffers.

    The least c is exact where it can lower s.mins[0] (the quiet steps' least so far), the
    cells' side being set by it; each agent's, when ``rec``, by :func:`least_rings`."""
    n = s.px.shape[0]
    mins0 = s.mins[0]
    thr = m.near_c if rec else 0.0
    bound = mins0 if thr < mins0 < INF else thr
    h = math.sqrt(4.0 * m.rmax * m.rmax + bound)
    span = 0.0
    for i in range(n):
        v = max(abs(s.px[i]), abs(s.py[i]))
        if v > span and v < INF:
            span = v
    h = h * (1.0 + CELL_SLACK) + span * 1e-15
    if not h > 0.0:
        h = 1.0
    nf, x0, x1, y0, y1 = build_cells(s, h)
    every = nf < n
    least = s.least
    for i in range(n):
        least[i] = INF
    quiet = True
    lo = INF
    nv = 0
    pos = 0
    same = s.viol_n[0] >= 0
    at = rows.near_off[row] if rec else 0
    for a in range(n):
        k = _partners(m, s, a, thr, every)
        nv, pos, same = _viol_step(s, a, k, nv, pos, same)
        if rec:
            at = _near_rows(s, a, k, m.near_c, rows, at)
    if rec:
        rows.near_off[row + 1] = at
    for i in range(n):
        c = least[i]
        if c != c:
            quiet = False
        elif c < lo:
            lo = c
    if not every and (rec or not (mins0 < INF or lo <= bound)):
        least_rings(m, s, h, bound, (x0, x1, y0, y1))
        lo = INF
        for i in range(n):
            if least[i] < lo:
                lo = least[i]
    if rec:
        for i in range(n):
            rows.least[row, i] = least[i]
    if pos != s.viol_n[0]:
        same = False
    if nv <= s.viol_new.shape[0]:
        for p in range(nv):
            s.viol_key[p] = s.viol_new[p]
        s.viol_n[0] = nv
    else:
        s.viol_n[0] = -1
        same = False
    return quiet and same, lo


@_jit_inline
def _scan_obstacles(m: MonitorArrays, s: State, rec: bool, co: Any) -> tuple[bool, float]:
    """(Agent, obstacle) pairs: (no change to the violated set, no NaN; the least c)."""
    px = s.px
    py = s.py
    viol = s.viol_obstacles
    ob_a = m.ob_a
    ob_px = m.ob_px
    ob_py = m.ob_py
    ob_dd = m.ob_dd
    quiet = True
    lo = INF
    for p in range(ob_a.shape[0]):
        a = ob_a[p]
        dx = px[a] - ob_px[p]
        dy = py[a] - ob_py[p]
        c = 1.0 * (dx * dx + dy * dy - ob_dd[p])
        if rec:
            co[p] = c
        neg = not c >= 0.0
        if c != c:
            quiet = False
        elif c < lo:
            lo = c
        if neg != viol[p]:
            quiet = False
            viol[p] = neg
    return quiet, lo


@_jit_inline
def _scan_region(m: MonitorArrays, s: State, rec: bool, cr: Any) -> tuple[bool, float]:
    """Each agent's disc O (checked where it encodes proximity), as :func:`_scan_obstacles`."""
    px = s.px
    py = s.py
    viol = s.viol_region
    rg_px = m.rg_px
    rg_py = m.rg_py
    rg_dd = m.rg_dd
    proximity = m.proximity
    quiet = True
    lo = INF
    for a in range(px.shape[0]):
        dx = px[a] - rg_px
        dy = py[a] - rg_py
        c = -1.0 * (dx * dx + dy * dy - rg_dd[a])
        if rec:
            cr[a] = c
        if c != c:
            quiet = False
        if proximity[a]:
            neg = not c >= 0.0
            if c < lo:
                lo = c
            if neg != viol[a]:
                quiet = False
                viol[a] = neg
    return quiet, lo


@_jit_inline
def _scan_goals(law: LawArrays, m: MonitorArrays, s: State, stop_when_done: bool) -> bool:
    """No agent newly near its goal (nor, with stop_when_done, every agent near it)."""
    px = s.px
    py = s.py
    reached = s.reached
    gxs = law.gx
    gys = law.gy
    quiet = True
    near = 0
    lim = m.tol * NEAR
    lim2 = (lim * HOLD_MARGIN) * (lim * HOLD_MARGIN) if lim > 1e-150 else INF
    for a in range(px.shape[0]):
        ex = px[a] - gxs[a]
        ey = py[a] - gys[a]
        if ex * ex + ey * ey > lim2:  # far from the goal (or inf): no hypot needed
            continue
        err = hypot(ex, ey)
        if err <= lim:
            near += 1
            if not reached[a]:
                quiet = False
        elif err != err:
            quiet = False
    if stop_when_done and near == px.shape[0]:
        quiet = False
    return quiet


@_jit_kernel
def scan(
    arrays: ScenarioArrays,
    s: State,
    stop_when_done: bool,
    rec: bool,
    rows: Rows,
    row: int,
) -> bool:
    """The monitor's numbers for this step (into row ``row`` of the buffers when ``rec``:
    each agent's least c over the others, the near agent pairs, and every (agent, obstacle)
    pair's and disc O's c); True when the step is quiet, and then its minima go into
    ``s.mins``.

    ``s.prev_up`` becomes ``s.up``; the violated constraints (``s.viol_n``, ``s.viol_key``:
    the agent pairs; ``s.viol_obstacles``, ``s.viol_region``: per (agent, obstacle), per
    agent's disc O) become those violated now: the monitor's violated set. A step that
    changes that set (a new violation: an event; a recovery: the set forgets it) is not
    quiet; one that keeps the same constraints violated is."""
    m = arrays.monitor
    q_a, lo_a = pairs(m, s, rec, rows, row)
    q_o, lo_o = _scan_obstacles(m, s, rec, rows.c_obstacles[row if rec else 0])
    q_r, lo_r = _scan_region(m, s, rec, rows.c_region[row if rec else 0])
    up = s.up
    prev_up = s.prev_up
    q_l = True
    for n in range(up.shape[0]):
        if up[n] != prev_up[n]:
            q_l = False
        prev_up[n] = up[n]
    q_g = _scan_goals(arrays.law, m, s, stop_when_done)
    quiet = q_a and q_o and q_r and q_l and q_g
    mins = s.mins
    if quiet:
        if lo_a < mins[0]:
            mins[0] = lo_a
        if lo_o < mins[1]:
            mins[1] = lo_o
        if lo_r < mins[2]:
            mins[2] = lo_r
    return quiet


# --- the safe law: agent.safe.SafeLaw after the paper's command ---------------------------------

#: agent.safe's status bits and constants
CLAMPED = 512
ESCAPING = 1024
CIRCULATING = 2048
ROOT_SHRINK = 1.0 - 1e-9
LOOKAHEAD = 0.25
SIDE_HYSTERESIS = 0.05
FLIP = 0.75 * math.pi
#: agent.safe._TURNS (the same expression): the escape's tries off its ideal direction
TURNS = tuple(
    sgn * k * math.pi / 8 for k in range(3) for sgn in ((1.0,) if k == 0 else (1.0, -1.0))
)


@_jit_inline
def _sf_wrap(a: float) -> float:
    """agent.safe._wrap (no -pi to pi turn, unlike :func:`_wrap`)."""
    w: float = np.fmod(a + math.pi, 2.0 * math.pi)
    if w < 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@_jit_inline
def _chord(theta: float, omega: float, dt: float) -> tuple[float, float]:
    """agent.safe.chord."""
    sv, cv = _arc(omega * dt)
    ct = math.cos(theta)
    st = math.sin(theta)
    return dt * (ct * sv - st * cv), dt * (st * sv + ct * cv)


@_jit_inline
def _first_root(a: float, b: float, c: float) -> float:
    """agent.safe.first_root."""
    disc = b * b - 4.0 * a * c
    if disc < 0.0:
        return INF
    den = -b + math.sqrt(disc)
    if den <= 0.0:
        return INF
    return 2.0 * c / den


@_jit_inline
def _static_limit(
    x: float, y: float, gx: float, gy: float, px: float, py: float, d: float, sg: float,
    gamma: float, margin: float,
) -> float:  # fmt: skip
    """agent.safe.static_limit."""
    rx = x - px
    ry = y - py
    aa = gx * gx + gy * gy
    b = 2.0 * (rx * gx + ry * gy)
    if sg > 0:
        dm = d + margin
        ct = rx * rx + ry * ry - dm * dm
        if ct > 0.0:
            return _first_root(aa, b, gamma * ct)
        return INF if b >= 0.0 else 0.0
    dm = d - margin
    if dm < 0.0:
        dm = 0.0
    ct = dm * dm - (rx * rx + ry * ry)
    if ct > 0.0:
        return _first_root(-aa, -b, gamma * ct)
    if b < 0.0:
        return (-b / aa) * ROOT_SHRINK if aa > 0.0 else INF
    return 0.0


@_jit_inline
def _pair_limit(
    x: float, y: float, gx: float, gy: float, nx: float, ny: float, d: float, gamma: float,
    margin: float,
) -> float:  # fmt: skip
    """agent.safe.pair_limit."""
    rx = x - nx
    ry = y - ny
    e = rx * gx + ry * gy
    if e >= 0.0:
        return INF
    dm = d + margin
    ct = rx * rx + ry * ry - dm * dm
    if ct <= 0.0:
        return 0.0
    return gamma * ct / (-4.0 * e)


@_jit_inline
def _slide(
    x: float, y: float, ex: float, ey: float, px: float, py: float, d: float, sg: float
) -> tuple[float, float]:
    """agent.safe._slide."""
    rx = x - px
    ry = y - py
    dist = hypot(rx, ry)
    if dist <= 0.0 or abs(dist - d) > LOOKAHEAD:
        return ex, ey
    nx = sg * rx / dist
    ny = sg * ry / dist
    into = ex * nx + ey * ny
    if into >= 0.0:
        return ex, ey
    sx = ex - into * nx
    sy = ey - into * ny
    if sx != 0.0 or sy != 0.0:
        return sx, sy
    return ex, ey


@_jit_inline
def _sf_limit(
    i: int, x: float, y: float, theta: float, omega: float, rev: bool, law: LawArrays,
    sa: SafeArrays, s: State,
) -> float:  # fmt: skip
    """SafeLaw.limit: the clamp's largest speed (with ``rev``, of a u < 0)."""
    gx, gy = _chord(theta, omega, sa.dt)
    if rev:
        gx = -gx
        gy = -gy
    lim = INF
    for c in range(law.st_off[i], law.st_off[i + 1]):
        v = _static_limit(
            x, y, gx, gy, law.st_px[c], law.st_py[c], sa.st_d[c], law.st_s[c], sa.gamma,
            sa.margin,
        )  # fmt: skip
        if v < lim:
            lim = v
    far = sa.margin + sa.one_way_margin
    for n in range(law.ln_off[i], law.ln_off[i + 1]):
        if not s.use[n]:
            continue
        nx = s.hx[n]
        ny = s.hy[n]
        if not (math.isfinite(nx) and math.isfinite(ny)):
            continue
        d = sa.ln_d[n]
        if sa.ln_mutual[n]:
            v = _pair_limit(x, y, gx, gy, nx, ny, d, sa.gamma, sa.margin)
        elif not s.sf_threat[n]:
            v = _static_limit(x, y, gx, gy, nx, ny, d, 1.0, sa.gamma, far)
        else:
            continue
        if v < lim:
            lim = v
    return lim


@_jit_inline
def _sf_velocity(t: float, dt: float, n: int, s: State) -> tuple[bool, float, float]:
    """SafeLaw._velocity of the neighbour over link n (used now): its velocity from its
    successive positions, if it has one yet."""
    age = s.ln_age[n] * dt
    ts = t - age
    nx = s.hx[n]
    ny = s.hy[n]
    if not s.sf_tr_has[n]:
        s.sf_tr_has[n] = True
        s.sf_tr_t[n] = ts
        s.sf_tr_x[n] = nx
        s.sf_tr_y[n] = ny
        s.sf_tr_vx[n] = math.nan
        s.sf_tr_vy[n] = math.nan
        return False, 0.0, 0.0
    vx = s.sf_tr_vx[n]
    vy = s.sf_tr_vy[n]
    pt = s.sf_tr_t[n]
    if ts > pt:
        vx = (nx - s.sf_tr_x[n]) / (ts - pt)
        vy = (ny - s.sf_tr_y[n]) / (ts - pt)
        s.sf_tr_t[n] = ts
        s.sf_tr_x[n] = nx
        s.sf_tr_y[n] = ny
        s.sf_tr_vx[n] = vx
        s.sf_tr_vy[n] = vy
    if math.isnan(vx):
        return False, 0.0, 0.0
    return True, vx, vy


@_jit_inline
def _sf_threat(
    i: int, t: float, x: float, y: float, law: LawArrays, sa: SafeArrays, s: State
) -> tuple[bool, float, float]:
    """SafeLaw._threat: the escape direction from the closing one-way neighbours."""
    lo = law.ln_off[i]
    hi = law.ln_off[i + 1]
    ex = 0.0
    ey = 0.0
    found = False
    for n in range(lo, hi):
        s.sf_threat[n] = False
    for n in range(lo, hi):
        if not s.use[n] or sa.ln_mutual[n]:
            continue
        ok, vx, vy = _sf_velocity(t, sa.dt, n, s)
        if not ok:
            continue
        rx = x - s.hx[n]
        ry = y - s.hy[n]
        dist = hypot(rx, ry)
        if dist <= 0.0:
            continue
        ux = rx / dist
        uy = ry / dist
        closing = vx * ux + vy * uy
        touch = sa.ln_d[n]
        gap = dist - touch
        if closing <= sa.closing_speed or gap > sa.escape_zone or gap > closing * sa.escape_time:
            continue
        sp = hypot(vx, vy)
        wx = vx / sp
        wy = vy / sp
        cross = wx * ry - wy * rx
        if abs(cross) > touch + sa.escape_miss:
            continue
        side = s.sf_side[n]
        if side * cross < -SIDE_HYSTERESIS or side == 0.0:
            side = 1.0 if cross >= 0.0 else -1.0
        s.sf_side[n] = side
        s.sf_threat[n] = True
        ex += ux - side * wy
        ey += uy + side * wx
        found = True
    if not found or (ex == 0.0 and ey == 0.0):
        return False, 0.0, 0.0
    hx, hy = _sf_free_way(i, x, y, ex, ey, law, sa, s)
    return True, hx, hy


@_jit_inline
def _sf_free_way(
    i: int, x: float, y: float, ex: float, ey: float, law: LawArrays, sa: SafeArrays, s: State
) -> tuple[float, float]:
    """SafeLaw._free_way."""
    m = sa.margin
    s0 = law.st_off[i]
    s1 = law.st_off[i + 1]
    lo = law.ln_off[i]
    hi = law.ln_off[i + 1]
    for c in range(s0, s1):
        ex, ey = _slide(x, y, ex, ey, law.st_px[c], law.st_py[c], sa.st_d[c], law.st_s[c])
    for n in range(lo, hi):
        if s.use[n] and not s.sf_threat[n]:
            ex, ey = _slide(x, y, ex, ey, s.hx[n], s.hy[n], sa.ln_d[n], 1.0)
    base = math.atan2(ey, ex)
    for q in range(len(TURNS)):
        a = base + TURNS[q]
        qx = x + LOOKAHEAD * math.cos(a)
        qy = y + LOOKAHEAD * math.sin(a)
        clear = True
        for c in range(s0, s1):
            ddx = qx - law.st_px[c]
            ddy = qy - law.st_py[c]
            r2 = ddx * ddx + ddy * ddy
            d = sa.st_d[c]
            sg = law.st_s[c]
            if sg > 0:
                lim = d + m
                if r2 < lim * lim:
                    clear = False
                    break
            elif sg < 0:
                lim = d - m
                if r2 > lim * lim:
                    clear = False
                    break
        if clear:
            for n in range(lo, hi):
                if not s.use[n]:
                    continue
                ddx = qx - s.hx[n]
                ddy = qy - s.hy[n]
                lim = sa.ln_d[n] + m
                if ddx * ddx + ddy * ddy < lim * lim:
                    clear = False
                    break
        if clear:
            return math.cos(a), math.sin(a)
    return ex, ey


@_jit_inline
def _sf_circulate(
    i: int, x: float, y: float, law: LawArrays, sa: SafeArrays, s: State
) -> tuple[bool, float, float]:
    """SafeLaw._circulate around the nearest obstacle or neighbour used."""
    if not s.sf_c_has[i]:
        found = False
        bg = 0.0
        bx = 0.0
        by = 0.0
        for c in range(law.st_off[i], law.st_off[i + 1]):
            if law.st_s[c] > 0:
                gap = hypot(x - law.st_px[c], y - law.st_py[c]) - sa.st_d[c]
                if not found or gap < bg:
                    found = True
                    bg = gap
                    bx = law.st_px[c]
                    by = law.st_py[c]
        for n in range(law.ln_off[i], law.ln_off[i + 1]):
            if s.use[n]:
                gap = hypot(x - s.hx[n], y - s.hy[n]) - sa.ln_d[n]
                if not found or gap < bg:
                    found = True
                    bg = gap
                    bx = s.hx[n]
                    by = s.hy[n]
        if not found:
            return False, 0.0, 0.0
        s.sf_c_has[i] = True
        s.sf_c_x[i] = bx
        s.sf_c_y[i] = by
        nx = x - bx
        ny = y - by
        s.sf_c_side[i] = 1.0 if (-ny) * (law.gx[i] - x) + nx * (law.gy[i] - y) >= 0.0 else -1.0
    nx = x - s.sf_c_x[i]
    ny = y - s.sf_c_y[i]
    nn = hypot(nx, ny)
    if nn <= 0.0:
        return False, 0.0, 0.0
    nx = nx / nn
    ny = ny / nn
    sd = s.sf_c_side[i]
    return True, -sd * ny + 0.2 * nx, sd * nx + 0.2 * ny


@_jit_inline
def _sf_heading(
    i: int, t: float, x: float, y: float, law: LawArrays, sa: SafeArrays, s: State, st: int
) -> tuple[bool, float, float, int]:
    """SafeLaw.step's escape and stall recovery: a heading to take (if any), and the status."""
    lo = law.ln_off[i]
    hi = law.ln_off[i + 1]
    e = hypot(x - law.gx[i], y - law.gy[i])
    has = False
    hx = 0.0
    hy = 0.0
    one_way = False
    for n in range(lo, hi):
        if s.use[n] and not sa.ln_mutual[n]:
            one_way = True
    if sa.escape and one_way:
        has, hx, hy = _sf_threat(i, t, x, y, law, sa, s)
        if has:
            s.sf_e_until[i] = t + sa.escape_hold
            s.sf_e_x[i] = hx
            s.sf_e_y[i] = hy
        elif t < s.sf_e_until[i]:
            has = True
            hx = s.sf_e_x[i]
            hy = s.sf_e_y[i]
        if has:
            st |= ESCAPING
    if not has:
        s.sf_reverse[i] = -1
        for n in range(lo, hi):
            s.sf_side[n] = 0.0
            s.sf_threat[n] = False
    if sa.stall:
        if has:
            s.sf_p_t[i] = t
            s.sf_p_e[i] = e
        elif t < s.sf_c_until[i]:
            has, hx, hy = _sf_circulate(i, x, y, law, sa, s)
            if has:
                st |= CIRCULATING
        elif _sf_stalled(i, t, e, sa, s):
            s.sf_c_until[i] = t + sa.circulate_time
            s.sf_c_has[i] = False
            s.sf_p_t[i] = s.sf_c_until[i]
            s.sf_p_e[i] = e
            has, hx, hy = _sf_circulate(i, x, y, law, sa, s)
            if has:
                st |= CIRCULATING
    return has, hx, hy, st


@_jit_inline
def _sf_stalled(i: int, t: float, e: float, sa: SafeArrays, s: State) -> bool:
    """SafeLaw._stalled (no progress yet: p_t is NaN)."""
    pt = s.sf_p_t[i]
    if math.isnan(pt) or e < s.sf_p_e[i] - sa.stall_progress:
        s.sf_p_t[i] = t
        s.sf_p_e[i] = e
        return False
    return t - pt >= sa.stall_time and e > sa.stall_progress


@_jit_kernel
def safe_commands(t: float, law: LawArrays, sa: SafeArrays, s: State, cphi: Any, cst: Any) -> None:
    """SafeLaw.step of every agent that runs it (``sa.on``), after :func:`commands` has
    written its paper command: the escape, stall recovery and clamp, in its order, on its
    state (``s.sf_*``)."""
    for i in range(s.px.shape[0]):
        if not sa.on[i] or s.off[i]:
            continue
        x = s.px[i]
        y = s.py[i]
        theta = s.pth[i]
        u = s.cu[i]
        omega = s.com[i]
        st = cst[i]
        has, hx, hy, st = _sf_heading(i, t, x, y, law, sa, s, st)
        if has:
            phi = math.atan2(hy, hx)
            cphi[i] = phi
            err = _sf_wrap(theta - phi)
            if st & ESCAPING:
                rv = s.sf_reverse[i]
                if rv < 0 or abs(_sf_wrap(err - math.pi) if rv == 1 else err) > FLIP:
                    rv = 1 if abs(err) > 0.5 * math.pi else 0
                    s.sf_reverse[i] = rv
                if rv == 1:
                    err = _sf_wrap(err - math.pi)
                    u = -sa.k[i] * math.cos(err)
                else:
                    u = sa.k[i] * math.cos(err)
            omega = -sa.lam[i] * err
        if sa.clamp:
            if u >= 0.0:
                lim = _sf_limit(i, x, y, theta, omega, False, law, sa, s)
                if lim < u:
                    u = 0.0 if lim < 0.0 else lim
                    st |= CLAMPED
            else:
                lim = _sf_limit(i, x, y, theta, omega, True, law, sa, s)
                if lim < -u:
                    u = -(0.0 if lim < 0.0 else lim)
                    st |= CLAMPED
        s.cu[i] = u
        s.com[i] = omega
        cst[i] = st


# --- the CBF-QP law: agent.cbf_qp.CbfQpLaw in place of the paper's command ---------------------

#: agent.cbf_qp's status bits and constants
CBF_BAD_INPUT = 16
CBF_ACTIVE = 128
CBF_INFEASIBLE = 256
CBF_SCALAR_ROWS = 64
FEAS_TOL = 1e-9


@_jit_inline
def _cq_meets(ax: Any, ay: Any, b: Any, m: int, x: float, y: float) -> bool:
    """agent.cbf_qp._meets over the first m rows."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    for r in range(m):
        px = ax[r] * x
        py = ay[r] * y
        if px + py - b[r] > FEAS_TOL * (1.0 + abs(b[r]) + abs(px) + abs(py)):
            return False
    return True


@_jit_inline
def cq_project(ax: Any, ay: Any, b: Any, m: int, nx: float, ny: float) -> tuple[bool, float, float]:
    """agent.cbf_qp.project over the first m rows: (found, x, y)."""
    if _cq_meets(ax, ay, b, m, nx, ny):
        return True, nx, ny
    for i in range(m):
        a2 = ax[i] * ax[i] + ay[i] * ay[i]
        px = ax[i] * nx
        py = ay[i] * ny
        over = px + py - b[i]
        if a2 > 0.0 and over > FEAS_TOL * (1.0 + abs(b[i]) + abs(px) + abs(py)):
            f = over / a2
            x = nx - f * ax[i]
            y = ny - f * ay[i]
            if _cq_meets(ax, ay, b, m, x, y):
                return True, x, y
    for i in range(m):
        for j in range(i + 1, m):
            det = ax[i] * ay[j] - ay[i] * ax[j]
            if det == 0.0:
                continue
            x = (b[i] * ay[j] - b[j] * ay[i]) / det
            y = (ax[i] * b[j] - ax[j] * b[i]) / det
            rx = nx - x
            ry = ny - y
            li = (rx * ay[j] - ry * ax[j]) / det
            lj = (ax[i] * ry - ay[i] * rx) / det
            least = -FEAS_TOL * (abs(li) + abs(lj))
            if li < least or lj < least:
                continue
            if _cq_meets(ax, ay, b, m, x, y):
                return True, x, y
    return False, 0.0, 0.0


@_jit
def cq_project_call(ax: Any, ay: Any, b: Any, nx: float, ny: float) -> tuple[bool, float, float]:
    """:func:`cq_project` of whole arrays (for tests: the kernel's against the scalar's)."""
    return cq_project(ax, ay, b, b.shape[0], nx, ny)


@_jit_inline
def _cq_velocity(
    n: int, x: float, y: float, ts: float, cq: CbfArrays, s: State
) -> tuple[float, float]:
    """CbfQpLaw._velocity of the neighbour over link n."""
    if not s.cq_has[n]:
        s.cq_has[n] = True
        s.cq_x[n] = x
        s.cq_y[n] = y
        s.cq_t[n] = ts
        s.cq_vx[n] = 0.0
        s.cq_vy[n] = 0.0
        return 0.0, 0.0
    gap = ts - s.cq_t[n]
    if gap >= cq.window:
        s.cq_vx[n] = (x - s.cq_x[n]) / gap
        s.cq_vy[n] = (y - s.cq_y[n]) / gap
        s.cq_x[n] = x
        s.cq_y[n] = y
        s.cq_t[n] = ts
    return s.cq_vx[n], s.cq_vy[n]


@_jit_inline
def _cq_rows(
    i: int, t: float, px: float, py: float, law: LawArrays, cq: CbfArrays, s: State
) -> tuple[int, int, bool]:
    """Agent i's rows ``ax vx + ay vy <= b`` into ``s.cq_scr`` (0: ax, 1: ay, 2: b; the static
    circles first, then the neighbours used whose positions are finite, in hearing order), as
    CbfQpLaw._rows makes them: the number of rows, the status (BAD_INPUT for a neighbour
    left out) and whether a deaf neighbour is among them (its velocity term in b)."""
    scr = s.cq_scr
    gain = cq.gain
    m = 0
    for c in range(law.st_off[i], law.st_off[i + 1]):
        sg = cq.st_sg[c]
        dx = px - law.st_px[c]
        dy = py - law.st_py[c]
        h = sg * (dx * dx + dy * dy - cq.st_dd[c])
        m2sg = -2.0 * sg
        scr[0, m] = m2sg * dx
        scr[1, m] = m2sg * dy
        scr[2, m] = (1.0 * gain) * (h * h * h)
        m += 1
    status = 0
    deaf = False
    for n in range(law.ln_off[i], law.ln_off[i + 1]):
        if not s.use[n]:
            continue
        if not (math.isfinite(s.hx[n]) and math.isfinite(s.hy[n])):
            status = CBF_BAD_INPUT
            continue
        if cq.ln_deaf[n]:
            deaf = True
    for n in range(law.ln_off[i], law.ln_off[i + 1]):
        if not s.use[n] or not (math.isfinite(s.hx[n]) and math.isfinite(s.hy[n])):
            continue
        cx = s.hx[n]
        cy = s.hy[n]
        dx = px - cx
        dy = py - cy
        h = 1.0 * (dx * dx + dy * dy - cq.ln_dd[n])
        scr[0, m] = -2.0 * dx
        scr[1, m] = -2.0 * dy
        b = (cq.ln_share[n] * gain) * (h * h * h)
        if deaf:
            w = 0.0
            if cq.ln_deaf[n]:
                age = s.ln_age[n] * cq.dt
                wx, wy = _cq_velocity(n, cx, cy, t - age, cq, s)
                if wx != 0.0 or wy != 0.0:
                    w = -2.0 * ((px - cx) * wx + (py - cy) * wy)
            b += w
        scr[2, m] = b
        m += 1
    return m, status, deaf


@_jit_inline
def _cq_solve(
    m: int, k: float, vx: float, vy: float, c: float, sn: float, s: State
) -> tuple[bool, float, float]:
    """CbfQpLaw._solve of the m rows in ``s.cq_scr``: the rows the box cannot imply, the box
    and |u| <= k (rows 3-5 of the scratch), then :func:`cq_project`."""
    scr = s.cq_scr
    q = 0
    for r in range(m):
        xa = scr[0, r]
        ya = scr[1, r]
        bb = scr[2, r]
        if (abs(xa) + abs(ya)) * k > bb:
            scr[3, q] = xa
            scr[4, q] = ya
            scr[5, q] = bb
            q += 1
    bx = (1.0, 0.0, -1.0, 0.0, c, -c)
    by = (0.0, 1.0, 0.0, -1.0, sn, -sn)
    for r in range(6):
        scr[3, q] = bx[r]
        scr[4, q] = by[r]
        scr[5, q] = k
        q += 1
    for r in range(q):
        if not (math.isfinite(scr[3, r]) and math.isfinite(scr[4, r]) and math.isfinite(scr[5, r])):
            return False, 0.0, 0.0
    ok, sx, sy = cq_project(scr[3], scr[4], scr[5], q, vx, vy)
    if not ok:
        return False, 0.0, 0.0
    sx = -k if -k > sx else sx  # min(max(sx, -k), k), in that order
    sx = k if k < sx else sx
    sy = -k if -k > sy else sy
    sy = k if k < sy else sy
    return True, sx, sy


@_jit_kernel
def cbf_commands(
    t: float, law: LawArrays, cq: CbfArrays, s: State, cv: Any, cphi: Any, cst: Any
) -> None:
    """CbfQpLaw.step of every agent that runs it (``cq.on``), in place of the paper command
    :func:`commands` wrote for it."""
    for i in range(s.px.shape[0]):
        if not cq.on[i] or s.off[i]:
            continue
        x = s.px[i]
        y = s.py[i]
        theta = s.pth[i]
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta)):
            s.cu[i] = 0.0
            s.com[i] = 0.0
            cv[i] = 0.0
            cphi[i] = 0.0
            cst[i] = CBF_BAD_INPUT | CBF_INFEASIBLE
            continue
        k = law.k[i]
        ell = cq.ell
        c = math.cos(theta)
        sn = math.sin(theta)
        px = x + ell * c
        py = y + ell * sn
        ex = law.gx[i] - x
        ey = law.gy[i] - y
        dist = hypot(ex, ey)
        vx = 0.0
        vy = 0.0
        if dist > 0.0:
            speed = k * math.tanh(dist) / dist
            vx = speed * ex
            vy = speed * ey
        m, status, _deaf = _cq_rows(i, t, px, py, law, cq, s)
        scr = s.cq_scr
        met = True
        for r in range(m):
            lhs = scr[0, r] * vx + scr[1, r] * vy
            if m <= CBF_SCALAR_ROWS:
                if lhs > scr[2, r]:
                    met = False
                    break
            elif not (lhs <= scr[2, r]):
                met = False
                break
        if not met:
            ok, vx, vy = _cq_solve(m, k, vx, vy, c, sn, s)
            if not ok:
                s.cu[i] = 0.0
                s.com[i] = 0.0
                cv[i] = dist
                cphi[i] = theta
                cst[i] = status | CBF_INFEASIBLE
                continue
            status |= CBF_ACTIVE
        u = c * vx + sn * vy
        u = -k if -k > u else u
        u = k if k < u else u
        s.cu[i] = u
        s.com[i] = (c * vy - sn * vx) / ell
        cv[i] = dist
        cphi[i] = math.atan2(vy, vx) if (vx != 0.0 or vy != 0.0) else theta
        cst[i] = status


# --- the loop ---------------------------------------------------------------------------------


def _run(
    k0: int,
    last: int,
    resume: bool,
    chunk: int,
    stop_when_done: bool,
    rec: bool,
    arrays: ScenarioArrays,
    s: State,
    rs: RadioState,
    rows: Rows,
) -> tuple[int, int, int]:
    """Steps from ``k0`` (``resume``: step k0 was computed and handled, move on first).

    Returns ``(code, k, rows)``: rows of the buffers filled (when ``rec``; else row 0
    holds the last step computed), and EVENT with ``k`` the step not quiet (or the last
    step), or BATCH with ``k`` the next step to compute."""
    dt = arrays.dt
    radio = arrays.radio
    k = k0
    if resume:
        advance(s, dt)
        k += 1
    # 0, typed int64: a literal 0 would have numba compile scan and pairs twice, for
    # Literal[int](0) and for int64 (13 s more of a cold compile)
    row = k0 - k0
    done = 0
    while True:
        msgs, draws, txs = room(radio, rs)
        if radio.noise > 0.0 and s.npos[0] + draws > s.nbuf.shape[0]:
            return BATCH, k, row  # the driver refills the noise buffer
        if radio.model and s.pd_len[0] + msgs > s.pd_k.shape[0]:
            return BATCH, k, row  # the driver makes room for more messages in flight
        if txs > rs.tx_sender.shape[0]:
            return BATCH, k, row  # the driver makes room for more broadcasts on the air
        if k >= s.epoch[1]:
            return BATCH, k, row  # a fault starts or ends at k: the driver sets s.off, s.cut
        if k >= s.tr_next[0]:
            return BATCH, k, row  # a traced link changes at k: the driver sets its values
        t = k * dt
        if radio.model or radio.faults:
            transmit(k, dt, radio, s, rs)
        else:
            sense(radio, s)
        remember(t, dt, radio, s, rows.age[row])
        commands(t, arrays.law, s, rows.V[row], rows.phi[row], rows.status[row])
        if arrays.safe.some:
            safe_commands(t, arrays.law, arrays.safe, s, rows.phi[row], rows.status[row])
        if arrays.cbf.some:
            cbf_commands(t, arrays.law, arrays.cbf, s, rows.V[row], rows.phi[row], rows.status[row])
        rows.u[row, :] = s.cu
        rows.omega[row, :] = s.com
        rows.x[row, :] = s.px
        rows.y[row, :] = s.py
        rows.theta[row, :] = s.pth
        rows.up[row, :] = s.up
        rows.use[row, :] = s.use
        quiet = scan(arrays, s, stop_when_done, rec, rows, row)
        if (radio.model or radio.faults or radio.skewed) and not links_quiet(t, radio, s):
            quiet = False
        if k == s.epoch[0]:
            quiet = False  # a fault starts or ends: the monitor's events
        if rec and rows.near_off[row + 1] > rows.near_a.shape[0]:
            quiet = False  # the near pairs' buffers are too short: the driver makes them longer
        if not quiet or k >= last:
            return EVENT, k, row + 1
        advance(s, dt)
        k += 1
        done += 1
        if rec:
            row += 1
            if row == rows.x.shape[0]:
                return BATCH, k, row
        if done >= chunk:
            return BATCH, k, row


def rebind(fn: Any, name: str | None = None, **names: Any) -> Any:
    """The plain-Python ``fn`` with some of the globals it calls replaced (and, given
    ``name``, named so): the same loop around other steps (see :data:`run_par`, and
    :mod:`fleet.fast.vector`). A compiled copy must have its own name: numba's cache tells
    functions apart by name and line, not by how they were compiled."""
    py = getattr(fn, "py_func", fn)
    code = py.__code__
    if name is not None:
        code = code.replace(co_name=name, co_qualname=name)
    out = types.FunctionType(code, {**py.__globals__, **names}, name or py.__name__)
    out.__module__ = py.__module__
    return out


#: :func:`command` as a call of its own, for the threaded loop: numba (0.68) loses the writes
#: an inlined body makes through a named tuple's arrays inside a prange loop (``s.cu[i] = u``
#: stays unwritten); in a function it calls, they are kept
_command_call = _jit_kernel(rebind(command, "command_call"))
#: the commands across threads: :func:`commands`' body, compiled in parallel (its own name),
#: calling :func:`command` (not inlining it)
commands_par = _jit_par(rebind(commands, "commands_par", command=_command_call))
#: the commands one agent after the other
commands = _jit_kernel(commands)


@_jit_kernel
def _no_transmit(k: int, dt: float, radio: RadioArrays, s: State, rs: RadioState) -> None:
    """:func:`transmit` in the loop of a scenario with neither the link model nor faults
    (never called there)."""


@_jit_kernel
def _no_links_quiet(t: float, radio: RadioArrays, s: State) -> bool:
    """:func:`links_quiet` in the same loop (never called there)."""
    return True


@_jit_kernel
def _no_safe(t: float, law: LawArrays, sa: SafeArrays, s: State, cphi: Any, cst: Any) -> None:
    """:func:`safe_commands` in the loop of a scenario where no agent runs it."""


@_jit_kernel
def _no_cbf(
    t: float, law: LawArrays, cq: CbfArrays, s: State, cv: Any, cphi: Any, cst: Any
) -> None:
    """:func:`cbf_commands` in the loop of a scenario where no agent runs it."""


#: the paper's law over the perfect radio: the loop without the link model, faults and the
#: other laws (stubs in their place), so that it compiles without them (the kernels compile
#: on first use, each loop whole: a loop with less in it compiles sooner)
_PAPER_ONLY = dict(
    transmit=_no_transmit, links_quiet=_no_links_quiet, safe_commands=_no_safe,
    cbf_commands=_no_cbf,
)  # fmt: skip
#: the loop with every step compiled, no Python between steps (the paper's law, perfect radio)
run = _jit(rebind(_run, "run", **_PAPER_ONLY))
#: the same loop with the commands across threads (compiled, and cached, on first use)
run_par = _jit(rebind(_run, "run_par", commands=commands_par, **_PAPER_ONLY))


@_jit_kernel
def _no_air(k: int, dt: float, radio: RadioArrays, s: State, rs: RadioState, fl: int) -> int:
    """:func:`_transmit_air` in the loop of a scenario without the air (never called there)."""
    return fl


#: :func:`transmit` without the air (a stub in its place): the air's steps add about as much
#: compile time as the rest of the radio, so a loop has them only when a scenario needs them
transmit_links = _jit_kernel(rebind(transmit, "transmit_links", _transmit_air=_no_air))
#: the loop with everything but the air: the link model, the rest of the medium, faults,
#: traces, skewed clocks, every built-in law
run_all = _jit(rebind(_run, "run_all", transmit=transmit_links))
#: the same with the commands across threads
run_all_par = _jit(rebind(_run, "run_all_par", commands=commands_par, transmit=transmit_links))
#: the loop with everything, the air too (its commands one agent after the other, threads
#: asked for or not: one loop less to compile)
run_air = _jit(rebind(_run, "run_air"))


def loop_for(arrays: ScenarioArrays, parallel: bool) -> Any:
    """The compiled loop a scenario needs: :data:`run` or :data:`run_all` (threaded or not),
    or :data:`run_air`."""
    radio = arrays.radio
    everything = radio.model or radio.faults or radio.skewed or arrays.safe.some or arrays.cbf.some
    if radio.air:
        return run_air
    if everything:
        return run_all_par if parallel else run_all
    return run_par if parallel else run


__all__ = [
    "BATCH", "EVENT", "HAVE_NUMBA", "loop_for", "rebind", "run", "run_air",
    "run_all", "run_all_par", "run_par",
]  # fmt: skip
