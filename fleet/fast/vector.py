"""The fast engine without numba: the kernel's loop (:func:`fleet.fast.kernel.run`) around
steps computed with numpy across agents and links.

The arithmetic is the kernel's, element by element: +, -, *, / and comparisons with numpy
(IEEE, so the same floats), and every transcendental function (log, pow, tanh, atan2, hypot,
sin, cos) through Python's :mod:`math` over the array's values, because numpy's own (SIMD,
AVX-512 where the CPU has it) round differently in the last bit now and then, and the law
amplifies a last bit to 1e-7 within a few hundred steps near a saddle of V (phi-dot is a
difference quotient over dt). An agent in a rare case (a constraint violated, a non-finite
neighbour, a float error, no terms, an overflowed sum) is computed by the kernel's own
per-agent code.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from itertools import repeat
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.fast import kernel
from fleet.fast.plan import Plan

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
    """The index arrays of one plan: every term slot (static circles, then links), and the
    order that groups them by agent, static ones first, each in the kernel's order."""

    def __init__(self, plan: Plan) -> None:
        n = plan.n
        st_n = np.diff(plan.st_off)
        self.st_agent = np.repeat(np.arange(n, dtype=np.int64), st_n)
        self.st_blocked: BoolA = plan.st_cg <= 0.0
        ns = self.st_agent.shape[0]
        nl = plan.ln_i.shape[0]
        agent = np.concatenate([self.st_agent, plan.ln_i])
        kind = np.concatenate([np.zeros(ns, np.int64), np.ones(nl, np.int64)])
        pos = np.arange(ns + nl, dtype=np.int64)
        self.order = np.lexsort((pos, kind, agent))
        self.seg = agent[self.order]
        counts = np.bincount(self.seg, minlength=n) if ns + nl else np.zeros(n, np.int64)
        self.has = counts > 0
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        self.starts_has = starts[self.has]
        self.n = n


class Commands:
    """kernel.commands, across agents with numpy (same arguments)."""

    def __init__(self, prep: Prepared, ln_i: Any) -> None:
        self.p = prep
        self.ln_i = ln_i

    def __call__(
        self,
        t: float,
        px: F64,
        py: F64,
        pth: F64,
        use: BoolA,
        hx: F64,
        hy: F64,
        gxs: F64,
        gys: F64,
        ks: F64,
        neg_lams: F64,
        st_off: Any,
        st_px: F64,
        st_py: F64,
        st_dd: F64,
        st_s: F64,
        st_cg: F64,
        st_a: F64,
        st_b: F64,
        st_icg: F64,
        st_err: BoolA,
        ln_off: Any,
        ln_j: Any,
        ln_dd: F64,
        inverse: bool,
        mode: int,
        hold: float,
        dm1: float,
        e_scale: float,
        e_v: float,
        phi_prev: F64,
        t_prev: F64,
        scr: F64,
        prev_hx: F64,
        prev_hy: F64,
        prev_has: BoolA,
        cu: F64,
        com: F64,
        cv: F64,
        cphi: F64,
        cst: Any,
    ) -> None:
        p = self.p
        n = p.n
        with np.errstate(all="ignore"):
            # -- static circles
            sa = p.st_agent
            xs = px[sa]
            ys = py[sa]
            dx = xs - st_px
            dy = ys - st_py
            cc = st_s * (dx * dx + dy * dy - st_dd)
            s2 = 2.0 * st_s
            gcx = s2 * dx
            gcy = s2 * dy
            over_s = cc <= 0.0
            blk = p.st_blocked
            ex = xs - gxs[sa]
            ey = ys - gys[sa]
            if inverse:
                c2 = cc * cc
                k = -1.0 / c2
                b_ = 1.0 / cc
                keep_b = ~(b_ <= 1.0)
                rho_b = b_ - 1.0
                rho_n = 1.0 / cc - st_icg
                err = c2 == 0.0
            else:
                q = cc / st_cg
                k = -1.0 / cc
                keep_b = ~(cc >= 1.0)
                lg = -_log(np.where(blk, cc, q))
                rho_b = lg
                rho_n = lg
                err = np.where(blk, cc == 0.0, q == 0.0)
            rho = np.where(blk, rho_b, rho_n - (st_a * ex + st_b * ey))
            grx = k * gcx - st_a
            gry = k * gcy - st_b
            live = ~over_s & (~blk | keep_b)
            special_s = over_s | (live & (err | (~blk & st_err)))
            blocked_s = ~over_s & blk
            r2 = 2.0 * rho
            v_s = rho * rho
            x_s = r2 * grx
            y_s = r2 * gry
            valid_s = live
            # -- links
            li = self.ln_i
            nx = hx
            ny = hy
            x = px[li]
            y = py[li]
            finite = np.isfinite(nx) & np.isfinite(ny)
            dx = x - nx
            dy = y - ny
            cc = dx * dx + dy * dy - ln_dd
            gcx = 2.0 * dx
            gcy = 2.0 * dy
            over = cc <= 0.0
            gx = gxs[li]
            gy = gys[li]
            qx = gx - nx
            qy = gy - ny
            cg = qx * qx + qy * qy - ln_dd
            blk = cg <= 0.0
            ex = x - gx
            ey = y - gy
            if inverse:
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
            rel = use & finite
            live = rel & ~over & (~blk | keep_b)
            special_l = use & (~finite | over | (live & err))
            blocked_l = rel & ~over & blk
            r2 = 2.0 * rho
            # -- every slot, grouped by agent
            o = p.order
            seg = p.seg
            val = np.concatenate([valid_s, live])[o]
            vv = np.concatenate([v_s, rho * rho])[o]
            gxv = np.concatenate([x_s, r2 * grx])[o]
            gyv = np.concatenate([y_s, r2 * gry])[o]
            special = (
                np.bincount(seg, weights=np.concatenate([special_s, special_l])[o], minlength=n) > 0
            )
            blocked = (
                np.bincount(seg, weights=np.concatenate([blocked_s, blocked_l])[o], minlength=n) > 0
            )
            m = np.full(n, -math.inf)
            if p.starts_has.shape[0]:
                m[p.has] = np.maximum.reduceat(np.where(val, vv, -math.inf), p.starts_has)
            nonfinite = val & ~(np.isfinite(vv) & np.isfinite(gxv) & np.isfinite(gyv))
            special |= np.bincount(seg, weights=nonfinite, minlength=n) > 0
            special |= ~(m > 0.0) | ~np.isfinite(m)
            w = np.where(val, vv / m[seg], 1.0)
            wd1 = _pow(w, dm1)
            ssum = np.bincount(seg, weights=np.where(val, wd1 * w, 0.0), minlength=n)
            sx = np.bincount(seg, weights=np.where(val, wd1 * gxv, 0.0), minlength=n)
            sy = np.bincount(seg, weights=np.where(val, wd1 * gyv, 0.0), minlength=n)
            ss = np.where(special, 1.0, ssum)
            scale = _pow(ss, e_scale)
            v = m * _pow(ss, e_v)
            dvx = scale * sx
            dvy = scale * sy
            # -- the control law (PaperLaw.step) for the ordinary agents
            theta = pth
            u = ks * _map(math.tanh, _map(math.hypot, px - gxs, py - gys))
            dt_prev = np.where(np.isnan(t_prev), 0.0, t - t_prev)
            held = _map(math.hypot, dvx, dvy) < hold
            phi = np.where(held, theta, _map(math.atan2, -dvy, -dvx))
            if mode == 1:
                ok = ~held & ~np.isnan(phi_prev) & (dt_prev > 0.0)
                phi_dot = np.where(ok, _wrap(phi - phi_prev) / dt_prev, 0.0)
            else:
                phi_dot = np.zeros(n)
            omega = neg_lams * _wrap(theta - phi) + phi_dot
            status = np.where(blocked, kernel.BLOCKED, 0) | np.where(held, kernel.HOLD, 0)
            big_v = np.where(np.isfinite(v), v / (1.0 + v), 1.0)
        normal = ~special
        cu[normal] = u[normal]
        com[normal] = omega[normal]
        cv[normal] = big_v[normal]
        cphi[normal] = phi[normal]
        cst[normal] = status[normal]
        phi_prev[normal] = np.where(held, math.nan, phi)[normal]
        t_prev[normal] = t
        one = getattr(kernel.command, "py_func", kernel.command)  # no compile for a rare agent
        agents = (gxs, gys, ks, neg_lams)
        static = (st_off, st_px, st_py, st_dd, st_s, st_cg, st_a, st_b, st_icg, st_err)
        links = (ln_off, ln_dd)
        for i in np.flatnonzero(special).tolist():
            one(
                i, t, px, py, pth, use, hx, hy, agents, static, links, inverse, mode, hold, dm1,
                e_scale, e_v, phi_prev, t_prev, scr[0], (prev_hx, prev_hy, prev_has), cu, com,
                cv, cphi, cst,
            )  # fmt: skip


def sense(
    px: F64,
    py: F64,
    ln_i: Any,
    ln_j: Any,
    r2: float,
    up: BoolA,
    hx: F64,
    hy: F64,
    noise: float,
    nbuf: F64,
    npos: Any,
) -> None:
    """kernel.sense across links with numpy: hx, hy written where a link is up alone (the
    others keep the position last heard)."""
    dx = px[ln_i] - px[ln_j]
    dy = py[ln_i] - py[ln_j]
    up[:] = dx * dx + dy * dy < r2
    if bool(up.all()):
        src = ln_j
        if noise > 0.0:
            pos = int(npos[0])
            draws = nbuf[pos : pos + 2 * src.shape[0]]
            hx[:] = px[src] + draws[0::2]
            hy[:] = py[src] + draws[1::2]
            npos[0] = pos + 2 * src.shape[0]
        else:
            hx[:] = px[src]
            hy[:] = py[src]
        return
    idx = np.flatnonzero(up)
    src = ln_j[idx]
    if noise > 0.0:
        pos = int(npos[0])
        draws = nbuf[pos : pos + 2 * idx.shape[0]]
        hx[idx] = px[src] + draws[0::2]
        hy[idx] = py[src] + draws[1::2]
        npos[0] = pos + 2 * idx.shape[0]
    else:
        hx[idx] = px[src]
        hy[idx] = py[src]


def remember(
    t: float,
    dt: float,
    up: BoolA,
    use: BoolA,
    mem_t: F64,
    timeout: float,
    age_sum: Any,
    age_n: Any,
    age_max: Any,
    sent: Any,
    age: Any,
) -> None:
    """kernel.remember across links with numpy."""
    mem_t[up] = t
    sent += up
    with np.errstate(invalid="ignore"):
        a = t - mem_t
        ok = a <= timeout
        steps = np.where(ok, np.floor(a / dt + 0.5), 0.0).astype(np.int64)
    use[:] = ok
    age[:] = steps
    age_sum += steps
    age_n += ok
    np.maximum(age_max, steps, out=age_max)


def advance(px: F64, py: F64, pth: F64, cu: F64, com: F64, dt: float) -> None:
    with np.errstate(all="ignore"):
        theta = pth.copy()
        a = com * dt
        small = np.abs(a) < kernel.SMALL
        a2 = a * a
        h = _map(math.sin, 0.5 * a)
        s = np.where(small, 1.0 - a2 / 6.0, _map(math.sin, a) / a)
        c = np.where(small, a * (0.5 - a2 / 24.0), 2.0 * h * h / a)
        ct = _map(math.cos, theta)
        st = _map(math.sin, theta)
        d = cu * dt
        px += d * (ct * s - st * c)
        py += d * (st * s + ct * c)
        pth[:] = _wrap(theta + a)


def scan(
    px: F64,
    py: F64,
    up: BoolA,
    prev_up: BoolA,
    reached: BoolA,
    pr_a: Any,
    pr_b: Any,
    pr_dd: F64,
    ob_a: Any,
    ob_px: F64,
    ob_py: F64,
    ob_dd: F64,
    rg_px: float,
    rg_py: float,
    rg_dd: F64,
    proximity: BoolA,
    gxs: F64,
    gys: F64,
    tol: float,
    stop_when_done: bool,
    mins: F64,
    viol: tuple[BoolA, BoolA, BoolA],
    rec: bool,
    ca: F64,
    co: F64,
    cr: F64,
) -> bool:
    """kernel.scan across pairs with numpy."""
    with np.errstate(all="ignore"):
        dx = px[pr_a] - px[pr_b]
        dy = py[pr_a] - py[pr_b]
        c_a = dx * dx + dy * dy - pr_dd
        dx = px[ob_a] - ob_px
        dy = py[ob_a] - ob_py
        c_o = 1.0 * (dx * dx + dy * dy - ob_dd)
        dx = px - rg_px
        dy = py - rg_py
        c_r = -1.0 * (dx * dx + dy * dy - rg_dd)
        err = np.hypot(px - gxs, py - gys)
    if rec:
        ca[:] = c_a
        co[:] = c_o
        cr[:] = c_r
    neg_a, neg_o, neg_r = viol
    c_rp = c_r[proximity]
    na = ~(c_a >= 0.0)
    no = ~(c_o >= 0.0)
    nr = proximity & ~(c_r >= 0.0)
    quiet = not (np.isnan(c_a).any() or np.isnan(c_o).any() or np.isnan(c_r).any())
    quiet = quiet and bool(np.array_equal(na, neg_a) and np.array_equal(no, neg_o))
    quiet = quiet and bool(np.array_equal(nr, neg_r))
    neg_a[:] = na
    neg_o[:] = no
    neg_r[:] = nr
    quiet = quiet and bool(np.array_equal(up, prev_up))
    prev_up[:] = up
    near = err <= tol * kernel.NEAR
    quiet = quiet and not bool((near & ~reached).any()) and not bool(np.isnan(err).any())
    if stop_when_done and bool(near.all()):
        quiet = False
    if quiet:
        if c_a.shape[0]:
            mins[0] = min(mins[0], float(c_a.min()))
        if c_o.shape[0]:
            mins[1] = min(mins[1], float(c_o.min()))
        if c_rp.shape[0]:
            mins[2] = min(mins[2], float(c_rp.min()))
    return quiet


def make_run(plan: Plan) -> Any:
    """kernel.run around these numpy steps, for ``plan``."""
    cmds = Commands(Prepared(plan), plan.ln_i)
    return kernel.rebind(
        kernel.run, sense=sense, remember=remember, commands=cmds, scan=scan, advance=advance
    )
