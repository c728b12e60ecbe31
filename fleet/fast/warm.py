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

import contextlib
import json
import queue
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import IO, Any

from fleet.core.config import Scenario, parse_scenario
from fleet.core.errors import LaunchError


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
#: the most a parallel compile may take (s): about ten times what it takes here, cold
DEADLINE_S = 1800.0
#: the loops as processes of their own compile them (``--jobs`` 2 or more), in two groups of
#: about the same compile time without ``--threads``. A loop gains little from another compiled
#: before it (what it inlines is typed again for it), but the threaded loop with everything
#: much from the paper's threaded one: cold, two processes side by side (CI, 2026-12-25), run
#: 61 s then run_all 59 s and run_all_par 65 s; run_air 121 s then run_par 60 s (run_all_par
#: took 16 s right after run_par)
GROUPS = (("run", "run_all", "run_all_par"), ("run_air", "run_par"))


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


def wanted(threads: bool) -> list[Loop]:
    """The loops to build: every one of :data:`LOOPS`, the threaded ones with ``threads``."""
    return [loop for loop in LOOPS if threads or not loop.threads]


def compile_loops(
    loops: Sequence[Loop], started: Callable[[str], None] | None = None
) -> Iterator[Built]:
    """Each of ``loops`` run once in this process, compiled unless numba's cache has it;
    ``started(name)`` before each."""
    from fleet.fast import kernel
    from fleet.fast.engine import run_fast

    for loop in loops:
        if started is not None:
            started(loop.name)
        fn = getattr(kernel, loop.name)
        misses = sum(fn.stats.cache_misses.values())
        t0 = time.perf_counter()
        run_fast(scenario_for(loop), None, None, backend="numba", threads=loop.threads)
        seconds = time.perf_counter() - t0
        yield Built(loop.name, sum(fn.stats.cache_misses.values()) > misses, seconds)


def groups(loops: Sequence[Loop], jobs: int) -> list[list[Loop]]:
    """``loops`` in at most ``jobs`` groups, each for a process of its own (:data:`GROUPS`)."""
    if jobs <= 1:
        return [list(loops)]
    out = [[loop for loop in loops if loop.name in g] for g in GROUPS]
    return [g for g in out if g]


def compile_parallel(loops: Sequence[Loop], jobs: int) -> Iterator[Built]:
    """``loops`` built by child processes (``python -m fleet.fast.warm NAME...``), one a
    group of :func:`groups`, each as it is done. A child that fails is a
    :class:`LaunchError` with its last words; the children still running are ended (by
    pid: terminated, then killed) however this ends."""
    parts = groups(loops, jobs)
    if len(parts) == 1:
        yield from compile_loops(parts[0])
        return
    children: list[subprocess.Popen[str]] = []
    # each child's stderr in a file of its own: a pipe nobody reads until the end could fill
    # and stop the child
    with contextlib.ExitStack() as files:
        errs = [files.enter_context(tempfile.TemporaryFile("w+")) for _ in parts]
        try:
            yield from _watch(parts, errs, children)
        finally:
            _end(children)


def _watch(
    parts: Sequence[Sequence[Loop]],
    errs: Sequence[IO[str]],
    children: list[subprocess.Popen[str]],
) -> Iterator[Built]:
    """:func:`compile_parallel`'s children started (into ``children``), each group's built
    loops as they come, and a failed child's error."""
    lines: queue.Queue[tuple[int, str | None]] = queue.Queue()
    for c, part in enumerate(parts):
        child = subprocess.Popen(
            [sys.executable, "-m", "fleet.fast.warm", *(loop.name for loop in part)],
            stdout=subprocess.PIPE,
            stderr=errs[c],
            text=True,
        )
        children.append(child)
        assert child.stdout is not None  # a pipe, asked for above
        threading.Thread(target=_read_lines, args=(c, child.stdout, lines), daemon=True).start()
    running = len(children)
    deadline = time.monotonic() + DEADLINE_S
    while running:
        try:
            c, line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise LaunchError(f"compiling took more than {DEADLINE_S:g} s: given up") from None
        if line is not None:
            yield Built(**json.loads(line))
            continue
        running -= 1
        if children[c].wait() != 0:
            errs[c].seek(0)
            last = errs[c].read().strip().splitlines()[-3:]
            names = " ".join(loop.name for loop in parts[c])
            raise LaunchError(f"compiling {names} failed: " + " / ".join(last))


def _read_lines(c: int, stream: IO[str], into: queue.Queue[tuple[int, str | None]]) -> None:
    """Child ``c``'s lines, then None at its end."""
    for line in stream:
        into.put((c, line))
    into.put((c, None))


def _end(children: Sequence[subprocess.Popen[str]], grace_s: float = 5.0) -> None:
    """The children still running terminated, and killed past ``grace_s``."""
    for child in children:
        if child.poll() is None:
            child.terminate()
    deadline = time.monotonic() + grace_s
    for child in children:
        try:
            child.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        if child.stdout is not None:
            child.stdout.close()


def main(argv: Sequence[str]) -> int:
    """A child of :func:`compile_parallel`: the loops named, one JSON line each as built."""
    by_name = {loop.name: loop for loop in LOOPS}
    for built in compile_loops([by_name[n] for n in argv]):
        print(json.dumps(asdict(built)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
