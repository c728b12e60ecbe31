"""``fleet sim``: a whole scenario in one process, through the same controller, kinematics,
range filter and monitor that the networked fleet uses.

Two engines make the same run. :func:`run_sim` is the reference: one
:class:`~agent.lbf.PaperLaw` per agent, the world model and the monitor, step by step
in plain Python. :mod:`fleet.fast` is the same arithmetic across agents (compiled loops with
the ``fast`` extra's numba, numpy without it) for large fleets and many runs; it makes the same
floats, records and events. :func:`simulate` picks one (:func:`choose_engine`).

numba is a dependency of fleet; the fast engine falls back to numpy only where numba cannot be
imported (:func:`numba_problem` says why, and ``fleet sim`` says so, :func:`fast_backend`).
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
from collections.abc import Callable, Sequence

from agent.law import LawRunner, step_batch
from agent.memory import NeighbourMemory
from agent.params import law_runner
from fleet.core.config import Scenario
from fleet.core.control import STOP, Command
from fleet.core.errors import BadInputError
from fleet.core.wire import Nbr, Step
from fleet.record.writer import Recorder
from fleet.result import SimResult, WatchesMonitor
from fleet.supervisor.monitor import Monitor
from world.model import WorldModel
from world.radio import link_count


def run_sim(
    sc: Scenario,
    recorder: Recorder | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """Run ``sc`` to its horizon (or until every agent is within tolerance of its goal)."""
    sc.require_realtime("sim", "fleet sim")
    world = WorldModel(sc)
    ids = sc.ids
    laws = [law_runner(sc, i) for i in ids]
    timeout = sc.network.neighbour_timeout
    memories = [NeighbourMemory(sc.hears(i), timeout, sc.run.dt, sc.clocks(i), i) for i in ids]
    monitor = Monitor(sc)
    if isinstance(progress, WatchesMonitor):
        progress.watch(monitor)
    faults = world.faults
    last = sc.steps
    reason = "horizon"
    dt = sc.run.dt
    stop_when_done = sc.run.stop_when_done
    agents = list(zip(ids, laws, memories, strict=True))
    none: frozenset[int] = frozenset()
    k = 0
    for k in range(last + 1):
        t = k * dt
        world.step = k
        # a killed or frozen agent's process takes nothing and sends nothing (world/node.py)
        dead = faults.dead(k) if faults else none
        off = (dead | faults.frozen(k)) if faults else none
        up, got = world.sense(off)
        poses = world.poses
        cmds, heard, ages, errors = _commands(sc, agents, poses, got, off, t)
        stopped = [i for i in ids if i in off] if off else []
        # the monitor reads x and y only: the poses will do for positions
        check = monitor.observe(
            k,
            t,
            poses,
            dict(zip(ids, heard, strict=True)),
            up,
            age_steps=dict(zip(ids, ages, strict=True)),
            stopped=stopped,
            dead=sorted(dead),
            errors=errors,
            air=world.air_fates() or None,
        )
        if recorder is not None:
            step = Step(
                k=k,
                t=t,
                x=[p[0] for p in poses],
                y=[p[1] for p in poses],
                theta=[p[2] for p in poses],
                cmd=cmds,
                heard=heard,
                links=up,
                age_steps=ages,
                stopped=stopped,
                errors=errors,
                min_c_agents=check.min_c_agents,
                min_c_obstacles=check.min_c_obstacles,
                c_region=check.c_region,
                near=check.near,
                near_obstacles=check.near_obstacles,
            )
            recorder.write_step(step, check.events)
        if progress is not None and k % 200 == 0:
            progress(k, last)
        if stop_when_done and monitor.all_reached():
            reason = "all_reached"
            break
        if k == last:
            break
        world.advance(cmds)  # each command starts with (u, omega)
    stats = monitor.link_stats([link_count(c) for c in world.radio.counts()])
    return SimResult(k + 1, reason, monitor, monitor.errors(world.positions), stats)


ENGINES = ("auto", "scalar", "fast")

#: ``auto`` with numba: the fast engine from this many agents on, or from this much work
#: (agents x steps) on. Below both, the scalar engine's whole run is shorter than the fast
#: engine's fixed cost (importing numba and loading the cached kernels, ~0.5 s; compiling
#: them, once, 20-60 s: docs/benchmarks.md); above, the kernels' ~1 us an agent-step
#: (4 agents) to ~2 us (50) beats the scalar engine's 7 to 40 us (bench/sim_speed.py).
AUTO_AGENTS = 8
AUTO_WORK = 50_000
#: ``auto`` without numba: the numpy engine from this many agents on. Its fixed cost of
#: ~0.2 ms a step (numpy calls, and libm's log and pow through Python's math for the same
#: floats) pays once the scalar step, which grows like N x neighbours, is larger: measured
#: (everyone hearing everyone) 16 agents 250 vs 430 us a step, 24 agents 480 vs 350.
AUTO_AGENTS_NUMPY = 24


def numba_found() -> bool:
    """Is there a numba to import? Cheap: it looks for the package without importing it
    (importing numba costs ~0.6 s of CPU, which a scalar run should not pay)."""
    try:
        return importlib.util.find_spec("numba") is not None
    except (ImportError, ValueError):  # a broken or hidden module
        return False


@functools.cache
def numba_problem() -> str | None:
    """Why numba cannot be imported (the import's own message), or None when it can. Imports
    numba: call it only where the fast engine runs (its kernels import numba anyway)."""
    try:
        importlib.import_module("numba")
    except ImportError as err:
        return str(err) or type(err).__name__
    return None


def fast_backend() -> str:
    """What the fast engine runs on here: ``"numba"``, or ``"numpy: numba cannot be
    imported: <why>"``, the fallback (imports numba)."""
    why = numba_problem()
    return "numba" if why is None else f"numpy: numba cannot be imported: {why}"


def engine_label(engine: str) -> str:
    """``engine`` as ``fleet sim`` names it: ``scalar``, ``fast (numba)`` or ``fast (numpy:
    numba cannot be imported: <why>)``."""
    return engine if engine == "scalar" else f"{engine} ({fast_backend()})"


def fast_unsupported(sc: Scenario, numba: bool | None = None) -> str | None:
    """The option of ``sc`` the fast engine does not implement (with numba, or on numpy
    alone; by default, whichever is here), or None."""
    from fleet.fast.arrays import unsupported

    if numba is None:
        numba = numba_found() and numba_problem() is None
    return unsupported(sc, numba=numba)


def scalar_because(sc: Scenario) -> str | None:
    """Why ``auto`` runs a fleet this big on the scalar engine: what of it the fast engine
    does not implement yet (None: nothing, or the fleet is small enough for scalar anyway)."""
    n = len(sc.agents)
    if n < AUTO_AGENTS and n * (sc.steps + 1) < AUTO_WORK:
        return None
    return fast_unsupported(sc, numba=True)


def choose_engine(sc: Scenario, engine: str = "auto") -> str:
    """``"scalar"`` or ``"fast"`` for ``sc``. ``engine="fast"`` on a scenario the fast engine
    cannot run is bad input naming the option.

    numba is looked for, not imported, until the fast engine is picked: then it is imported
    (the run needs it), and a numba that is there but cannot be imported counts as none."""
    if engine not in ENGINES:
        raise BadInputError(f"--engine: expected one of {', '.join(ENGINES)}, got {engine!r}")
    sc.require_realtime("sim", "fleet sim")  # a real robot in the loop: exit 2
    if engine == "scalar":
        return "scalar"
    found = numba_found()
    missing = fast_unsupported(sc, numba=found)
    if missing is None and found and sc.controller.phi_dot == "analytic":
        missing = fast_unsupported(sc)  # the analytic phi-dot needs numba to import
    if engine == "fast":
        if missing is not None:
            raise BadInputError(
                f"--engine fast: the fast engine does not support {missing}; "
                "use --engine scalar (or auto)"
            )
        return "fast"
    if missing is not None:
        return "scalar"
    n = len(sc.agents)
    if found and (n >= AUTO_AGENTS or n * (sc.steps + 1) >= AUTO_WORK):
        if numba_problem() is None:
            return "fast"
        found = False  # there, but it cannot be imported: the numpy rule
    if found:
        return "scalar"
    return "fast" if n >= AUTO_AGENTS_NUMPY else "scalar"


def simulate(
    sc: Scenario,
    recorder: Recorder | None = None,
    progress: Callable[[int, int], None] | None = None,
    engine: str = "auto",
) -> SimResult:
    """Run ``sc`` with the engine :func:`choose_engine` picks: the same result either way."""
    if choose_engine(sc, engine) == "scalar":
        return run_sim(sc, recorder, progress)
    from fleet.fast.engine import run_fast

    return run_fast(sc, recorder, progress)


_Agent = tuple[int, LawRunner, NeighbourMemory]


def _commands(
    sc: Scenario,
    agents: list[_Agent],
    poses: Sequence[Sequence[float]],
    got: dict[int, list[Nbr]],
    off: frozenset[int] | set[int],
    t: float,
) -> tuple[list[Command], list[list[int]], list[list[int]], list[tuple[int, str]]]:
    """Every agent's command at time t (STOP for one that is off), the neighbours each used
    and their ages, and the laws' errors: each law's step, or one batched step per law class
    that offers it (agent.law.step_batch)."""
    cmds: list[Command] = []
    heard: list[list[int]] = []
    ages: list[list[int]] = []
    errors: list[tuple[int, str]] = []
    # the agents whose law steps in batches, by class: their places, and their inputs
    batches: dict[type, list[tuple[int, dict[int, tuple[float, float]], list[int]]]] = {}
    for n, ((i, law, mem), p) in enumerate(zip(agents, poses, strict=True)):
        if i in off:
            cmds.append(STOP)
            heard.append([])
            ages.append([])
            continue
        mem.receive(t, got[i])
        nbrs, age = mem.usable(t)
        heard.append(list(nbrs))
        ages.append(age)
        if law.batched and law.failed is None:
            batches.setdefault(law.law_class, []).append((n, nbrs, age))
            cmds.append(STOP)  # its command comes from the batch, below
            continue
        c, err = law.step(t, p[0], p[1], p[2], nbrs, age)
        cmds.append(c)
        if err is not None:
            errors.append((i, err))
    for batch in batches.values():
        places = [b[0] for b in batch]
        out = step_batch(
            [agents[n][1] for n in places], t, [poses[n] for n in places],
            [b[1] for b in batch], [b[2] for b in batch],
        )  # fmt: skip
        for n, (c, err) in zip(places, out, strict=True):
            cmds[n] = c
            if err is not None:
                errors.append((agents[n][0], err))
    if len(errors) > 1:
        errors.sort(key=lambda e: sc.index_of(e[0]))
    return cmds, heard, ages, errors
