"""``fleet compile``: the fast engine's compiled loops built into numba's cache ahead of a run.

numba compiles a loop on its first call and caches it on disk (``cache=True``, beside the
kernels' source or in numba's cache folder); a first ``fleet sim`` after an install waits for
that compile (:mod:`fleet.fast.kernel`: about 40 s for the paper's loop, 100 s for the loop
with the link model, 70 s more for the air's). This runs each loop once on a tiny scenario
built for it, a few steps with no record, so that the compile happens now, once, and every
later run loads it. The scenarios take the same types as any other (the loops are compiled
for one signature each), so a real run finds them in the cache.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from fleet.core.config import Scenario, parse_scenario


@dataclass(frozen=True)
class Loop:
    """One compiled loop: its name in :mod:`fleet.fast.kernel`, the ``[links]`` (and
    controller) a scenario needs for the engine to pick it, and whether it runs threads."""

    name: str
    links: dict[str, Any]
    threads: bool = False
    law: str = "paper"


#: every loop :func:`fleet.fast.kernel.loop_for` can pick, in the order a compile is cheapest
#: (a later loop loads the kernels an earlier one compiled and cached)
LOOPS = (
    Loop("run", {}),
    Loop("run_all", {"loss": 0.1}, law="safe"),
    Loop("run_air", {"bitrate": 250_000.0, "mac": "aloha"}),
    Loop("run_par", {}, threads=True),
    Loop("run_all_par", {"loss": 0.1}, threads=True, law="safe"),
)


def scenario_for(loop: Loop) -> Scenario:
    """Four agents around an obstacle for 0.2 s, with what makes the engine pick ``loop``."""
    agents = []
    for i, (start, goal) in enumerate(
        [((-2.0, 0.0), (2.0, 0.0)), ((0.0, -2.0), (0.0, 2.0)), ((2.0, 0.5), (-2.0, 0.5)),
         ((0.5, 2.0), (0.5, -2.0))]
    ):  # fmt: skip
        agents.append(
            {
                "id": i + 1,
                "role": "leader" if i == 0 else "follower",
                "start": list(start),
                "goal": list(goal),
                "radius": 0.2,
                "k": 0.5 if i == 0 else 1.0,
                "lambda": 5.0,
                "hears": [] if i == 0 else "all",
            }
        )
    return parse_scenario(
        {
            "run": {"name": f"compile-{loop.name}", "dt": 0.05, "horizon": 0.2},
            "controller": {"law": loop.law},
            "region": {"center": [0.0, 0.0], "R0": 6.0},
            "obstacles": [{"center": [0.0, 0.3], "radius": 0.2}],
            "links": loop.links,
            "agents": agents,
        },
        source=f"fleet compile ({loop.name})",
    )


@dataclass(frozen=True)
class Built:
    """What :func:`compile_loops` did for one loop: ``compiled`` (False: loaded from the
    cache) and how long it took (s)."""

    name: str
    compiled: bool
    seconds: float


def compile_loops(threads: bool, started: Callable[[str], None] | None = None) -> Iterator[Built]:
    """Each loop of :data:`LOOPS` (the threaded ones with ``threads``) run once, compiled
    unless numba's cache has it; ``started(name)`` before each."""
    from fleet.fast import kernel
    from fleet.fast.engine import run_fast

    for loop in LOOPS:
        if loop.threads and not threads:
            continue
        if started is not None:
            started(loop.name)
        fn = getattr(kernel, loop.name)
        misses = sum(fn.stats.cache_misses.values())
        t0 = time.perf_counter()
        run_fast(scenario_for(loop), None, None, backend="numba", threads=loop.threads)
        seconds = time.perf_counter() - t0
        yield Built(loop.name, sum(fn.stats.cache_misses.values()) > misses, seconds)
