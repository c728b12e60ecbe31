"""The fast engine without numba: the kernel's loop (:func:`fleet.fast.kernel.run`) around
steps computed with numpy across agents and links, on the same structures
(:mod:`fleet.fast.arrays`).

The arithmetic is the kernel's, element by element: +, -, *, / and comparisons with numpy
(IEEE, so the same floats), and every transcendental function (log, pow, tanh, atan2, hypot,
sin, cos) through Python's :mod:`math` over the array's values, because numpy's own (SIMD,
AVX-512 where the CPU has it) round differently in the last bit now and then, and the law
amplifies a last bit to 1e-7 within a few hundred steps near a saddle of V (phi-dot is a
difference quotient over dt). An agent in a rare case (a constraint violated, a non-finite
neighbour, a float error, no terms, an overflowed sum) is computed by the kernel's own
per-agent code. :class:`Commands` is one of the paper's law's mirrors
(:data:`fleet.fast.mirrors.MIRRORS`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from itertools import repeat
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from fleet.core.grid import close_pairs, least_c
from fleet.fast import kernel
from fleet.fast.arrays import LawArrays, MonitorArrays, RadioArrays, Rows, ScenarioArrays, State

F64 = npt.NDArray[np.float64]
BoolA = npt.NDArray[np.bool_]
PI = math.pi
TWO_PI = 2.0 * math.pi


def _map(fn: Callable[..., float], *arrays: Any) -> F64:
    """``fn`` (a :mod:`math` function: the C library's rounding) over arrays' values."""
    lists = [a.tolist() if isinstance(a, np.ndarray) else repeat(a) for a in arrays]
    n = arrays[0].shape[0]
    return np.fromiter(map(fn, *lists), dtype=np.float64, count=n)


def _log(a: F64) -> F64:
    """math.log where it is defined; 0 where it would raise (the term is dropped or the agent
    goes the kernel's way)."""
    ok = a > 0.0
    if bool(ok.all()):
        return _map(math.log, a)
    out = np.zeros(a.shape[0])
    idx = np.flatnonzero(ok | np.isnan(a))
    out[idx] = _map(math.log, a[idx])
    return out


def _pow(a: F64, e: float) -> F64:
    """a ** e (libm pow) for a >= 0; 1 elsewhere (not used)."""
    return _map(math.pow, np.where(a >= 0.0, a, 1.0), e)


def _wrap(a: F64) -> F64:
    w = np.fmod(a + PI, TWO_PI)
    w = np.where(w < 0.0, w + TWO_PI, w)
    w = w - PI
    out: F64 = np.where(w == -PI, PI, w)
    return out


class Prepared:
    """The index arrays of one law's arrays: every term slot (static circles, then links),
    and the order that groups them by agent, static ones first, each in the kernel's order."""

    def __init__(self, law: LawArrays) -> None:
        n = law.gx.shape[0]
        self.st_agent = np.repeat(np.arange(n, dtype=np.int64), np.diff(law.st_off))
        self.ln_i = np.repeat(np.arange(n, dtype=np.int64), np.diff(law.ln_off))
        self.st_blocked: BoolA = law.st_cg <= 0.0
        ns = self.st_agent.shape[0]
        nl = self.ln_i.shape[0]
        agent = np.concatenate([self.st_agent, self.ln_i])
        kind = np.concatenate([np.zeros(ns, np.int64), np.ones(nl, np.int64)])
        pos = np.arange(ns + nl, dtype=np.int64)
        self.order = np.lexsort((pos, kind, agent))
        self.seg = agent[self.order]
        counts = np.bincount(self.seg, minlength=n) if ns + nl else np.zeros(n, np.int64)
        self.has = counts > 0
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self.starts_has = starts[self.has]
        self.n = n


class Slots(NamedTuple):
    """Every term slot's value (static circles or links, in their own order): the term (V_k
    and its gradient) where ``live``, whether the agent goes the kernel's way (``special``)
    and whether the slot's constraint covers the goal (``blocked``)."""

    live: BoolA
    v: F64
    gx: F64
    gy: F64
    special: BoolA
    blocked: BoolA


def _static_slots(law: LawArrays, p: Prepared, s: State) -> Slots:
    """kernel._static_term of every static circle."""
    sa = p.st_agent
    xs = s.px[sa]
    ys = s.py[sa]
    dx = xs - law.st_px
    dy = ys - law.st_py
    cc = law.st_s * (dx * dx + dy * dy - law.st_dd)
    s2 = 2.0 * law.st_s
    gcx = s2 * dx
    gcy = s2 * dy
    over = cc <= 0.0
    blk = p.st_blocked
    ex = xs - law.gx[sa]
    ey = ys - law.gy[sa]
    if law.inverse:
        c2 = cc * cc
        k = -1.0 / c2
        b_ = 1.0 / cc
        keep_b = ~(b_ <= 1.0)
        rho_b = b_ - 1.0
        rho_n = 1.0 / cc - law.st_icg
        err = c2 == 0.0
    else:
        q = cc / law.st_cg
        k = -1.0 / cc
        keep_b = ~(cc >= 1.0)
        lg = -_log(np.where(blk, cc, q))
        rho_b = lg
        rho_n = lg
        err = np.where(blk, cc == 0.0, q == 0.0)
    rho = np.where(blk, rho_b, rho_n - (law.st_a * ex + law.st_b * ey))
    grx = k * gcx - law.st_a
    gry = k * gcy - law.st_b
    live = ~over & (~blk | keep_b)
    special = over | (live & (err | (~blk & law.st_err)))
    r2 = 2.0 * rho
    return Slots(live, rho * rho, r2 * grx, r2 * gry, special, ~over & blk)


def _link_slots(law: LawArrays, p: Prepared, s: State) -> Slots:
    """kernel._link_term of every link (of the links used, whose positions are finite)."""
    li = p.ln_i
    nx = s.hx
    ny = s.hy
    x = s.px[li]
    y = s.py[li]
    finite = np.isfinite(nx) & np.isfinite(ny)
    dx = x - nx
    dy = y - ny
    cc = dx * dx + dy * dy - law.ln_dd
    gcx = 2.0 * dx
    gcy = 2.0 * dy
    over = cc <= 0.0
    gx = law.gx[li]
    gy = law.gy[li]
    qx = gx - nx
    qy = gy - ny
    cg = qx * qx + qy * qy - law.ln_dd
    blk = cg <= 0.0
    ex = x - gx
    ey = y - gy
    if law.inverse:
        c2 = cc * cc
        g2 = cg * cg
        k = -1.0 / c2
        kg = -1.0 / g2
        b_ = 1.0 / cc
        keep_b = ~(b_ <= 1.0)
        rho_b = b_ - 1.0
        rho_n = 1.0 / cc - 1.0 / cg
        err = np.where(blk, c2 == 0.0, (c2 == 0.0) | (g2 == 0.0))
    else:
        q = cc / cg
        k = -1.0 / cc
        kg = -1.0 / cg
        keep_b = ~(cc >= 1.0)
        lg = -_log(np.where(blk, cc, q))
        rho_b = lg
        rho_n = lg
        err = np.where(blk, cc == 0.0, q == 0.0)
    a = kg * (2.0 * qx)
    b = kg * (2.0 * qy)
    rho = np.where(blk, rho_b, rho_n - (a * ex + b * ey))
    grx = np.where(blk, k * gcx, k * gcx - a)
    gry = np.where(blk, k * gcy, k * gcy - b)
    use = s.use
    rel = use & finite
    live = rel & ~over & (~blk | keep_b)
    special = use & (~finite | over | (live & err))
    r2 = 2.0 * rho
    return Slots(live, rho * rho, r2 * grx, r2 * gry, special, rel & ~over & blk)


class Lbf(NamedTuple):
    """kernel.lbf's value of every agent (of the ordinary ones: not ``special``)."""

    v: F64
    dvx: F64
    dvy: F64
    special: BoolA
    blocked: BoolA


def _combine(law: LawArrays, p: Prepared, st: Slots, ln: Slots) -> Lbf:
    """kernel._combine across agents: the slots grouped by agent, in the kernel's order."""
    n = p.n
    o = p.order
    seg = p.seg
    val = np.concatenate([st.live, ln.live])[o]
    vv = np.concatenate([st.v, ln.v])[o]
    gxv = np.concatenate([st.gx, ln.gx])[o]
    gyv = np.concatenate([st.gy, ln.gy])[o]
    sp = np.concatenate([st.special, ln.special])[o]
    special = np.bincount(seg, weights=sp, minlength=n) > 0
    bl = np.concatenate([st.blocked, ln.blocked])[o]
    blocked = np.bincount(seg, weights=bl, minlength=n) > 0
    m = np.full(n, -math.inf)
    if p.starts_has.shape[0]:
        m[p.has] = np.maximum.reduceat(np.where(val, vv, -math.inf), p.starts_has)
    nonfinite = val & ~(np.isfinite(vv) & np.isfinite(gxv) & np.isfinite(gyv))
    special |= np.bincount(seg, weights=nonfinite, minlength=n) > 0
    special |= ~(m > 0.0) | ~np.isfinite(m)
    w = np.where(val, vv / m[seg], 1.0)
    wd1 = _pow(w, law.dm1)
    ssum = np.bincount(seg, weights=np.where(val, wd1 * w, 0.0), minlength=n)
    sx = np.bincount(seg, weights=np.where(val, wd1 * gxv, 0.0), minlength=n)
    sy = np.bincount(seg, weights=np.where(val, wd1 * gyv, 0.0), minlength=n)
    ss = np.where(special, 1.0, ssum)
    scale = _pow(ss, law.e_scale)
    v = m * _pow(ss, law.e_v)
    return Lbf(v, scale * sx, scale * sy, special, blocked)


class Control(NamedTuple):
    """kernel.command's outputs of every agent (of the ordinary ones)."""

    u: F64
    omega: F64
    big_v: F64
    phi: F64
    status: Any
    held: BoolA


def _control(t: float, law: LawArrays, s: State, r: Lbf) -> Control:
    """The control law (PaperLaw.step) of the ordinary agents: no overshoot, no float error;
    phi-dot zero or the finite difference."""
    n = s.px.shape[0]
    theta = s.pth
    u = law.k * _map(math.tanh, _map(math.hypot, s.px - law.gx, s.py - law.gy))
    dt_prev = np.where(np.isnan(s.t_prev), 0.0, t - s.t_prev)
    held = _map(math.hypot, r.dvx, r.dvy) < law.hold
    phi = np.where(held, theta, _map(math.atan2, -r.dvy, -r.dvx))
    if law.mode == 1:
        ok = ~held & ~np.isnan(s.phi_prev) & (dt_prev > 0.0)
        phi_dot = np.where(ok, _wrap(phi - s.phi_prev) / dt_prev, 0.0)
    else:
        phi_dot = np.zeros(n)
    omega = law.neg_lam * _wrap(theta - phi) + phi_dot
    status = np.where(r.blocked, kernel.BLOCKED, 0) | np.where(held, kernel.HOLD, 0)
    big_v = np.where(np.isfinite(r.v), r.v / (1.0 + r.v), 1.0)
    return Control(u, omega, big_v, phi, status, held)


class Commands:
    """kernel.commands, across agents with numpy (the same arguments)."""

    def __init__(self, law: LawArrays) -> None:
        self.p = Prepared(law)

    def __call__(self, t: float, law: LawArrays, s: State, cv: F64, cphi: F64, cst: Any) -> None:
        p = self.p
        with np.errstate(all="ignore"):
            r = _combine(law, p, _static_slots(law, p, s), _link_slots(law, p, s))
            c = _control(t, law, s, r)
        normal = ~r.special
        s.cu[normal] = c.u[normal]
        s.com[normal] = c.omega[normal]
        cv[normal] = c.big_v[normal]
        cphi[normal] = c.phi[normal]
        cst[normal] = c.status[normal]
        s.phi_prev[normal] = np.where(c.held, math.nan, c.phi)[normal]
        s.t_prev[normal] = t
        one = getattr(kernel.command, "py_func", kernel.command)  # no compile for a rare agent
        for i in np.flatnonzero(r.special).tolist():
            one(i, t, law, s, cv, cphi, cst)


def sense(radio: RadioArrays, s: State) -> None:
    """kernel.sense across links with numpy: hx, hy written where a link is up alone (the
    others keep the position last heard)."""
    px = s.px
    py = s.py
    ln_j = radio.ln_j
    dx = px[radio.ln_i] - px[ln_j]
    dy = py[radio.ln_i] - py[ln_j]
    s.up[:] = dx * dx + dy * dy < radio.r2
    noise = radio.noise
    npos = s.npos
    if bool(s.up.all()):
        src = ln_j
        if noise > 0.0:
            pos = int(npos[0])
            draws = s.nbuf[pos : pos + 2 * src.shape[0]]
            s.hx[:] = px[src] + draws[0::2]
            s.hy[:] = py[src] + draws[1::2]
            npos[0] = pos + 2 * src.shape[0]
        else:
            s.hx[:] = px[src]
            s.hy[:] = py[src]
        return
    idx = np.flatnonzero(s.up)
    src = ln_j[idx]
    if noise > 0.0:
        pos = int(npos[0])
        draws = s.nbuf[pos : pos + 2 * idx.shape[0]]
        s.hx[idx] = px[src] + draws[0::2]
        s.hy[idx] = py[src] + draws[1::2]
        npos[0] = pos + 2 * idx.shape[0]
    else:
        s.hx[idx] = px[src]
        s.hy[idx] = py[src]


def remember(t: float, dt: float, radio: RadioArrays, s: State, age: Any) -> None:
    """kernel.remember across links with numpy."""
    up = s.up
    s.mem_t[up] = t
    s.sent[:] += up
    with np.errstate(invalid="ignore"):
        a = t - s.mem_t
        ok = a <= radio.timeout
        steps = np.where(ok, np.floor(a / dt + 0.5), 0.0).astype(np.int64)
    s.use[:] = ok
    age[:] = steps
    s.age_sum[:] += steps
    s.age_n[:] += ok
    np.maximum(s.age_max, steps, out=s.age_max)


def advance(s: State, dt: float) -> None:
    """kernel.advance across agents with numpy."""
    with np.errstate(all="ignore"):
        theta = s.pth.copy()
        a = s.com * dt
        small = np.abs(a) < kernel.SMALL
        a2 = a * a
        h = _map(math.sin, 0.5 * a)
        sn = np.where(small, 1.0 - a2 / 6.0, _map(math.sin, a) / a)
        c = np.where(small, a * (0.5 - a2 / 24.0), 2.0 * h * h / a)
        ct = _map(math.cos, theta)
        st = _map(math.sin, theta)
        d = s.cu * dt
        s.px[:] += d * (ct * sn - st * c)
        s.py[:] += d * (st * sn + ct * c)
        s.pth[:] = _wrap(theta + a)


def pairs(m: MonitorArrays, s: State, rec: bool, rows: Rows, row: int) -> tuple[bool, float]:
    """kernel.pairs with numpy: the agent pairs from :mod:`fleet.core.grid`."""
    x = s.px
    y = s.py
    n = x.shape[0]
    mins0 = float(s.mins[0])
    thr = m.near_c if rec else 0.0
    bound = mins0 if thr < mins0 < math.inf else thr
    a, b, c = close_pairs(x, y, m.rad, bound)
    with np.errstate(invalid="ignore"):
        nan = bool(np.isnan(c).any())
        bad = ~(c >= 0.0)
        hit = ~(c >= thr)
    keys = a[bad] * n + b[bad]
    nv = keys.shape[0]
    old = int(s.viol_n[0])
    same = old >= 0 and bool(np.array_equal(keys, s.viol_key[: max(old, 0)]))
    if nv <= s.viol_key.shape[0]:
        s.viol_key[:nv] = keys
        s.viol_n[0] = nv
    else:
        s.viol_n[0] = -1
        same = False
    close = (a[hit], b[hit], c[hit])
    finite_c = c[~np.isnan(c)]
    lo = float(finite_c.min(initial=math.inf))
    if rec or not (mins0 < math.inf or lo <= bound):
        least = least_c(x, y, m.rad, thr, close)
        lo = float(least[~np.isnan(least)].min(initial=math.inf))
        if rec:
            rows.least[row] = least
    if rec:
        at = int(rows.near_off[row])
        cnt = close[0].shape[0]
        if at + cnt <= rows.near_a.shape[0]:
            rows.near_a[at : at + cnt] = close[0]
            rows.near_b[at : at + cnt] = close[1]
            rows.near_v[at : at + cnt] = close[2]
        rows.near_off[row + 1] = at + cnt
    return same and not nan, lo


def scan(
    arrays: ScenarioArrays,
    s: State,
    stop_when_done: bool,
    rec: bool,
    rows: Rows,
    row: int,
) -> bool:
    """kernel.scan with numpy."""
    m = arrays.monitor
    px = s.px
    py = s.py
    q_a, lo_a = pairs(m, s, rec, rows, row)
    with np.errstate(all="ignore"):
        dx = px[m.ob_a] - m.ob_px
        dy = py[m.ob_a] - m.ob_py
        c_o = 1.0 * (dx * dx + dy * dy - m.ob_dd)
        dx = px - m.rg_px
        dy = py - m.rg_py
        c_r = -1.0 * (dx * dx + dy * dy - m.rg_dd)
        err = np.hypot(px - arrays.law.gx, py - arrays.law.gy)
    if rec:
        rows.c_obstacles[row] = c_o
        rows.c_region[row] = c_r
    c_rp = c_r[m.proximity]
    no = ~(c_o >= 0.0)
    nr = m.proximity & ~(c_r >= 0.0)
    quiet = q_a and not (np.isnan(c_o).any() or np.isnan(c_r).any())
    quiet = quiet and bool(np.array_equal(no, s.viol_obstacles))
    quiet = quiet and bool(np.array_equal(nr, s.viol_region))
    s.viol_obstacles[:] = no
    s.viol_region[:] = nr
    quiet = quiet and bool(np.array_equal(s.up, s.prev_up))
    s.prev_up[:] = s.up
    near = err <= m.tol * kernel.NEAR
    quiet = quiet and not bool((near & ~s.reached).any()) and not bool(np.isnan(err).any())
    if stop_when_done and bool(near.all()):
        quiet = False
    if quiet:
        mins = s.mins
        mins[0] = min(mins[0], lo_a)
        if c_o.shape[0]:
            mins[1] = min(mins[1], float(c_o.min()))
        if c_rp.shape[0]:
            mins[2] = min(mins[2], float(c_rp.min()))
    return quiet


def make_run(arrays: ScenarioArrays) -> Any:
    """kernel.run around these numpy steps, for ``arrays``."""
    cmds = Commands(arrays.law)
    return kernel.rebind(
        kernel.run, sense=sense, remember=remember, commands=cmds, scan=scan, advance=advance
    )
