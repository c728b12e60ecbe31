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
import threading
from collections.abc import Callable
from typing import Any, cast

import numpy as np

from fleet.core.config import Scenario
from fleet.core.control import Command
from fleet.core.errors import BadInputError
from fleet.core.faults import FaultSchedule
from fleet.core.wire import LinkCount, Step
from fleet.fast import kernel
from fleet.fast.arrays import (
    NEVER,
    RadioState,
    Rows,
    ScenarioArrays,
    State,
    air_streams,
    link_streams,
    n_links,
    new_radio_state,
    new_rows,
    new_state,
    row_values,
    scenario_arrays,
    set_link_params,
    shadow_streams,
    trace_steps,
    unsupported,
)
from fleet.record.writer import Recorder
from fleet.result import HearsCompiles, SimResult, WatchesMonitor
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


class _Heard:
    """Each agent's neighbours used at a step and their ages (run_sim's ``heard`` and
    ``ages``) from the kernels' per-link flags, cheaply: the lists rebuilt only when the
    links used change, and the ages only of the agents with a position used that is not of
    now (held out of range, or, with the link model, late); the others' are 0 steps."""

    def __init__(self, arrays: ScenarioArrays, ids: list[int]) -> None:
        off = arrays.law.ln_off.tolist()
        jj = arrays.radio.ln_j.tolist()
        self._off = off
        #: link m's hearing agent's slice is offsets[a]:offsets[a + 1]; link_agent[m] = a
        self.offsets = off
        self.link_agent = np.asarray(arrays.radio.ln_i, dtype=np.int64)
        self._links = [
            [(m, ids[jj[m]]) for m in range(off[a], off[a + 1])] for a in range(arrays.n)
        ]
        self._ln_i = arrays.radio.ln_i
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
        """After :meth:`heard` of ``use``: the ages, ``held`` the links whose position used
        is older than 0 steps (a bool array, or None: none), ``age`` the ages per link (an
        array)."""
        if held is None:
            return self._fresh
        out = list(self._fresh)
        off = self._off
        for a in np.unique(self._ln_i[held]).tolist():
            lo, hi = off[a], off[a + 1]
            used = use[lo:hi]
            out[a] = [v for v, u in zip(age[lo:hi].tolist(), used, strict=True) if u]
        return out

    def row(self, r: Rows, row: int) -> tuple[list[list[int]], list[list[int]]]:
        """The heard lists and ages of row ``row`` of the buffers."""
        held = _held(r.use[row], r.age[row])
        use = r.use[row].tolist()
        return self.heard(use), self.ages(use, held if held.any() else None, r.age[row])


def _held(use: Any, age: Any) -> Any:
    """The links whose position used is not of now (older than 0 steps): held out of range,
    or, with the link model, the newest that came through."""
    return np.logical_and(use, age > 0)


def _per_agent_sum(flags: Any, off: Any) -> Any:
    """Per row, each agent's count of the true ``flags`` of its links (``off[a]:off[a + 1]``,
    possibly empty)."""
    cs = np.zeros((flags.shape[0], flags.shape[1] + 1), dtype=np.int64)
    np.cumsum(flags, axis=1, out=cs[:, 1:])
    return cs[:, off[1:]] - cs[:, off[:-1]]


def _per_agent_max(values: Any, off: Any) -> Any:
    """Per row, the greatest of each agent's links' ``values`` (-1: an agent with none)."""
    out = np.full((values.shape[0], off.shape[0] - 1), -1, dtype=np.int64)
    some = np.flatnonzero(off[1:] > off[:-1])
    if some.shape[0] and values.shape[1]:
        out[:, some] = np.maximum.reduceat(values, off[some], axis=1)
    return out


def _commands(r: Rows, row: int) -> list[Command]:
    """The commands of row ``row``: (u, omega, V, phi, status) per agent."""
    cols = (r.u[row], r.omega[row], r.V[row], r.phi[row], r.status[row])
    return cast(list[Command], list(zip(*(c.tolist() for c in cols), strict=True)))


def _near_agents(b: Rows, r: int) -> list[tuple[int, int, float]]:
    """Row ``r``'s near agent pairs, as the monitor gives them (sorted by (a, b))."""
    lo = int(b.near_off[r])
    hi = int(b.near_off[r + 1])
    return list(
        zip(
            b.near_a[lo:hi].tolist(),
            b.near_b[lo:hi].tolist(),
            b.near_v[lo:hi].tolist(),
            strict=True,
        )
    )


def _obstacles(n: int, near_c: float, co: Any) -> tuple[list[float], list[tuple[int, int, float]]]:
    """From a row of every (agent, obstacle) pair's c: per agent its least c over the
    obstacles, and the near pairs, as the monitor gives them."""
    k = co.shape[0] // n if n else 0
    grid = co.reshape(n, k)
    m_o = grid.min(axis=1) if k else np.full(n, math.inf)
    ha, hm = np.nonzero(~(grid >= near_c))
    near_o = list(zip(ha.tolist(), hm.tolist(), grid[ha, hm].tolist(), strict=True))
    return m_o.tolist(), near_o


class _StepWriter:
    """Builds the record's Step messages from row buffers, cheaply: one ``tolist`` per
    buffer and batch, and the heard lists rebuilt only when the links used change."""

    def __init__(self, sc: Scenario, recorder: Recorder, heard: _Heard) -> None:
        self.recorder = recorder
        self.dt = sc.run.dt
        self.ids = list(sc.ids)
        self._h = heard
        self._near_c = sc.record.near_c
        self._off = np.asarray(heard.offsets, dtype=np.int64)
        self._ln_i = heard.link_agent
        #: the agents stopped (killed or frozen) now: ids, and a flag per agent
        self.stopped: list[int] = []
        self.stopped_row = np.zeros(len(self.ids), dtype=np.uint8)

    def write(self, b: Rows, k0: int, rows: int) -> None:
        """Rows ``0:rows`` as the quiet steps ``k0, k0 + 1, ...`` (no events): as columns
        straight from the buffers (:meth:`Recorder.write_rows`), a whole Step built only for
        the rows a sink draws."""
        if rows <= 0:
            return
        self.recorder.write_rows(self._columns(b, k0, rows), lambda r: self._step(b, k0, r, rows))

    def _columns(self, b: Rows, k0: int, rows: int) -> dict[str, Any]:
        """The record's columns of rows ``0:rows`` (see :mod:`fleet.record.columns`), copied:
        the batch keeps them while the buffers are written over."""
        n = len(self.ids)
        k = np.arange(k0, k0 + rows, dtype=np.int64)
        use = b.use[:rows]
        heard = _per_agent_sum(use, self._off)
        # the kernels' ages are 0 steps where a link is not used
        oldest = _per_agent_max(np.where(use, b.age[:rows], -1), self._off)
        cols: dict[str, Any] = {
            "k": k,
            "t": k * self.dt,
            "rtf": np.full(rows, math.nan),
            "late": np.full(rows, -1, dtype=np.int64),
            "x": b.x[:rows].copy(),
            "y": b.y[:rows].copy(),
            "theta": b.theta[:rows].copy(),
            "u": b.u[:rows].copy(),
            "omega": b.omega[:rows].copy(),
            "V": b.V[:rows].copy(),
            "phi": b.phi[:rows].copy(),
            "status": b.status[:rows].copy(),
            "stopped": np.tile(self.stopped_row, (rows, 1)),
            "away": np.zeros((rows, n), dtype=np.uint8),
            "heard": heard,
            "oldest": oldest,
            "min_c_agents": b.least[:rows].copy(),
            "c_region": b.c_region[:rows].copy(),
            "errors": [],
        }
        lo, hi = int(b.near_off[0]), int(b.near_off[rows])
        cols["near_n"] = np.diff(b.near_off[: rows + 1])
        cols["near_a"], cols["near_b"] = b.near_a[lo:hi].copy(), b.near_b[lo:hi].copy()
        cols["near_c"] = b.near_v[lo:hi].copy()
        m = b.c_obstacles.shape[1] // n if n else 0
        co = b.c_obstacles[:rows].reshape(rows, n, m)
        cols["min_c_obstacles"] = co.min(axis=2) if m else np.full((rows, n), math.inf)
        rr, aa, mm = np.nonzero(~(co >= self._near_c))
        cols["near_obstacles_n"] = np.bincount(rr, minlength=rows)
        cols["near_obstacles_a"], cols["near_obstacles_m"] = aa, mm
        cols["near_obstacles_c"] = co[rr, aa, mm]
        return cols

    def _step(self, b: Rows, k0: int, r: int, rows: int) -> Step:
        """Row ``r`` as a whole Step (with what each agent heard, and the links), for the
        sinks that draw it."""
        k = k0 + r
        heard, ages = self._h.row(b, r)
        m_o, near_o = _obstacles(len(self.ids), self._near_c, b.c_obstacles[r])
        return Step(
            k=k,
            t=k * self.dt,
            x=b.x[r].tolist(),
            y=b.y[r].tolist(),
            theta=b.theta[r].tolist(),
            cmd=_commands(b, r),
            heard=heard,
            links=b.up[r].tolist(),
            age_steps=ages,
            stopped=list(self.stopped),
            min_c_agents=b.least[r].tolist(),
            min_c_obstacles=m_o,
            c_region=b.c_region[r].tolist(),
            near=_near_agents(b, r),
            near_obstacles=near_o,
        )

    def write_checked(
        self,
        b: Rows,
        k: int,
        row: int,
        up: list[bool],
        heard: list[list[int]],
        ages: list[list[int]],
        check: StepCheck,
    ) -> None:
        """The step the monitor observed, with its constraint values and events."""
        step = Step(
            k=k,
            t=k * self.dt,
            x=b.x[row].tolist(),
            y=b.y[row].tolist(),
            theta=b.theta[row].tolist(),
            cmd=_commands(b, row),
            heard=heard,
            links=up,
            age_steps=ages,
            stopped=list(self.stopped),
            min_c_agents=check.min_c_agents,
            min_c_obstacles=check.min_c_obstacles,
            c_region=check.c_region,
            near=check.near,
            near_obstacles=check.near_obstacles,
        )
        self.recorder.write_step(step, check.events)


RunFn = Callable[..., tuple[int, int, int]]
#: a first call of the compiled loop that has run this long (s) is compiling it (a load from
#: numba's cache takes ~0.5 s, and a call's chunk of steps well under a second)
COMPILE_NOTICE_S = 3.0


def _kernel_run(
    sc: Scenario, arrays: ScenarioArrays, backend: str, threads: bool | None = None
) -> tuple[RunFn, str, bool]:
    """The loop for ``backend`` ("auto": numba when it is installed), the backend, and
    whether it runs the commands across threads (``threads``; None: from
    :data:`PARALLEL_AGENTS` agents on). Bad input for a scenario the backend cannot run."""
    from fleet.fast import vector

    if backend == "auto":
        backend = "numba" if kernel.HAVE_NUMBA else "numpy"
    if backend == "numba" and not kernel.HAVE_NUMBA:
        raise RuntimeError("the numba backend needs numba: pip install -e '.[fast]'")
    missing = unsupported(sc, numba=backend == "numba")
    if missing is not None:
        raise BadInputError(f"the fast engine's {backend} backend does not support {missing}")
    if backend == "numba":
        parallel = arrays.n >= PARALLEL_AGENTS if threads is None else threads
        parallel = parallel and not arrays.radio.air  # kernel.run_air has no threads
        return kernel.loop_for(arrays, parallel), backend, parallel
    if backend == "numpy":
        return vector.make_run(arrays), backend, False
    raise ValueError(f"unknown fast backend {backend!r}")


class _FastRun:
    """One run of the fast engine: the kernels' loop over the quiet steps, the monitor at the
    others, the record written from the row buffers."""

    def __init__(
        self,
        sc: Scenario,
        recorder: Recorder | None,
        progress: Callable[[int, int], None] | None,
        backend: str,
        threads: bool | None = None,
    ) -> None:
        self.sc = sc
        self.arrays = arrays = scenario_arrays(sc)
        self.run, backend, parallel = _kernel_run(sc, arrays, backend, threads)
        self.rec = rec = recorder is not None
        values = row_values(arrays)
        streams = link_streams(sc) if arrays.radio.model else None
        self.state: State = new_state(arrays, parallel, streams)
        self.rstate: RadioState = new_radio_state(
            arrays, shadow_streams(sc), air_streams(sc), sc.steps
        )
        self.rows: Rows = new_rows(
            arrays, max(1, min(256, ROW_BUDGET // max(values, 1))) if rec else 1, rec
        )
        self.chunk = max(1, CALL_WORK // max(values + n_links(arrays), 1))
        if not rec and backend == "numpy":
            self.chunk = 1 << 30
        self.monitor = Monitor(sc)
        if isinstance(progress, WatchesMonitor):
            progress.watch(self.monitor)
        self.progress = progress
        self.next_progress = 0
        self.ids = list(sc.ids)
        self.heard = _Heard(arrays, self.ids)
        self.writer = _StepWriter(sc, recorder, self.heard) if recorder is not None else None
        self.index = {a: n for n, a in enumerate(self.ids)}
        self.rng = np.random.default_rng(sc.run.seed)  # WorldModel's: the same noise, in order
        self.faults = FaultSchedule.for_scenario(sc)
        self.stopped: list[int] = []
        self.dead: list[int] = []
        self.pairs = list(sc.hearing_pairs())
        if self.faults:
            self.state.epoch[1] = 0  # set the faults of step 0 first
        #: [links] trace: the change points, and how many have been set
        self.trace = trace_steps(sc) if sc.links.trace else []
        self.traced = 0
        if self.trace:
            self.state.tr_next[0] = 0  # set the values of step 0 first

    def _faults_for(self, k: int) -> None:
        """Before the kernel computes step k: if a fault starts or ends at k, the agents it
        stops and the links cut (as run_sim and world/radio.py take them from the schedule),
        until the next such step."""
        s = self.state
        if k < s.epoch[1]:
            return
        f = self.faults
        dead = f.dead(k)
        off = dead | f.frozen(k)
        s.epoch[0] = k
        s.epoch[1] = next((c for c in f.change_steps() if c > k), NEVER)
        s.off[:] = [i in off for i in self.ids]
        s.cut[:] = [i in off or j in off or f.cut(k, i, j) is not None for i, j in self.pairs]
        self.stopped = [i for i in self.ids if i in off]
        self.dead = sorted(dead)
        if self.writer is not None:
            self.writer.stopped = self.stopped
            self.writer.stopped_row = s.off.astype(np.uint8)

    def _trace_for(self, k: int) -> None:
        """Before the kernel computes step k: the traced links' values of step k (every
        change point due by then, in order), as world.radio.Radio._replay sets them."""
        s = self.state
        if k < s.tr_next[0]:
            return
        trace = self.trace
        done = self.traced
        while done < len(trace) and trace[done][0] <= k:
            _k, n, prm = trace[done]
            set_link_params(self.arrays.radio, n, prm)
            done += 1
        self.traced = done
        s.tr_next[0] = trace[done][0] if done < len(trace) else NEVER

    def loop(self) -> tuple[int, str]:
        """Runs to the end: the last step and the reason."""
        last = self.sc.steps
        stop_when_done = self.sc.run.stop_when_done
        k = 0
        resume = False
        while True:
            self._faults_for(k + 1 if resume else k)
            self._trace_for(k + 1 if resume else k)
            self._refill_noise()
            self._room_in_flight()
            code, k_at, rows_used = self._call(k, last, resume, stop_when_done)
            k_first = k + 1 if resume else k
            if code == kernel.EVENT:
                if self.writer is not None:
                    self.writer.write(self.rows, k_first, rows_used - 1)
                k = k_at
                self._observe(k, rows_used - 1)
                self._room(rows_used - 1)
                self._progress(k, last)
                if stop_when_done and self.monitor.all_reached():
                    return k, "all_reached"
                if k >= last:
                    return k, "horizon"
                resume = True
            else:
                if self.writer is not None:
                    self.writer.write(self.rows, k_first, rows_used)
                k = k_at
                resume = False
                self._progress(k, last)

    def _call(self, k: int, last: int, resume: bool, stop_when_done: bool) -> tuple[int, int, int]:
        """The loop's call from step ``k``; the first time in this process, with the progress
        callback told if it runs for :data:`COMPILE_NOTICE_S` without returning (numba is
        compiling the loop: no cache yet, or a stale one)."""
        args = (
            k, last, resume, self.chunk, stop_when_done, self.rec, self.arrays, self.state,
            self.rstate, self.rows,
        )  # fmt: skip
        told = self.progress
        if not isinstance(told, HearsCompiles) or getattr(self.run, "signatures", True):
            return self.run(*args)
        notice = threading.Timer(COMPILE_NOTICE_S, told.compiling, (self.run.__name__,))
        notice.daemon = True
        notice.start()
        try:
            return self.run(*args)
        finally:
            notice.cancel()

    def _room(self, row: int) -> None:
        """Longer near pairs' buffers when row ``row`` needed more than they hold (the kernel
        gave that step to the monitor): twice what it needed per row."""
        b = self.rows
        need = int(b.near_off[row + 1] - b.near_off[row])
        if self.rec and int(b.near_off[row + 1]) > b.near_a.shape[0]:
            cap = max(2 * b.near_a.shape[0], 2 * need * b.x.shape[0] + 64)
            self.rows = b._replace(
                near_a=np.zeros(cap, dtype=np.int64),
                near_b=np.zeros(cap, dtype=np.int64),
                near_v=np.zeros(cap, dtype=np.float64),
            )

    def _room_in_flight(self) -> None:
        """Room for the next step's messages in flight (the link model: each message and its
        copy) and broadcasts on the air (:func:`fleet.fast.kernel.room`), or twice as much."""
        s = self.state
        rs = self.rstate
        if not self.arrays.radio.model:
            return
        msgs, _draws, txs = kernel.room(self.arrays.radio, rs)
        held = int(s.pd_len[0])
        if held + msgs > s.pd_k.shape[0]:
            cap = 2 * s.pd_k.shape[0] + msgs
            s = s._replace(
                **{
                    f: _grown(getattr(s, f), cap, held)
                    for f in ("pd_k", "pd_n", "pd_x", "pd_y", "pd_ks", "pd_dup")
                }
            )
        on_air = int(rs.tx_len[0])
        if txs > rs.tx_sender.shape[0]:
            cap = 2 * rs.tx_sender.shape[0] + txs
            names = ("tx_sender", "tx_k", "tx_x", "tx_y", "tx_start", "tx_end", "tx_settled")
            self.rstate = rs._replace(
                **{f: _grown(getattr(rs, f), cap, on_air) for f in names},
                st_idx=np.zeros(cap, dtype=np.int64),
            )
        self.state = s

    def _refill_noise(self) -> None:
        s = self.state
        radio = self.arrays.radio
        if radio.noise <= 0.0:
            return
        pos = int(s.npos[0])
        draws = int(kernel.room(radio, self.rstate)[1])
        if pos + draws <= s.nbuf.shape[0]:
            return
        rest = s.nbuf.shape[0] - pos
        size = max(s.nbuf.shape[0], 2 * draws)
        nbuf = np.empty(size, dtype=np.float64)
        nbuf[:rest] = s.nbuf[pos:]
        nbuf[rest:] = self.rng.normal(0.0, radio.noise, size - rest)
        if size != s.nbuf.shape[0]:
            self.state = s = s._replace(nbuf=nbuf)
        else:
            s.nbuf[:] = nbuf
        s.npos[0] = 0

    def _observe(self, k: int, row: int) -> None:
        """Step ``k`` (row ``row`` of the buffers) to the monitor, and to the record."""
        s = self.state
        poses = list(zip(s.px.tolist(), s.py.tolist(), s.pth.tolist(), strict=True))
        up = s.up.tolist()
        heard, ages = self.heard.row(self.rows, row)
        ids = self.ids
        check = self.monitor.observe(
            k,
            k * self.sc.run.dt,
            poses,
            dict(zip(ids, heard, strict=True)),
            up,
            age_steps=dict(zip(ids, ages, strict=True)),
            stopped=self.stopped,
            dead=self.dead,
            air=self.rstate.fates.tobytes() or None,
        )
        for ev in check.events:
            if ev.kind == GOAL_REACHED:
                s.reached[self.index[ev.agents[0]]] = True
        if self.writer is not None:
            self.writer.write_checked(self.rows, k, row, up, heard, ages, check)

    def _progress(self, k: int, last: int) -> None:
        if self.progress is not None and k >= self.next_progress:
            self.progress(k, last)
            self.next_progress = (k // 200 + 1) * 200

    def result(self, k: int, reason: str) -> SimResult:
        """The outcome, the monitor told what the kernels counted."""
        s = self.state
        rs = self.rstate
        monitor = self.monitor
        # the quiet steps' minima (the monitor saw only the others)
        mins = s.mins.tolist()
        monitor.min_c_agents = min(monitor.min_c_agents, mins[0])
        monitor.min_c_obstacles = min(monitor.min_c_obstacles, mins[1])
        monitor.min_c_region = min(monitor.min_c_region, mins[2])
        # the age statistics of every step, counted by the kernels in step order as the
        # monitor counts them (the monitor's own, of the steps it saw, are a part of them)
        monitor.set_link_ages(s.age_sum.tolist(), s.age_n.tolist(), s.age_max.tolist())
        radio = self.arrays.radio
        if radio.model or radio.faults:
            cols = (
                s.sent, s.delivered, s.lost, s.blocked, rs.blocked_los, rs.duplicated,
                rs.collided, rs.corrupted, rs.queued_drop,
            )  # fmt: skip
            means = (rs.snr_sum, rs.snr_n, rs.delay_sum, rs.delay_n)
            counts = [
                LinkCount(
                    c[0],
                    c[1],
                    c[2],
                    c[3],
                    c[4],
                    c[5],
                    mean(m[0], m[1]),
                    c[6],
                    c[7],
                    c[8],
                    mean(m[2], m[3]),
                )
                for c, m in zip(
                    zip(*(a.tolist() for a in cols), strict=True),
                    zip(*(a.tolist() for a in means), strict=True),
                    strict=True,
                )
            ]
        else:  # the perfect radio: a message a step on each link in range, all delivered
            counts = [LinkCount(c, c, 0, 0) for c in s.sent.tolist()]
        stats = monitor.link_stats(counts)
        positions = list(zip(s.px.tolist(), s.py.tolist(), strict=True))
        return SimResult(k + 1, reason, monitor, monitor.errors(positions), stats)


def _grown(old: Any, cap: int, held: int) -> Any:
    """``old`` in an array of ``cap``, its first ``held`` kept."""
    new = np.zeros(cap, dtype=old.dtype)
    new[:held] = old[:held]
    return new


def mean(total: float, n: int) -> float | None:
    """world.radio.LinkCounts' means: ``total / n``, None when n is 0."""
    return total / n if n else None


def run_fast(
    sc: Scenario,
    recorder: Recorder | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    backend: str = "auto",
    threads: bool | None = None,
) -> SimResult:
    """Run ``sc`` as :func:`fleet.sim.run_sim` does, with the fast engine.

    ``backend``: "numba" (the compiled kernels; needs the ``fast`` extra), "numpy" (numpy
    across agents and links), or "auto" (numba when it is installed). ``threads``: numba's
    commands across threads or not (None: from :data:`PARALLEL_AGENTS` agents on)."""
    run = _FastRun(sc, recorder, progress, backend, threads)
    k, reason = run.loop()
    return run.result(k, reason)
