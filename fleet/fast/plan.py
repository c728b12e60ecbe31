"""A scenario as flat arrays: what the fast engine's kernels read.

Every constant is computed here with the same float operations, in the same order, as
:mod:`agent.params`, :mod:`agent.lbf`, :class:`~fleet.core.geometry.RangeFilter` and
:class:`~fleet.supervisor.monitor.Monitor` compute it, so that the kernels make the same floats.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from fleet.core.config import Scenario

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

#: phi-dot methods as the kernels' small ints (as agent.lbf's _PHI_DOT_MODES)
PHI_DOT_MODES = {"zero": 0, "finite_difference": 1, "analytic": 2}


def unsupported(sc: Scenario, numba: bool) -> str | None:
    """The first option of ``sc`` the fast engine does not implement (with numba, or with
    numpy alone), named as in the TOML file, or None when it runs the whole scenario.

    The fast engine's radio is the perfect one (world/radio.py with nothing between the range
    filter and the receiver: every link in range delivers its position now); the agents'
    neighbour memory (agent/memory.py) it does implement."""
    if sc.links.active:
        return "[links] (the link model)"
    if sc.faults:
        return "[[faults]]"
    laws = {sc.controller.law} | {a.law for a in sc.agents if a.law is not None}
    if laws != {"paper"}:
        return 'controller.law (a law other than "paper")'
    if sc.controller.phi_dot == "analytic" and not numba:
        return "controller.phi_dot = \"analytic\" without numba (pip install -e '.[fast]')"
    return None


@dataclass
class Plan:
    """The scenario's constants, config order throughout (agent n is ``sc.ids[n]``)."""

    n: int
    # agents
    gx: F64
    gy: F64
    k: F64
    neg_lam: F64
    # static circles of each agent (region if encoded, then obstacles), agent n's are
    # st_off[n]:st_off[n+1]; the goal side as lbf_eval computes it: cg, a = kg*gcg_x,
    # b = kg*gcg_y, 1/cg (a, b, icg are 0 where the circle blocks the goal, cg <= 0)
    st_off: I64
    st_px: F64
    st_py: F64
    st_dd: F64
    st_s: F64
    st_cg: F64
    st_a: F64
    st_b: F64
    st_icg: F64
    st_err: npt.NDArray[np.bool_]  # computing kg raised in lbf_eval (inverse, cg*cg == 0)
    # the allowed links i <- j in RangeFilter order: grouped by hearer, agent n's are
    # ln_off[n]:ln_off[n+1]; ln_i, ln_j the indices, ln_dd = (r_i + r_j)^2
    ln_off: I64
    ln_i: I64
    ln_j: I64
    ln_dd: F64
    r2: float  # (2 R0)^2
    # controller constants
    inverse: bool
    mode: int
    hold: float
    dm1: float
    e_scale: float
    e_v: float
    # the monitor: agent pairs (layout order), (agent, obstacle) pairs, region per agent
    pr_a: I64
    pr_b: I64
    pr_dd: F64
    ob_a: I64
    ob_px: F64
    ob_py: F64
    ob_dd: F64
    rg_px: float
    rg_py: float
    rg_dd: F64
    proximity: npt.NDArray[np.bool_]
    tol: float
    # the agents' neighbour memory: [network] neighbour_timeout
    timeout: float
    # the world
    noise: float  # [sensing] position_noise
    dt: float
    x0: F64
    y0: F64
    th0: F64


def _f(values: list[float]) -> F64:
    return np.array(values, dtype=np.float64)


def _i(values: list[int]) -> I64:
    return np.array(values, dtype=np.int64)


def make_plan(sc: Scenario) -> Plan:
    ids = list(sc.ids)
    index = {a: n for n, a in enumerate(ids)}
    agents = sc.agents
    inverse = sc.controller.barrier == "inverse"
    delta = sc.controller.delta
    st: list[tuple[float, float, float, float, float, float, float, float, bool]] = []
    st_off = [0]
    for a in agents:
        gx, gy = a.goal[0], a.goal[1]
        circles: list[tuple[float, float, float, float]] = []
        if a.proximity:
            circles.append(
                (sc.region.center[0], sc.region.center[1], sc.region.R0 - a.radius, -1.0)
            )
        for ob in sc.obstacles:
            circles.append((ob.center[0], ob.center[1], a.radius + ob.radius, 1.0))
        for px, py, d, s in circles:
            dd = d * d
            qx = gx - px
            qy = gy - py
            cg = s * (qx * qx + qy * qy - dd)
            ca = cb = icg = 0.0
            err = False
            if cg > 0.0:
                gcgx = 2.0 * s * qx
                gcgy = 2.0 * s * qy
                if inverse:
                    if cg * cg == 0.0:
                        err = True
                        kg = 0.0
                    else:
                        kg = -1.0 / (cg * cg)
                else:
                    kg = -1.0 / cg
                ca = kg * gcgx
                cb = kg * gcgy
                icg = 1.0 / cg
            st.append((px, py, dd, s, cg, ca, cb, icg, err))
        st_off.append(len(st))
    pairs = sc.hearing_pairs()
    rad = [a.radius for a in agents]
    ln_off = [0]
    ln_i: list[int] = []
    ln_j: list[int] = []
    ln_dd: list[float] = []
    for i, j in pairs:  # grouped by hearer, in config order (Scenario.hearing_pairs)
        n = index[i]
        while len(ln_off) <= n:
            ln_off.append(len(ln_i))
        if len(ln_off) != n + 1:
            raise AssertionError("hearing pairs not grouped by hearer in config order")
        jj = index[j]
        d = rad[n] + rad[jj]
        ln_i.append(n)
        ln_j.append(jj)
        ln_dd.append(d * d)
    while len(ln_off) <= len(agents):
        ln_off.append(len(ln_i))
    # every agent pair (a < b, index order) and (agent, obstacle) pair, for the kernels' scans
    na = len(ids)
    pr_a = [a_ for a_ in range(na) for _ in range(a_ + 1, na)]
    pr_b = [b_ for a_ in range(na) for b_ in range(a_ + 1, na)]
    pr_dd = []
    for a_, b_ in zip(pr_a, pr_b, strict=True):
        d = rad[a_] + rad[b_]
        pr_dd.append(d * d)
    ob_a: list[int] = []
    ob_px: list[float] = []
    ob_py: list[float] = []
    ob_dd: list[float] = []
    for i, m in ((i, m) for i in ids for m in range(len(sc.obstacles))):
        a_ = index[i]
        ob = sc.obstacles[m]
        d = rad[a_] + ob.radius
        ob_a.append(a_)
        ob_px.append(ob.center[0])
        ob_py.append(ob.center[1])
        ob_dd.append(d * d)
    rg_dd = []
    for r in rad:
        d = sc.region.R0 - r
        rg_dd.append(d * d)
    wr = 2.0 * sc.region.R0
    return Plan(
        n=len(ids),
        gx=_f([a.goal[0] for a in agents]),
        gy=_f([a.goal[1] for a in agents]),
        k=_f([a.k for a in agents]),
        neg_lam=_f([-a.lam for a in agents]),
        st_off=_i(st_off),
        st_px=_f([c[0] for c in st]),
        st_py=_f([c[1] for c in st]),
        st_dd=_f([c[2] for c in st]),
        st_s=_f([c[3] for c in st]),
        st_cg=_f([c[4] for c in st]),
        st_a=_f([c[5] for c in st]),
        st_b=_f([c[6] for c in st]),
        st_icg=_f([c[7] for c in st]),
        st_err=np.array([c[8] for c in st], dtype=np.bool_),
        ln_off=_i(ln_off),
        ln_i=_i(ln_i),
        ln_j=_i(ln_j),
        ln_dd=_f(ln_dd),
        r2=wr * wr,
        inverse=inverse,
        mode=PHI_DOT_MODES[sc.controller.phi_dot],
        hold=sc.controller.hold_gradient,
        dm1=delta - 1.0,
        e_scale=1.0 / delta - 1.0,
        e_v=1.0 / delta,
        pr_a=_i(pr_a),
        pr_b=_i(pr_b),
        pr_dd=_f(pr_dd),
        ob_a=_i(ob_a),
        ob_px=_f(ob_px),
        ob_py=_f(ob_py),
        ob_dd=_f(ob_dd),
        rg_px=sc.region.center[0],
        rg_py=sc.region.center[1],
        rg_dd=_f(rg_dd),
        proximity=np.array([a.proximity for a in agents], dtype=np.bool_),
        tol=sc.run.goal_tolerance,
        timeout=sc.network.neighbour_timeout,
        noise=sc.sensing.position_noise,
        dt=sc.run.dt,
        x0=_f([a.start[0] for a in agents]),
        y0=_f([a.start[1] for a in agents]),
        th0=_f([a.start_heading() for a in agents]),
    )
