"""The fast engine's driver: the kernels run the quiet steps, the real Monitor the rest.

A step is *quiet* when :meth:`Monitor.observe` would emit no event for it and change none
of its state but the minima: the same constraints violated as the step before (usually
none), the same links up, no agent newly near its goal (and, with ``stop_when_done``, not
every agent near it). The kernels run quiet steps in a loop and stop
at the first step that is not quiet; the driver gives that step (and always the last one) to
the same :class:`~fleet.supervisor.monitor.Monitor` ``run_sim`` uses, so the events, counts
and the stopping decision come from one place. Recorded steps are written from the kernels'
row buffers, a batch at a time.

The agents' neighbour memory (agent/memory.py) is the kernels' too (:func:`kernel.remember`):
a neighbour out of range is used at its last position for ``[network] neighbour_timeout``.
That changes no event (behind the perfect radio a link is "up" exactly when it is in range),
so it changes no quiet step; the age statistics of the positions used, which the monitor
counts at every step, the kernels count instead, and the driver hands them to the monitor.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any, cast

import numpy as np

from fleet.core.config import Scenario
from fleet.core.control import Command
from fleet.core.errors import BadInputError
from fleet.core.wire import LinkCount, Step
from fleet.fast import kernel
from fleet.fast.plan import Plan, make_plan, unsupported
from fleet.record.writer import Recorder
from fleet.result import SimResult, WatchesMonitor
from fleet.supervisor.monitor import GOAL_REACHED, Monitor, StepCheck

#: the row buffers hold about this many values (8 bytes each) between two record writes
ROW_BUDGET = 1 << 20
#: steps a kernel call may run before returning (progress, Ctrl-C): about this much work
CALL_WORK = 1 << 22
#: from this many agents on, the compiled engine computes the commands across threads; off
#: unless FLEET_FAST_PARALLEL_AGENTS sets it. On this 2-core machine with the other core
#: free, threads take N = 50 from ~100 to ~65 us a step and N = 1000 from ~37 to ~22 ms; with
#: the other core busy (as here, most of the time) they lose by up to 10x: each step's
#: barrier waits for a thread the scheduler has put aside.
PARALLEL_AGENTS = int(os.environ.get("FLEET_FAST_PARALLEL_AGENTS", "0")) or 1 << 62


def _row_values(plan: Plan) -> int:
    return int(8 * plan.n + 3 * plan.ln_j.shape[0] + plan.pr_a.shape[0] + plan.ob_a.shape[0])


class _Buffers:
    """The kernels' state and row buffers, all numpy arrays."""

    def __init__(self, plan: Plan, rows: int, parallel: bool, rec: bool) -> None:
        n = plan.n
        nl = plan.ln_j.shape[0]
        f = np.float64
        self.px = plan.x0.copy()
        self.py = plan.y0.copy()
        self.pth = plan.th0.copy()
        self.up = np.ones(nl, dtype=np.bool_)
        self.hx = np.zeros(nl, dtype=f)
        self.hy = np.zeros(nl, dtype=f)
        self.noise = plan.noise
        self.nbuf = np.zeros(max(1 << 16, 8 * nl) if plan.noise > 0.0 else 0, dtype=f)
        self.npos = np.full(1, self.nbuf.shape[0], dtype=np.int64)  # empty: refill first
        # the neighbour memory: links used, time of the last delivery (NaN: none yet), and
        # the run's per-link counts (the monitor's age statistics, the radio's messages)
        self.use = np.zeros(nl, dtype=np.bool_)
        self.mem_t = np.full(nl, math.nan, dtype=f)
        self.age_sum = np.zeros(nl, dtype=np.int64)  # in steps
        self.age_n = np.zeros(nl, dtype=np.int64)
        self.age_max = np.zeros(nl, dtype=np.int64)
        self.sent = np.zeros(nl, dtype=np.int64)
        self.prev_up = np.ones(nl, dtype=np.bool_)
        self.reached = np.zeros(n, dtype=np.bool_)
        self.mins = np.full(3, math.inf, dtype=f)
        # the constraints violated at the last step computed: the monitor's violated set
        self.viol = (
            np.zeros(plan.pr_a.shape[0], dtype=np.bool_),
            np.zeros(plan.ob_a.shape[0], dtype=np.bool_),
            np.zeros(n, dtype=np.bool_),
        )
        self.phi_prev = np.full(n, math.nan, dtype=f)
        self.t_prev = np.full(n, math.nan, dtype=f)
        st_n = np.diff(plan.st_off)
        ln_n = np.diff(plan.ln_off)
        width = int((st_n + ln_n).max()) if n else 1
        depth = n if parallel else 1
        self.scr = np.zeros((depth, 6, max(width, 1)), dtype=f)
        self.prev_hx = np.zeros(nl, dtype=f)
        self.prev_hy = np.zeros(nl, dtype=f)
        self.prev_has = np.zeros(nl, dtype=np.bool_)
        self.cu = np.zeros(n, dtype=f)
        self.com = np.zeros(n, dtype=f)
        self.rx = np.zeros((rows, n), dtype=f)
        self.ry = np.zeros_like(self.rx)
        self.rth = np.zeros_like(self.rx)
        self.ru = np.zeros_like(self.rx)
        self.rom = np.zeros_like(self.rx)
        self.rv = np.zeros_like(self.rx)
        self.rphi = np.zeros_like(self.rx)
        self.rst = np.zeros((rows, n), dtype=np.int64)
        self.rup = np.zeros((rows, nl), dtype=np.bool_)
        self.ruse = np.zeros((rows, nl), dtype=np.bool_)
        self.rage = np.zeros((rows, nl), dtype=np.int64)  # ages in steps
        crow = rows if rec else 1
        self.rca = np.zeros((crow, plan.pr_a.shape[0]), dtype=f)
        self.rco = np.zeros((crow, plan.ob_a.shape[0]), dtype=f)
        self.rcr = np.zeros((crow, n), dtype=f)


def _args(plan: Plan, b: _Buffers, stop_when_done: bool, rec: bool) -> tuple[Any, ...]:
    """Everything after ``(k0, last, resume, chunk)`` in kernel.run's order."""
    p = plan
    return (
        stop_when_done, rec, p.dt, b.px, b.py, b.pth, b.up, b.hx, b.hy, b.noise, b.nbuf,
        b.npos, b.use, b.mem_t, p.timeout, b.age_sum, b.age_n, b.age_max, b.sent, b.prev_up,
        b.reached, b.mins,
        b.viol, b.phi_prev, b.t_prev, p.gx, p.gy, p.k, p.neg_lam, p.st_off, p.st_px, p.st_py,
        p.st_dd, p.st_s, p.st_cg, p.st_a, p.st_b, p.st_icg, p.st_err, p.ln_off, p.ln_i,
        p.ln_j, p.ln_dd, p.r2, p.inverse, p.mode, p.hold, p.dm1, p.e_scale, p.e_v, p.pr_a,
        p.pr_b, p.pr_dd, p.ob_a, p.ob_px, p.ob_py, p.ob_dd, p.rg_px, p.rg_py, p.rg_dd,
        p.proximity, p.tol, b.scr, b.prev_hx, b.prev_hy, b.prev_has, b.cu, b.com, b.rx, b.ry,
        b.rth, b.ru, b.rom, b.rv, b.rphi, b.rst, b.rup, b.ruse, b.rage, b.rca, b.rco, b.rcr,
    )  # fmt: skip


class _Heard:
    """Each agent's neighbours used at a step and their ages (run_sim's ``heard`` and
    ``ages``) from the kernels' per-link flags, cheaply: the lists rebuilt only when the
    links used change, and the ages of the positions held (used out of range) only; a
    position of a link in range is delivered now, so its age is 0 steps."""

    def __init__(self, plan: Plan, ids: list[int]) -> None:
        off = plan.ln_off.tolist()
        jj = plan.ln_j.tolist()
        self._off = off
        self._links = [[(m, ids[jj[m]]) for m in range(off[a], off[a + 1])] for a in range(plan.n)]
        self._ln_i = plan.ln_i
        self._key: list[bool] | None = None
        self._heard: list[list[int]] = []
        self._fresh: list[list[int]] = []

    def heard(self, use: list[bool]) -> list[list[int]]:
        if use != self._key:
            self._key = use
            self._heard = [[j for m, j in links if use[m]] for links in self._links]
            self._fresh = [[0] * len(h) for h in self._heard]
        return self._heard

    def ages(self, use: list[bool], held: Any, age: Any) -> list[list[int]]:
        """After :meth:`heard` of ``use``: the ages, ``held`` the links used out of range
        (a bool array, or None: none), ``age`` the ages per link (an array)."""
        if held is None:
            return self._fresh
        out = list(self._fresh)
        off = self._off
        for a in np.unique(self._ln_i[held]).tolist():
            lo, hi = off[a], off[a + 1]
            used = use[lo:hi]
            out[a] = [v for v, u in zip(age[lo:hi].tolist(), used, strict=True) if u]
        return out

    def row(self, b: _Buffers, row: int) -> tuple[list[list[int]], list[list[int]]]:
        """The heard lists and ages of row ``row`` of the buffers."""
        held = np.logical_and(b.ruse[row], ~b.rup[row])
        if not held.any():
            up = b.rup[row].tolist()
            return self.heard(up), self.ages(up, None, b.rage[row])
        use = b.ruse[row].tolist()
        return self.heard(use), self.ages(use, held, b.rage[row])


def _least_and_near(
    plan: Plan, near_c: float, ca: Any, co: Any
) -> tuple[list[float], list[float], list[tuple[int, int, float]], list[tuple[int, int, float]]]:
    """From a row of every pair's c (agents, then (agent, obstacle)): per agent its least c
    over the agents and over the obstacles, and the near pairs, as the monitor gives them."""
    n = plan.n
    m_a = np.full(n, math.inf)
    with np.errstate(invalid="ignore"):
        np.minimum.at(m_a, plan.pr_a, ca)
        np.minimum.at(m_a, plan.pr_b, ca)
    hit = np.flatnonzero(~(ca >= near_c))
    near = list(
        zip(plan.pr_a[hit].tolist(), plan.pr_b[hit].tolist(), ca[hit].tolist(), strict=True)
    )
    m = co.shape[0] // n if n else 0
    grid = co.reshape(n, m)
    m_o = grid.min(axis=1) if m else np.full(n, math.inf)
    ha, hm = np.nonzero(~(grid >= near_c))
    near_o = list(zip(ha.tolist(), hm.tolist(), grid[ha, hm].tolist(), strict=True))
    return m_a.tolist(), m_o.tolist(), near, near_o


class _StepWriter:
    """Builds the record's Step messages from row buffers, cheaply: one ``tolist`` per
    buffer and batch, and the heard lists rebuilt only when the links used change."""

    def __init__(self, sc: Scenario, recorder: Recorder, heard: _Heard, plan: Plan) -> None:
        self.recorder = recorder
        self.dt = sc.run.dt
        self.ids = list(sc.ids)
        self._h = heard
        self._plan = plan
        self._near_c = sc.record.near_c

    def write(self, b: _Buffers, k0: int, rows: int) -> None:
        """Rows ``0:rows`` as the quiet steps ``k0, k0 + 1, ...`` (no events)."""
        if rows <= 0:
            return
        xs = b.rx[:rows].tolist()
        ys = b.ry[:rows].tolist()
        ths = b.rth[:rows].tolist()
        us = b.ru[:rows].tolist()
        oms = b.rom[:rows].tolist()
        vs = b.rv[:rows].tolist()
        phis = b.rphi[:rows].tolist()
        sts = b.rst[:rows].tolist()
        ups = b.rup[:rows].tolist()
        # the links used are the links up but on a row with a position held (out of range)
        held = np.logical_and(b.ruse[:rows], ~b.rup[:rows])
        held_rows = set(np.flatnonzero(held.any(axis=1)).tolist())
        crs = b.rcr[:rows].tolist()
        write = self.recorder.write_step
        dt = self.dt
        h = self._h
        for r in range(rows):
            k = k0 + r
            up = ups[r]
            if r in held_rows:
                use = b.ruse[r].tolist()
                heard = h.heard(use)
                ages = h.ages(use, held[r], b.rage[r])
            else:
                heard = h.heard(up)
                ages = h.ages(up, None, b.rage[r])
            cmd = list(zip(us[r], oms[r], vs[r], phis[r], sts[r], strict=True))
            m_a, m_o, near, near_o = _least_and_near(self._plan, self._near_c, b.rca[r], b.rco[r])
            write(
                Step(
                    k=k,
                    t=k * dt,
                    x=xs[r],
                    y=ys[r],
                    theta=ths[r],
                    cmd=cast(list[Command], cmd),
                    heard=heard,
                    links=up,
                    age_steps=ages,
                    stopped=[],
                    min_c_agents=m_a,
                    min_c_obstacles=m_o,
                    c_region=crs[r],
                    near=near,
                    near_obstacles=near_o,
                )
            )

    def write_checked(
        self,
        b: _Buffers,
        k: int,
        row: int,
        up: list[bool],
        heard: list[list[int]],
        ages: list[list[int]],
        check: StepCheck,
    ) -> None:
        """The step the monitor observed, with its constraint values and events."""
        cmd = cast(
            list[Command],
            list(
                zip(
                    b.ru[row].tolist(),
                    b.rom[row].tolist(),
                    b.rv[row].tolist(),
                    b.rphi[row].tolist(),
                    b.rst[row].tolist(),
                    strict=True,
                )
            ),
        )
        step = Step(
            k=k,
            t=k * self.dt,
            x=b.rx[row].tolist(),
            y=b.ry[row].tolist(),
            theta=b.rth[row].tolist(),
            cmd=cmd,
            heard=heard,
            links=up,
            age_steps=ages,
            stopped=[],
            min_c_agents=check.min_c_agents,
            min_c_obstacles=check.min_c_obstacles,
            c_region=check.c_region,
            near=check.near,
            near_obstacles=check.near_obstacles,
        )
        self.recorder.write_step(step, check.events)


RunFn = Callable[..., tuple[int, int, int]]


def run_fast(
    sc: Scenario,
    recorder: Recorder | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    backend: str = "auto",
) -> SimResult:
    """Run ``sc`` as :func:`fleet.sim.run_sim` does, with the fast engine.

    ``backend``: "numba" (the compiled kernels; needs the ``fast`` extra), "numpy" (numpy
    across agents and links), or "auto" (numba when it is installed)."""
    from fleet.fast import vector

    if backend == "auto":
        backend = "numba" if kernel.HAVE_NUMBA else "numpy"
    if backend == "numba" and not kernel.HAVE_NUMBA:
        raise RuntimeError("the numba backend needs numba: pip install -e '.[fast]'")
    missing = unsupported(sc, numba=backend == "numba")
    if missing is not None:
        raise BadInputError(f"the fast engine's {backend} backend does not support {missing}")
    plan = make_plan(sc)
    rec = recorder is not None
    parallel = backend == "numba" and plan.n >= PARALLEL_AGENTS
    run: RunFn
    if backend == "numba":
        run = kernel.run_par if parallel else kernel.run
    elif backend == "numpy":
        run = vector.make_run(plan)
    else:
        raise ValueError(f"unknown fast backend {backend!r}")
    row_values = _row_values(plan)
    rows = max(1, min(256, ROW_BUDGET // max(row_values, 1))) if rec else 1
    b = _Buffers(plan, rows, parallel, rec)
    args = _args(plan, b, sc.run.stop_when_done, rec)
    chunk = max(1, CALL_WORK // max(row_values + int(plan.ln_j.shape[0]), 1))
    if not rec and backend == "numpy":
        chunk = 1 << 30
    monitor = Monitor(sc)
    if isinstance(progress, WatchesMonitor):
        progress.watch(monitor)
    ids = list(sc.ids)
    heard_of = _Heard(plan, ids)
    writer = _StepWriter(sc, recorder, heard_of, plan) if recorder is not None else None
    index = {a: n for n, a in enumerate(ids)}
    last = sc.steps
    dt = sc.run.dt
    stop_when_done = sc.run.stop_when_done
    reason = "horizon"
    k = 0
    resume = False
    next_progress = 0
    rng = np.random.default_rng(sc.run.seed)  # WorldModel's: the same noise, in order
    need = 2 * int(plan.ln_j.shape[0])
    while True:
        if b.noise > 0.0 and int(b.npos[0]) + need > b.nbuf.shape[0]:
            rest = b.nbuf.shape[0] - int(b.npos[0])
            b.nbuf[:rest] = b.nbuf[int(b.npos[0]) :]
            b.nbuf[rest:] = rng.normal(0.0, b.noise, b.nbuf.shape[0] - rest)
            b.npos[0] = 0
        code, k_at, rows_used = run(k, last, resume, chunk, *args)
        k_first = k + 1 if resume else k
        if code == kernel.EVENT:
            if writer is not None:
                writer.write(b, k_first, rows_used - 1)
            k = k_at
            row = rows_used - 1
            poses = list(zip(b.px.tolist(), b.py.tolist(), b.pth.tolist(), strict=True))
            up = b.up.tolist()
            heard, ages = heard_of.row(b, row)
            check = monitor.observe(
                k,
                k * dt,
                poses,
                dict(zip(ids, heard, strict=True)),
                up,
                age_steps=dict(zip(ids, ages, strict=True)),
                stopped=[],
                dead=[],
            )
            for ev in check.events:
                if ev.kind == GOAL_REACHED:
                    b.reached[index[ev.agents[0]]] = True
            if writer is not None:
                writer.write_checked(b, k, row, up, heard, ages, check)
            if progress is not None and k >= next_progress:
                progress(k, last)
                next_progress = (k // 200 + 1) * 200
            if stop_when_done and monitor.all_reached():
                reason = "all_reached"
                break
            if k >= last:
                break
            resume = True
        else:
            if writer is not None:
                writer.write(b, k_first, rows_used)
            k = k_at
            resume = False
            if progress is not None and k >= next_progress:
                progress(k, last)
                next_progress = (k // 200 + 1) * 200
    # the quiet steps' minima (the monitor saw only the others)
    mins = b.mins.tolist()
    monitor.min_c_agents = min(monitor.min_c_agents, mins[0])
    monitor.min_c_obstacles = min(monitor.min_c_obstacles, mins[1])
    monitor.min_c_region = min(monitor.min_c_region, mins[2])
    # the age statistics of every step, counted by the kernels in step order as the monitor
    # counts them (the monitor's own, of the steps it saw, are a part of them)
    monitor.set_link_ages(b.age_sum.tolist(), b.age_n.tolist(), b.age_max.tolist())
    # the perfect radio: a message a step on each link in range, every one delivered
    stats = monitor.link_stats([LinkCount(c, c, 0, 0) for c in b.sent.tolist()])
    positions = list(zip(b.px.tolist(), b.py.tolist(), strict=True))
    return SimResult(k + 1, reason, monitor, monitor.errors(positions), stats)
