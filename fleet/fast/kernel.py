"""The fast engine's loop kernel: whole steps of a run (sense, control, monitor, move) in loops
over flat arrays, compiled by numba when it is installed (``pip install -e '.[fast]'``).

Each function repeats, operation for operation, the scalar code it stands for, so that both
make the same floats from the same inputs:

  :func:`lbf`         agent.lbf.lbf_eval (every case: blocked goal, overshoot, saturation,
                      a float error turned into SATURATED as PaperLaw.step does)
  :func:`command`     agent.lbf.PaperLaw.step, every phi-dot method
  :func:`phi_dot_analytic`  its _analytic_phi_dot (lbf_eval on agent.dual numbers)
  :func:`sense`       fleet.core.geometry.RangeFilter.up, and WorldModel.sense's noise
  :func:`remember`    agent.memory.NeighbourMemory (with the perfect radio), and the
                      monitor's and the radio's per-link counts
  :func:`scan`        the numbers fleet.supervisor.monitor.Monitor.observe computes, and
                      whether the step is *quiet*: one where observe would emit no event
  :func:`hypot`       CPython's math.hypot (libm's differs in the last bit now and then)
  :func:`advance`     world.kinematics.step_all (its scalar loop)

:func:`run` steps until a step that is not quiet (the driver then gives that step to the real
Monitor), a full record batch, or the last step; :data:`run_par` is the same loop with the
commands across threads. Compiled without fast-math, on the C library's log, pow, tanh,
atan2, sin and cos, as CPython's math: the records of both engines are the same bit for bit.
Without numba these are plain Python functions (correct, slow); the driver then uses the
numpy steps of :mod:`fleet.fast.vector` inside the same loop.
"""

from __future__ import annotations

import importlib
import math
import types
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

# status flags, as agent.lbf
HOLD = 1
BLOCKED = 2
OVERSHOOT = 4
SATURATED = 8
BAD = 16

# what run() stopped at
EVENT = 1  # a step that is not quiet, or the last one: computed, not yet moved on from
BATCH = 2  # the record buffer is full or the chunk of steps is done: the next step is k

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
    """Compiled into its callers (numba IR inlining): no call, and no reference counting of
    the dozens of arrays a per-agent function takes, which costs more than its arithmetic."""
    if numba is None:
        return fn
    out: Fn = numba.njit(cache=True, error_model="numpy", nogil=True, inline="always")(fn)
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


@_jit_inline
def lbf(
    i: int,
    x: float,
    y: float,
    gx: float,
    gy: float,
    hx: Any,
    hy: Any,
    use: Any,
    st_off: Any,
    st_px: Any,
    st_py: Any,
    st_dd: Any,
    st_s: Any,
    st_cg: Any,
    st_a: Any,
    st_b: Any,
    st_icg: Any,
    st_err: Any,
    ln_off: Any,
    ln_dd: Any,
    inverse: bool,
    dm1: float,
    e_scale: float,
    e_v: float,
    scr: Any,
) -> tuple[float, float, float, int, float, float]:
    """``(v, dv/dx, dv/dy, status, escx, escy)`` of agent ``i``, as lbf_eval makes them from
    its static circles and the neighbours it uses (``use``: per link, the memory's positions
    no older than the timeout, see :func:`remember`), at the positions last heard over each
    link (hx, hy: per link); scr: scratch rows 0-2."""
    status = 0
    escx = 0.0
    escy = 0.0
    err = False
    nt = 0
    ex = x - gx
    ey = y - gy
    for c in range(st_off[i], st_off[i + 1]):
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
        if st_cg[c] <= 0.0:
            status |= BLOCKED
            if inverse:
                b = 1.0 / cc
                if b <= 1.0:
                    continue
                rho = b - 1.0
                c2 = cc * cc
                if c2 == 0.0:
                    err = True
                    continue
                k = -1.0 / c2
            else:
                if cc >= 1.0:
                    continue
                if cc == 0.0:
                    err = True
                    continue
                rho = -math.log(cc)
                k = -1.0 / cc
            grx = k * gcx
            gry = k * gcy
        else:
            if st_err[c]:
                err = True
                continue
            a = st_a[c]
            b = st_b[c]
            if inverse:
                c2 = cc * cc
                if c2 == 0.0:
                    err = True
                    continue
                rho = 1.0 / cc - st_icg[c]
                k = -1.0 / c2
            else:
                q = cc / st_cg[c]
                if q == 0.0:
                    err = True
                    continue
                rho = -math.log(q)
                k = -1.0 / cc
            rho = rho - (a * ex + b * ey)
            grx = k * gcx - a
            gry = k * gcy - b
        scr[0, nt] = rho * rho
        scr[1, nt] = 2.0 * rho * grx
        scr[2, nt] = 2.0 * rho * gry
        nt += 1
    for n_ in range(ln_off[i], ln_off[i + 1]):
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
        if cg <= 0.0:
            status |= BLOCKED
            if inverse:
                b = 1.0 / cc
                if b <= 1.0:
                    continue
                rho = b - 1.0
                c2 = cc * cc
                if c2 == 0.0:
                    err = True
                    continue
                k = -1.0 / c2
            else:
                if cc >= 1.0:
                    continue
                if cc == 0.0:
                    err = True
                    continue
                rho = -math.log(cc)
                k = -1.0 / cc
            grx = k * gcx
            gry = k * gcy
        else:
            gcgx = 2.0 * qx
            gcgy = 2.0 * qy
            if inverse:
                c2 = cc * cc
                g2 = cg * cg
                if c2 == 0.0 or g2 == 0.0:
                    err = True
                    continue
                rho = 1.0 / cc - 1.0 / cg
                k = -1.0 / c2
                kg = -1.0 / g2
            else:
                q = cc / cg
                if q == 0.0:
                    err = True
                    continue
                rho = -math.log(q)
                k = -1.0 / cc
                kg = -1.0 / cg
            a = kg * gcgx
            b = kg * gcgy
            rho = rho - (a * ex + b * ey)
            grx = k * gcx - a
            gry = k * gcy - b
        scr[0, nt] = rho * rho
        scr[1, nt] = 2.0 * rho * grx
        scr[2, nt] = 2.0 * rho * gry
        nt += 1

    if err:  # lbf_eval raised: PaperLaw.step's defined answer
        return INF, 0.0, 0.0, SATURATED | 1024, 0.0, 0.0
    if status & OVERSHOOT:
        return INF, 0.0, 0.0, status, escx, escy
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


@_jit
def phi_dot_analytic(
    i: int,
    x: float,
    y: float,
    ux: float,
    uy: float,
    gx: float,
    gy: float,
    hx: Any,
    hy: Any,
    use: Any,
    nprev: tuple[Any, Any, Any],
    dt_prev: float,
    static: tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any, Any],
    links: tuple[Any, Any],
    inverse: bool,
    dm1: float,
    e_scale: float,
    scr: Any,
) -> float:
    """PaperLaw._analytic_phi_dot: lbf_eval on dual numbers (own velocity ux, uy;
    each neighbour's from its successive positions used), the operations and their order
    those of agent.dual.Dual, float and dual operands told apart as Python tells them; 0
    where the scalar one returns 0 or raises."""
    st_off, st_px, st_py, st_dd, st_s, st_cg, st_a, st_b, st_icg, st_err = static
    ln_off, ln_dd = links
    prev_hx, prev_hy, prev_has = nprev
    vr = scr[0]
    ve = scr[1]
    xr = scr[2]
    xe = scr[3]
    yr = scr[4]
    ye = scr[5]
    ex = x - gx
    ey = y - gy
    nt = 0
    for c in range(st_off[i], st_off[i + 1]):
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
        if cc <= 0.0:
            return 0.0  # overshoot: lbf_eval's answer has no derivative
        cg = st_cg[c]
        if cg <= 0.0:
            if inverse:
                b, be, ok = _rdiv(1.0, cc, cce)
                if not ok:
                    return 0.0
                if b <= 1.0:
                    continue
                rho = b - 1.0
                rhoe = be
                k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
            else:
                if cc >= 1.0:
                    continue
                rho = -math.log(cc)
                rhoe = -(cce / cc)
                k, ke, ok = _rdiv(-1.0, cc, cce)
            if not ok:
                return 0.0
            grx = k * gcx
            grxe = k * gcxe + ke * gcx
            gry = k * gcy
            grye = k * gcye + ke * gcy
        else:
            if st_err[c]:
                return 0.0
            if inverse:
                r1, r1e, ok = _rdiv(1.0, cc, cce)
                if not ok:
                    return 0.0
                rho = r1 - st_icg[c]
                rhoe = r1e
                k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
            else:
                q = cc / cg
                qe = cce / cg
                if q == 0.0:
                    return 0.0  # log(0): ValueError
                rho = -math.log(q)
                rhoe = -(qe / q)
                k, ke, ok = _rdiv(-1.0, cc, cce)
            if not ok:
                return 0.0
            a = st_a[c]
            b = st_b[c]
            rho = rho - (ex * a + ey * b)
            rhoe = rhoe - (ux * a + uy * b)
            grx = k * gcx - a
            grxe = k * gcxe + ke * gcx
            gry = k * gcy - b
            grye = k * gcye + ke * gcy
        vr[nt] = rho * rho
        ve[nt] = rho * rhoe + rhoe * rho
        r2 = rho * 2.0
        r2e = rhoe * 2.0
        xr[nt] = r2 * grx
        xe[nt] = r2 * grxe + r2e * grx
        yr[nt] = r2 * gry
        ye[nt] = r2 * grye + r2e * gry
        nt += 1
    for n_ in range(ln_off[i], ln_off[i + 1]):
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
        dd = ln_dd[n_]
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
            return 0.0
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
            if inverse:
                b, be, ok = _rdiv(1.0, cc, cce)
                if not ok:
                    return 0.0
                if b <= 1.0:
                    continue
                rho = b - 1.0
                rhoe = be
                k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
            else:
                if cc >= 1.0:
                    continue
                rho = -math.log(cc)
                rhoe = -(cce / cc)
                k, ke, ok = _rdiv(-1.0, cc, cce)
            if not ok:
                return 0.0
            grx = k * gcx
            grxe = k * gcxe + ke * gcx
            gry = k * gcy
            grye = k * gcye + ke * gcy
        else:
            gcgx = qx * 2.0
            gcgxe = qxe * 2.0
            gcgy = qy * 2.0
            gcgye = qye * 2.0
            if inverse:
                r1, r1e, ok = _rdiv(1.0, cc, cce)
                if not ok:
                    return 0.0
                r2_, r2e_, ok = _rdiv(1.0, cg, cge)
                if not ok:
                    return 0.0
                rho = r1 - r2_
                rhoe = r1e - r2e_
                k, ke, ok = _rdiv(-1.0, cc * cc, cc * cce + cce * cc)
                if not ok:
                    return 0.0
                kg, kge, ok = _rdiv(-1.0, cg * cg, cg * cge + cge * cg)
            else:
                g2 = cg * cg
                if cg == 0.0 or g2 == 0.0:
                    return 0.0
                q = cc / cg
                qe = (cce * cg - cc * cge) / g2
                if q == 0.0:
                    return 0.0
                rho = -math.log(q)
                rhoe = -(qe / q)
                k, ke, ok = _rdiv(-1.0, cc, cce)
                if not ok:
                    return 0.0
                kg, kge, ok = _rdiv(-1.0, cg, cge)
            if not ok:
                return 0.0
            a = kg * gcgx
            ae = kg * gcgxe + kge * gcgx
            b = kg * gcgy
            be = kg * gcgye + kge * gcgy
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
        vr[nt] = rho * rho
        ve[nt] = rho * rhoe + rhoe * rho
        r2 = rho * 2.0
        r2e = rhoe * 2.0
        xr[nt] = r2 * grx
        xe[nt] = r2 * grxe + r2e * grx
        yr[nt] = r2 * gry
        ye[nt] = r2 * grye + r2e * gry
        nt += 1
    if nt == 0:
        return 0.0
    mi = 0
    for t in range(nt):
        if vr[t] > vr[mi]:
            mi = t
    mr = vr[mi]
    me = ve[mi]
    if mr == 0.0 or not math.isfinite(mr):
        return 0.0
    for t in range(nt):
        if not (math.isfinite(xr[t]) and math.isfinite(yr[t])):
            return 0.0  # saturated: floats, no derivative
    m2 = mr * mr
    if m2 == 0.0:
        return 0.0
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
            return 0.0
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
def command(
    i: int,
    t: float,
    px: Any,
    py: Any,
    pth: Any,
    use: Any,
    hx: Any,
    hy: Any,
    agents: tuple[Any, Any, Any, Any],
    static: tuple[Any, Any, Any, Any, Any, Any, Any, Any, Any, Any],
    links: tuple[Any, Any],
    inverse: bool,
    mode: int,
    hold: float,
    dm1: float,
    e_scale: float,
    e_v: float,
    phi_prev: Any,
    t_prev: Any,
    scr: Any,
    nprev: tuple[Any, Any, Any],
    cu: Any,
    com: Any,
    cv: Any,
    cphi: Any,
    cst: Any,
) -> None:
    """PaperLaw.step for agent ``i`` at time ``t``; its state is phi_prev[i] and
    t_prev[i] (NaN for None); the command goes to cu, com, cv, cphi, cst at ``i``.

    ``agents`` is (gx, gy, k, -lambda), ``static`` the plan's st_* arrays, ``links`` (ln_off,
    ln_dd); hx, hy are the positions last heard over each link, ``use`` the links whose
    position the agent uses now (in range, or held: :func:`remember`). Fewer than 31
    arguments, so that
    CPython passes them one by one and numba can inline the call (a call with more is a
    ``*args`` call, which numba cannot inline)."""
    gxs, gys, ks, neg_lams = agents
    st_off, st_px, st_py, st_dd, st_s, st_cg, st_a, st_b, st_icg, st_err = static
    ln_off, ln_dd = links
    x = px[i]
    y = py[i]
    theta = pth[i]
    gx = gxs[i]
    gy = gys[i]
    v, dvx, dvy, status, escx, escy = lbf(
        i, x, y, gx, gy, hx, hy, use, st_off, st_px, st_py, st_dd, st_s, st_cg, st_a, st_b,
        st_icg, st_err, ln_off, ln_dd, inverse, dm1, e_scale, e_v, scr,
    )  # fmt: skip
    if status & 1024:
        status = SATURATED
    u = ks[i] * math.tanh(hypot(x - gx, y - gy))
    hold2 = (hold * HOLD_MARGIN) * (hold * HOLD_MARGIN) if hold > 1e-150 else INF
    tp = t_prev[i]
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
        if mode == 1:
            pp = phi_prev[i]
            if not math.isnan(pp) and dt_prev > 0.0:
                phi_dot = _wrap(phi - pp) / dt_prev
        elif mode == 2 and not status & SATURATED:
            phi_dot = phi_dot_analytic(
                i, x, y, u * math.cos(theta), u * math.sin(theta), gx, gy, hx, hy, use, nprev,
                dt_prev, static, links, inverse, dm1, e_scale, scr,
            )  # fmt: skip
    omega = neg_lams[i] * _wrap(theta - phi) + phi_dot
    phi_prev[i] = math.nan if status & (HOLD | OVERSHOOT) else phi
    t_prev[i] = t
    if mode == 2:  # the neighbours used now, for the next update's velocities
        prev_hx, prev_hy, prev_has = nprev
        for n_ in range(ln_off[i], ln_off[i + 1]):
            prev_has[n_] = use[n_]
            if use[n_]:
                prev_hx[n_] = hx[n_]
                prev_hy[n_] = hy[n_]
    cu[i] = u
    com[i] = omega
    cv[i] = v / (1.0 + v) if math.isfinite(v) else 1.0
    cphi[i] = phi
    cst[i] = status


@_jit
def sense(
    px: Any,
    py: Any,
    ln_i: Any,
    ln_j: Any,
    r2: float,
    up: Any,
    hx: Any,
    hy: Any,
    noise: float,
    nbuf: Any,
    npos: Any,
) -> None:
    """RangeFilter.up (is each allowed link's distance below 2 R0?) and WorldModel.sense:
    the position each link that is up carries, with the noise drawn in link order (the
    world's normal(0, noise, 2) per heard neighbour, from nbuf: the same stream)."""
    pos = npos[0]
    for n in range(ln_i.shape[0]):
        a = ln_i[n]
        b = ln_j[n]
        dx = px[a] - px[b]
        dy = py[a] - py[b]
        ok = dx * dx + dy * dy < r2
        up[n] = ok
        if ok:
            if noise > 0.0:
                hx[n] = px[b] + nbuf[pos]
                hy[n] = py[b] + nbuf[pos + 1]
                pos += 2
            else:
                hx[n] = px[b]
                hy[n] = py[b]
    npos[0] = pos


@_jit
def remember(
    t: float,
    dt: float,
    up: Any,
    use: Any,
    mem_t: Any,
    timeout: float,
    age_sum: Any,
    age_n: Any,
    age_max: Any,
    sent: Any,
    age: Any,
) -> None:
    """agent.memory.NeighbourMemory of every agent, per link, behind the perfect radio
    (WorldModel._perfect): a link in range delivers its position now, with age 0, so sent at
    ``t`` (``mem_t``; NaN: never delivered), and :func:`sense` has written it to hx, hy; the
    hearer uses the newest position of each neighbour while ``t - mem_t <= timeout``: ``use``,
    and ``age`` the age of each in steps, floor(age / dt + 0.5) (0 where not used). A held
    link (out of range, used) keeps its last position in hx, hy, as they are written only when
    a link is up.

    Also the run's per-link counts: ``sent`` (= delivered) as the radio counts them, and the
    age statistics of the positions used as Monitor._count_ages makes them (a sum in step
    order, a count, the largest from 0)."""
    for n in range(up.shape[0]):
        if up[n]:
            mem_t[n] = t  # t - age, with age 0.0
            sent[n] += 1
        a = t - mem_t[n]
        ok = a <= timeout  # False for NaN
        use[n] = ok
        if ok:
            s = math.floor(a / dt + 0.5)
            age[n] = s
            age_sum[n] += s
            age_n[n] += 1
            if s > age_max[n]:
                age_max[n] = s
        else:
            age[n] = 0


@_jit
def advance(px: Any, py: Any, pth: Any, cu: Any, com: Any, dt: float) -> None:
    """world.kinematics.step_all's scalar loop: one exact arc step of every agent."""
    for i in range(px.shape[0]):
        theta = pth[i]
        a = com[i] * dt
        if abs(a) < SMALL:
            a2 = a * a
            s = 1.0 - a2 / 6.0
            c = a * (0.5 - a2 / 24.0)
        else:
            h = math.sin(0.5 * a)
            s = math.sin(a) / a
            c = 2.0 * h * h / a
        ct = math.cos(theta)
        st = math.sin(theta)
        d = cu[i] * dt
        w = np.fmod(theta + a + PI, TWO_PI)
        if w < 0.0:
            w += TWO_PI
        w -= PI
        if w == -PI:
            w = PI
        px[i] = px[i] + d * (ct * s - st * c)
        py[i] = py[i] + d * (st * s + ct * c)
        pth[i] = w


@_jit
def scan(
    px: Any,
    py: Any,
    up: Any,
    prev_up: Any,
    reached: Any,
    pr_a: Any,
    pr_b: Any,
    pr_dd: Any,
    ob_a: Any,
    ob_px: Any,
    ob_py: Any,
    ob_dd: Any,
    rg_px: float,
    rg_py: float,
    rg_dd: Any,
    proximity: Any,
    gxs: Any,
    gys: Any,
    tol: float,
    stop_when_done: bool,
    mins: Any,
    viol: tuple[Any, Any, Any],
    rec: bool,
    ca: Any,
    co: Any,
    cr: Any,
) -> bool:
    """The monitor's numbers for this step (into ca, co, cr when ``rec``); True when the step
    is quiet, and then its minima go into ``mins``.

    ``prev_up`` becomes ``up``; ``viol`` (flags per agent pair, per (agent, obstacle), per
    agent's disc O) becomes which constraints are violated now: the monitor's violated set.
    A step that changes that set (a new violation: an event; a recovery: the set forgets it)
    is not quiet; one that keeps the same constraints violated is."""
    quiet = True
    neg_a, neg_o, neg_r = viol
    lo_a = INF
    for p in range(pr_a.shape[0]):
        a = pr_a[p]
        b = pr_b[p]
        dx = px[a] - px[b]
        dy = py[a] - py[b]
        c = dx * dx + dy * dy - pr_dd[p]
        if rec:
            ca[p] = c
        neg = not c >= 0.0
        if c != c:
            quiet = False
        elif c < lo_a:
            lo_a = c
        if neg != neg_a[p]:
            quiet = False
            neg_a[p] = neg
    lo_o = INF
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
        elif c < lo_o:
            lo_o = c
        if neg != neg_o[p]:
            quiet = False
            neg_o[p] = neg
    lo_r = INF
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
            if c < lo_r:
                lo_r = c
            if neg != neg_r[a]:
                quiet = False
                neg_r[a] = neg
    for n in range(up.shape[0]):
        if up[n] != prev_up[n]:
            quiet = False
        prev_up[n] = up[n]
    near = 0
    lim = tol * NEAR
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
    if quiet:
        if lo_a < mins[0]:
            mins[0] = lo_a
        if lo_o < mins[1]:
            mins[1] = lo_o
        if lo_r < mins[2]:
            mins[2] = lo_r
    return quiet


@_jit
def commands(
    t: float,
    px: Any,
    py: Any,
    pth: Any,
    use: Any,
    hx: Any,
    hy: Any,
    gxs: Any,
    gys: Any,
    ks: Any,
    neg_lams: Any,
    st_off: Any,
    st_px: Any,
    st_py: Any,
    st_dd: Any,
    st_s: Any,
    st_cg: Any,
    st_a: Any,
    st_b: Any,
    st_icg: Any,
    st_err: Any,
    ln_off: Any,
    ln_j: Any,
    ln_dd: Any,
    inverse: bool,
    mode: int,
    hold: float,
    dm1: float,
    e_scale: float,
    e_v: float,
    phi_prev: Any,
    t_prev: Any,
    scr: Any,
    prev_hx: Any,
    prev_hy: Any,
    prev_has: Any,
    cu: Any,
    com: Any,
    cv: Any,
    cphi: Any,
    cst: Any,
) -> None:
    """Every agent's command, one after the other (scratch scr[0])."""
    agents = (gxs, gys, ks, neg_lams)
    static = (st_off, st_px, st_py, st_dd, st_s, st_cg, st_a, st_b, st_icg, st_err)
    links = (ln_off, ln_dd)
    nprev = (prev_hx, prev_hy, prev_has)
    for i in range(px.shape[0]):
        command(
            i, t, px, py, pth, use, hx, hy, agents, static, links, inverse, mode, hold, dm1,
            e_scale, e_v, phi_prev, t_prev, scr[0], nprev, cu, com, cv, cphi, cst,
        )  # fmt: skip


@_jit_par
def commands_par(
    t: float,
    px: Any,
    py: Any,
    pth: Any,
    use: Any,
    hx: Any,
    hy: Any,
    gxs: Any,
    gys: Any,
    ks: Any,
    neg_lams: Any,
    st_off: Any,
    st_px: Any,
    st_py: Any,
    st_dd: Any,
    st_s: Any,
    st_cg: Any,
    st_a: Any,
    st_b: Any,
    st_icg: Any,
    st_err: Any,
    ln_off: Any,
    ln_j: Any,
    ln_dd: Any,
    inverse: bool,
    mode: int,
    hold: float,
    dm1: float,
    e_scale: float,
    e_v: float,
    phi_prev: Any,
    t_prev: Any,
    scr: Any,
    prev_hx: Any,
    prev_hy: Any,
    prev_has: Any,
    cu: Any,
    com: Any,
    cv: Any,
    cphi: Any,
    cst: Any,
) -> None:
    """Every agent's command, across threads (scratch scr[i] per agent: each agent's own
    arithmetic is the serial one, so the floats do not depend on the threads)."""
    agents = (gxs, gys, ks, neg_lams)
    static = (st_off, st_px, st_py, st_dd, st_s, st_cg, st_a, st_b, st_icg, st_err)
    links = (ln_off, ln_dd)
    nprev = (prev_hx, prev_hy, prev_has)
    for i in prange(px.shape[0]):
        command(
            i, t, px, py, pth, use, hx, hy, agents, static, links, inverse, mode, hold, dm1,
            e_scale, e_v, phi_prev, t_prev, scr[i], nprev, cu, com, cv, cphi, cst,
        )  # fmt: skip


def _run(
    k0: int,
    last: int,
    resume: bool,
    chunk: int,
    stop_when_done: bool,
    rec: bool,
    dt: float,
    px: Any,
    py: Any,
    pth: Any,
    up: Any,
    hx: Any,
    hy: Any,
    noise: float,
    nbuf: Any,
    npos: Any,
    use: Any,
    mem_t: Any,
    timeout: float,
    age_sum: Any,
    age_n: Any,
    age_max: Any,
    sent: Any,
    prev_up: Any,
    reached: Any,
    mins: Any,
    viol: tuple[Any, Any, Any],
    phi_prev: Any,
    t_prev: Any,
    gxs: Any,
    gys: Any,
    ks: Any,
    neg_lams: Any,
    st_off: Any,
    st_px: Any,
    st_py: Any,
    st_dd: Any,
    st_s: Any,
    st_cg: Any,
    st_a: Any,
    st_b: Any,
    st_icg: Any,
    st_err: Any,
    ln_off: Any,
    ln_i: Any,
    ln_j: Any,
    ln_dd: Any,
    r2: float,
    inverse: bool,
    mode: int,
    hold: float,
    dm1: float,
    e_scale: float,
    e_v: float,
    pr_a: Any,
    pr_b: Any,
    pr_dd: Any,
    ob_a: Any,
    ob_px: Any,
    ob_py: Any,
    ob_dd: Any,
    rg_px: float,
    rg_py: float,
    rg_dd: Any,
    proximity: Any,
    tol: float,
    scr: Any,
    prev_hx: Any,
    prev_hy: Any,
    prev_has: Any,
    cu: Any,
    com: Any,
    rx: Any,
    ry: Any,
    rth: Any,
    ru: Any,
    rom: Any,
    rv: Any,
    rphi: Any,
    rst: Any,
    rup: Any,
    ruse: Any,
    rage: Any,
    rca: Any,
    rco: Any,
    rcr: Any,
) -> tuple[int, int, int]:
    """Steps from ``k0`` (``resume``: step k0 was computed and handled, move on first).

    Returns ``(code, k, rows)``: rows of the buffers filled (when ``rec``; else row 0
    holds the last step computed), and EVENT with ``k`` the step not quiet (or the last
    step), or BATCH with ``k`` the next step to compute."""
    k = k0
    if resume:
        advance(px, py, pth, cu, com, dt)
        k += 1
    row = 0
    done = 0
    while True:
        if noise > 0.0 and npos[0] + 2 * up.shape[0] > nbuf.shape[0]:
            return BATCH, k, row  # the driver refills the noise buffer
        t = k * dt
        sense(px, py, ln_i, ln_j, r2, up, hx, hy, noise, nbuf, npos)
        remember(t, dt, up, use, mem_t, timeout, age_sum, age_n, age_max, sent, rage[row])
        commands(
            t, px, py, pth, use, hx, hy, gxs, gys, ks, neg_lams, st_off, st_px, st_py,
            st_dd, st_s, st_cg, st_a, st_b, st_icg, st_err, ln_off, ln_j, ln_dd, inverse, mode,
            hold, dm1, e_scale, e_v, phi_prev, t_prev, scr, prev_hx, prev_hy, prev_has,
            cu, com, rv[row], rphi[row], rst[row],
        )  # fmt: skip
        ru[row, :] = cu
        rom[row, :] = com
        rx[row, :] = px
        ry[row, :] = py
        rth[row, :] = pth
        rup[row, :] = up
        ruse[row, :] = use
        quiet = scan(
            px, py, up, prev_up, reached, pr_a, pr_b, pr_dd, ob_a, ob_px, ob_py, ob_dd,
            rg_px, rg_py, rg_dd, proximity, gxs, gys, tol, stop_when_done, mins, viol, rec,
            rca[row], rco[row], rcr[row],
        )  # fmt: skip
        if not quiet or k >= last:
            return EVENT, k, row + 1
        advance(px, py, pth, cu, com, dt)
        k += 1
        done += 1
        if rec:
            row += 1
            if row == rx.shape[0]:
                return BATCH, k, row
        if done >= chunk:
            return BATCH, k, row


def rebind(fn: Any, name: str | None = None, **names: Any) -> Any:
    """The plain-Python ``fn`` with some of the globals it calls replaced (and, given
    ``name``, named so): the same loop around other steps (see :data:`run_par`, and
    :mod:`fleet.fast.vector`)."""
    py = getattr(fn, "py_func", fn)
    code = py.__code__
    if name is not None:
        code = code.replace(co_name=name, co_qualname=name)
    out = types.FunctionType(code, {**py.__globals__, **names}, name or py.__name__)
    out.__module__ = py.__module__
    return out


#: the loop with every step compiled, no Python between steps
run = _jit(_run)
#: the same loop with the commands across threads (compiled, and cached, on first use)
run_par = _jit(rebind(_run, "run_par", commands=commands_par))

__all__ = ["BATCH", "EVENT", "HAVE_NUMBA", "rebind", "run", "run_par"]
