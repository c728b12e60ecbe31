"""The paper's law's mirrors: every implementation of it, side by side, in one table.

The paper's law (eqs. 8-11 with the traps of the paper's notes) is computed in five places that
must make the same commands (u, omega, V, phi, status) from the same inputs:

=================  ====================================================  ===================
mirror             code                                                  phi-dot methods
=================  ====================================================  ===================
scalar reference   agent.lbf.lbf_eval, under PaperLaw.step               all
float path         agent.lbf._fast_eval, PaperLaw.step's shortcut        all
numba kernel       fleet.fast.kernel.commands (command, lbf, ...)        all
numba, threaded    fleet.fast.kernel.commands_par (command called)       all
numpy              fleet.fast.vector.Commands (the kernel's code for     zero,
                   an agent in a rare case)                              finite_difference
=================  ====================================================  ===================

:data:`MIRRORS` is that table in code: each :class:`Mirror` names the functions and classes it
is made of and how to run it on a :class:`Case` (one agent's :class:`~agent.lbf.PaperParams`
and a few successive updates, each with its pose and the neighbour positions it has). The
first entry is the reference. ``tests/fleet/test_mirrors.py`` walks the table: every mirror
against the reference on every command of generated cases and of the traps (bit for bit where
the mirror says ``exact``), and every function and class of the modules that hold the law
(:data:`MODULES`) either part of a mirror or listed in :data:`NOT_MIRRORS`, so that a mirror,
or a new piece of one, cannot be added without a place in the table.

Without numba the kernel's entries run its code as plain Python.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from agent import lbf
from fleet.core.control import Command
from fleet.fast import kernel, vector
from fleet.fast.arrays import (
    LawArrays,
    MonitorArrays,
    RadioArrays,
    ScenarioArrays,
    State,
    law_arrays,
    new_state,
    no_cbf,
    no_safe,
)

#: the modules that hold the paper's law (and their neighbours: the fast engine's other steps)
MODULES = (lbf, kernel, vector)


class Update(NamedTuple):
    """One control update: the time, the agent's pose and the neighbours' positions it has,
    by id (ids of the params' ``neighbour_radius``, in its order: the kernel's link order)."""

    t: float
    x: float
    y: float
    theta: float
    neighbours: dict[int, tuple[float, float]]


class Case(NamedTuple):
    """One agent's law and the updates it makes, in order (its phi-dot state carries over)."""

    params: lbf.PaperParams
    updates: tuple[Update, ...]


class Mirror(NamedTuple):
    """One implementation of the paper's law."""

    name: str
    #: the module-level functions and classes it is made of
    parts: tuple[Any, ...]
    #: its commands for a case, one per update
    run: Callable[[Case], list[Command]]
    #: the phi-dot methods it implements
    phi_dot: frozenset[str]
    #: it promises the reference's floats bit for bit (else: to 1e-9)
    exact: bool


def _scalar(float_path: bool) -> Callable[[Case], list[Command]]:
    def run(case: Case) -> list[Command]:
        law = lbf.PaperLaw(case.params, float_path=float_path)
        return [law.step(u.t, u.x, u.y, u.theta, u.neighbours) for u in case.updates]

    return run


def _one_agent(law: LawArrays) -> ScenarioArrays:
    """A fleet of one agent (its neighbours are only positions heard over its links)."""
    links = np.zeros(law.ln_dd.shape[0], dtype=np.int64)
    ni = np.zeros(0, dtype=np.int64)
    nf = np.zeros(0, dtype=np.float64)
    one = np.zeros(1, dtype=np.float64)
    no = np.zeros(1, dtype=np.bool_)
    return ScenarioArrays(
        n=1,
        dt=0.0,
        law=law,
        safe=no_safe(1),
        cbf=no_cbf(1),
        radio=RadioArrays(ln_i=links, ln_j=links, r2=math.inf, noise=0.0, timeout=math.inf),
        monitor=MonitorArrays(one, 0.0, 1.0, ni, nf, nf, nf, 0.0, 0.0, one, no, 0.0),
        x0=one.copy(),
        y0=one.copy(),
        th0=one.copy(),
    )


def _hear(s: State, ids: list[int], u: Update) -> None:
    """The update's pose and neighbour positions into the state, as sense and remember
    leave them: a link is used when its neighbour is heard; one not heard keeps its last."""
    s.px[0] = u.x
    s.py[0] = u.y
    s.pth[0] = u.theta
    for m, j in enumerate(ids):
        p = u.neighbours.get(j)
        s.use[m] = p is not None
        if p is not None:
            s.hx[m] = p[0]
            s.hy[m] = p[1]


def _arrays(make: Callable[[LawArrays], Any]) -> Callable[[Case], list[Command]]:
    """A mirror on the fast engine's arrays: ``make(law)`` is its commands function, called
    as kernel.commands is (t, law, state, V, phi, status)."""

    def run(case: Case) -> list[Command]:
        law = law_arrays([case.params])
        s = new_state(_one_agent(law), parallel=False)
        commands = make(law)
        ids = list(case.params.neighbour_radius)
        cv = np.zeros(1, dtype=np.float64)
        cphi = np.zeros(1, dtype=np.float64)
        cst = np.zeros(1, dtype=np.int64)
        out = []
        for u in case.updates:
            if set(u.neighbours) - set(ids) or list(u.neighbours) != [
                j for j in ids if j in u.neighbours
            ]:
                raise ValueError("a case's neighbours are its params' neighbour_radius, in order")
            _hear(s, ids, u)
            commands(u.t, law, s, cv, cphi, cst)
            c = (float(s.cu[0]), float(s.com[0]), float(cv[0]), float(cphi[0]), int(cst[0]))
            out.append(Command(*c))
        return out

    return run


ALL = frozenset(lbf.PHI_DOT_MODES)

# fmt: off
#: the paper's law's mirrors; the first is the reference
MIRRORS: tuple[Mirror, ...] = (
    Mirror(
        "scalar reference",
        (lbf.PaperLaw, lbf.lbf_eval, lbf._circle_term, lbf._blocked_term, lbf._combine,
         lbf._sums, lbf._saturated),
        _scalar(float_path=False),
        ALL,
        exact=True,
    ),
    Mirror(
        "float path",
        (lbf.PaperLaw, lbf._fast_params, lbf._precompute, lbf._fast_eval, lbf._blocked_term,
         lbf._sums, lbf.lbf_eval_float),
        _scalar(float_path=True),
        ALL,
        exact=True,
    ),
    Mirror(
        "numba kernel",
        (kernel.commands, kernel.command, kernel._heading, kernel._keep_heard, kernel.lbf,
         kernel._static_terms, kernel._link_terms, kernel._blocked_term,
         kernel._recentred_term, kernel._combine, kernel._saturated, kernel.phi_dot_analytic,
         kernel._dual_static_terms, kernel._dual_link_terms, kernel._dual_blocked,
         kernel._dual_recentred, kernel._dual_link_term, kernel._dual_add_term,
         kernel._dual_sums, kernel._dual_rate, kernel._dpow, kernel._rdiv, kernel._wrap,
         kernel.hypot, kernel._two_product),
        _arrays(lambda law: kernel.commands),
        ALL,
        exact=True,
    ),
    Mirror(
        "numba kernel, threaded",
        (kernel.commands_par, kernel._command_call),
        _arrays(lambda law: kernel.commands_par),
        ALL,
        exact=True,
    ),
    Mirror(
        "numpy",
        (vector.Commands, vector.Prepared, vector.Slots, vector._static_slots,
         vector._link_slots, vector.Lbf, vector._combine, vector.Control, vector._control,
         vector._map, vector._log, vector._pow, vector._wrap),
        _arrays(vector.Commands),
        frozenset({"zero", "finite_difference"}),
        exact=True,
    ),
)

#: what else the modules of :data:`MODULES` hold: not the law, or not a mirror of it
NOT_MIRRORS: tuple[Any, ...] = (
    # the law's types and its flags' names
    lbf.Status, lbf.status_names, lbf._as_status, lbf.LbfValue, lbf.PaperParams,
    # uses of the reference, not other ways to compute it
    lbf.lyapunov, lbf.control,
    # how the kernels are compiled, and the loop around the steps
    kernel._jit, kernel._jit_inline, kernel._jit_kernel, kernel._jit_par, kernel.rebind,
    kernel._run, kernel.run, kernel.run_par, kernel.run_all, kernel.run_all_par,
    kernel.run_air, kernel.transmit_links, kernel._no_air,
    kernel.loop_for, kernel._no_transmit, kernel._no_links_quiet, kernel._no_safe,
    kernel._no_cbf,
    # the fast engine's other steps: the radio, the memory, the monitor and the world
    kernel.sense, kernel._in_range, kernel.remember, kernel.advance, kernel.scan, kernel.pairs,
    kernel._scan_obstacles, kernel._scan_region, kernel._scan_goals,
    vector.sense, vector.remember, vector.advance, vector.scan, vector.pairs, vector.make_run,
    # the link model (world.radio.Radio's mirror, held to it by tests/fleet/test_fastsim.py)
    kernel._mt_word, kernel.mt_random, kernel.mt_draws, kernel._fate, kernel._receive,
    kernel.transmit, kernel.links_quiet, kernel._delay, kernel._copy_delay, kernel._land,
    kernel._arrive,
    # the medium (world.medium.Medium's mirror, held to it by the same tests)
    kernel._std_normal, kernel._shadow, kernel._crossed, kernel._through, kernel._stamp,
    kernel._send, kernel._noisy, kernel.room,
    # the air (world.air.Air's mirror, held to it by the same tests)
    kernel._tries_before, kernel._tries_swap, kernel._try_at, kernel._pop_try,
    kernel._backoff_slots, kernel._put, kernel._head_ready, kernel._listen, kernel._air_step,
    kernel._collided, kernel._transmit_air,
    # the safe law after the paper's (agent.safe.SafeLaw's mirror, held to it by the same tests)
    kernel._sf_wrap, kernel._arc, kernel._chord, kernel._first_root, kernel._static_limit,
    kernel._pair_limit, kernel._slide, kernel._sf_limit, kernel._sf_velocity, kernel._sf_threat,
    kernel._sf_free_way, kernel._sf_circulate, kernel._sf_heading, kernel._sf_stalled,
    kernel.safe_commands,
    # the CBF-QP law in place of the paper's (agent.cbf_qp.CbfQpLaw's mirror, the same tests)
    kernel._cq_meets, kernel.cq_project, kernel.cq_project_call, kernel._cq_velocity,
    kernel._cq_rows, kernel._cq_solve, kernel.cbf_commands,
    # the monitor's cell list of the agents (kernel.pairs)
    kernel._cell, kernel._bucket, kernel.build_cells, kernel._pair_c, kernel._take,
    kernel._partners, kernel._ring, kernel.least_rings, kernel._viol_step, kernel._near_rows,
)
# fmt: on
