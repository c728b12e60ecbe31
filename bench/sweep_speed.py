"""Runs per second of ``fleet sweep``, next to bare ``simulate()`` calls on the same scenarios.

    python -m bench.sweep_speed [--runs 80] [--agents 4] [--horizon 5] [--reps 5] [--jobs 2]
                                [--engine auto] [--dask | --no-dask]

The sweep: ``--runs`` small scenarios from fleet gen's generator (``[sweep.generate]``,
``--agents`` agents each, seeds 0, 1, ...) times ``links.loss`` in [0, 0.2], each run cut to
``--horizon`` seconds of simulated time with ``stop_when_done = false`` (so every run takes
the same number of steps). Four ways to run it, measured side by side in one run of the
bench, interleaved (each repetition runs the four, in a rotating order, so drift and the
machine's other load hit all alike):

  (a) bare ``simulate()`` calls in a loop in this process, on the scenarios the sweep runs
      (built beforehand with ``fleet.sweep.scenario_for`` on the planned tasks; that build is
      timed apart and not counted in (a));
  (b) ``run_sweep(..., jobs=1)``: the sweep in this process (building each scenario, running
      it, hashing it, writing the CSV table row by row, rewriting it in order at the end);
  (c) ``run_sweep(..., jobs=J)``: J local worker processes (spawned afresh by each sweep, as
      ``fleet sweep --jobs J`` does: their start-up counts);
  (d) ``run_sweep(..., scheduler=...)``: a local Dask cluster, a scheduler and J one-thread
      workers on 127.0.0.1 that the bench starts (not timed) and ends by process group;
      skipped when ``distributed`` is not installed, or with ``--no-dask``.

Each table row is the median of ``--reps`` repetitions: seconds per sweep and runs/s by the
wall clock, and the CPU seconds of every process involved (this one, its reaped children,
and for (d) the cluster's processes, read from /proc), as CPU ms per run. The overhead of
(b) over (a) (the issue's goal: under 10 %) and the speedups of (c) and (d) over (a) are
medians of the per-repetition ratios. The tables of (c) and (d) are checked against (b)'s
(identical but for ``wall_s``). It prints; it asserts nothing about time (a failed run or a
table that differs makes it exit 1).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.common import (
    children_cpu,
    end_groups,
    machine,
    median_ratio,
    proc_cpu,
    rounds,
    spawn,
    tree,
)
from fleet.sim import choose_engine, simulate
from fleet.sweep import Sweep, Task, load_sweep, plan_tasks, run_sweep, scenario_for

LOOPBACK = "127.0.0.1"
LOSSES = (0.0, 0.2)
CLUSTER_TIMEOUT_S = 60.0
END_TIMEOUT_S = 10.0


def sweep_toml(runs: int, agents: int, horizon: float, engine: str) -> str:
    count = max(1, runs // len(LOSSES))
    return (
        "[sweep]\n"
        f'engine = "{engine}"\n'
        "[sweep.generate]\n"
        f"agents = {agents}\n"
        "seed = 0\n"
        f"count = {count}\n"
        "[axes]\n"
        f'"links.loss" = {json.dumps(list(LOSSES))}\n'
        f'"run.horizon" = [{float(horizon)!r}]\n'
        '"run.stop_when_done" = [false]\n'
    )


# ---- CPU time --------------------------------------------------------------------------------


@dataclass
class Clock:
    """Wall seconds, and the CPU seconds of this process, of its reaped children and of
    some other processes (a cluster's), between start and stop."""

    others: Callable[[], list[int]] = list
    wall: float = 0.0
    cpu: float = 0.0
    _t: tuple[float, float, dict[int, float]] = field(default=(0.0, 0.0, {}))

    def _cpu_now(self) -> tuple[float, dict[int, float]]:
        own = time.process_time() + children_cpu()
        return own, {p: proc_cpu(p) for p in tree(self.others())}

    def __enter__(self) -> Clock:
        own, others = self._cpu_now()
        self._t = (time.perf_counter(), own, others)
        return self

    def __exit__(self, *exc: object) -> None:
        own, others = self._cpu_now()
        w0, c0, o0 = self._t
        self.wall = time.perf_counter() - w0
        # a process of the cluster that started in between counts from 0
        self.cpu = own - c0 + sum(v - o0.get(p, 0.0) for p, v in others.items())


# ---- a local Dask cluster, by hand -----------------------------------------------------------


def dask_command() -> list[str]:
    script = shutil.which("dask", path=str(Path(sys.executable).parent))
    return [script] if script else [sys.executable, "-m", "dask"]


def _distributed() -> Any:
    return importlib.import_module("distributed")  # untyped: used as Any


class DaskCluster:
    """``dask scheduler`` and ``workers`` x ``dask worker --nworkers 1 --nthreads 1``, all on
    127.0.0.1 (the HTTP servers too: Dask starts them even with --no-dashboard), each in its
    own session; ended by process group (SIGTERM, then SIGKILL)."""

    def __init__(self, workdir: Path, workers: int) -> None:
        self.workdir = workdir
        self.workers = workers
        self.procs: list[subprocess.Popen[bytes]] = []
        self.address = ""

    def _start(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        env = dict(os.environ, DASK_TEMPORARY_DIRECTORY=str(self.workdir / "scratch"))
        with open(self.workdir / f"{name}.log", "wb") as log:
            p = spawn(
                [*dask_command(), *args],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                new_session=True,
            )
        self.procs.append(p)
        return p

    def _wait(self, what: str, probe: Callable[[], Any], deadline: float) -> Any:
        while True:
            got = probe()
            if got:
                return got
            for p in self.procs:
                if p.poll() is not None:
                    raise RuntimeError(f"{what}: a Dask process exited with {p.returncode}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"{what}: not within {CLUSTER_TIMEOUT_S:g} s")
            time.sleep(0.05)  # polling a condition with a deadline

    def start(self) -> str:
        distributed = _distributed()
        deadline = time.monotonic() + CLUSTER_TIMEOUT_S
        quiet = ["--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0"]
        info = self.workdir / "scheduler.json"
        self._start(
            "scheduler",
            ["scheduler", "--host", LOOPBACK, "--port", "0", *quiet, "--scheduler-file", str(info)],
        )

        def address() -> str | None:
            try:
                return str(json.loads(info.read_text(encoding="utf-8"))["address"])
            except (OSError, ValueError, KeyError):
                return None

        self.address = self._wait("the scheduler's address", address, deadline)
        one = ["--nworkers", "1", "--nthreads", "1", "--host", LOOPBACK, *quiet]
        for n in range(self.workers):
            scratch = ["--local-directory", str(self.workdir / "scratch"), "--name", f"w{n}"]
            self._start(f"worker-{n}", ["worker", self.address, *one, *scratch])
        client = distributed.Client(self.address, timeout="20s")
        try:
            self._wait(
                f"{self.workers} workers",
                lambda: len(client.scheduler_info()["workers"]) == self.workers,
                deadline,
            )
        finally:
            client.close()
        return self.address

    def warm(self, task: Task) -> None:
        """One run on each worker: its imports and first run are not timed."""
        from fleet.sweep import run_task

        distributed = _distributed()

        client = distributed.Client(self.address, timeout="20s")
        try:
            workers = list(client.scheduler_info()["workers"])
            futs = [client.submit(run_task, task, workers=[w], pure=False) for w in workers]
            client.gather(futs)
        finally:
            client.close()

    def pids(self) -> list[int]:
        return [p.pid for p in self.procs if p.poll() is None]

    def close(self) -> None:
        # by process group: the nanny's worker process, if it outlived its nanny, is in it
        end_groups(self.procs, END_TIMEOUT_S)


# ---- the variants ----------------------------------------------------------------------------


@dataclass
class Variant:
    label: str
    run: Callable[[int], list[dict[str, Any]] | None]  # rep -> the table's rows (None: (a))
    others: Callable[[], list[int]] = list
    walls: list[float] = field(default_factory=list)
    cpus: list[float] = field(default_factory=list)
    rows: list[dict[str, Any]] | None = None


def without_wall(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def bench(args: argparse.Namespace, tmp: Path) -> int:
    path = tmp / "sweep.toml"
    path.write_text(sweep_toml(args.runs, args.agents, args.horizon, args.engine), "utf-8")
    sweep: Sweep = load_sweep(path)
    tasks = plan_tasks(sweep)
    t0 = time.perf_counter()
    scenarios = [scenario_for(t) for t in tasks]
    build_s = time.perf_counter() - t0
    sc0 = scenarios[0]
    engine = choose_engine(sc0, tasks[0].engine)
    print(
        f"sweep: {len(tasks)} runs: {len(sweep.bases)} generated scenarios ({args.agents} "
        f"agents, seeds 0-{len(sweep.bases) - 1}) x links.loss {list(LOSSES)}; "
        f"{args.horizon:g} s of simulated time each ({sc0.steps} steps, stop_when_done off), "
        f"engine {args.engine} -> {engine}"
    )
    simulate(sc0, None, None, tasks[0].engine)  # warm-up: imports, first-call costs
    run_sweep(sweep, tmp / "warm.csv", jobs=1)

    def bare(rep: int) -> None:
        for sc, t in zip(scenarios, tasks, strict=True):
            simulate(sc, None, None, t.engine)

    def swept(tag: str, **kw: Any) -> Callable[[int], list[dict[str, Any]]]:
        def run(rep: int) -> list[dict[str, Any]]:
            res = run_sweep(sweep, tmp / f"{tag}-{rep}.csv", **kw)
            return res.rows

        return run

    variants = [
        Variant("(a) bare simulate() loop", bare),
        Variant("(b) run_sweep jobs=1", swept("b", jobs=1)),
        Variant(f"(c) run_sweep jobs={args.jobs}", swept("c", jobs=args.jobs)),
    ]
    cluster: DaskCluster | None = None
    note = ""
    if not args.dask:
        note = "(d) Dask: skipped (--no-dask)"
    elif importlib.util.find_spec("distributed") is None:
        note = "(d) Dask: skipped (distributed is not installed: pip install -e '.[cluster]')"
    else:
        (tmp / "dask").mkdir()
        cluster = DaskCluster(tmp / "dask", args.jobs)
    try:
        if cluster is not None:
            t0 = time.perf_counter()
            address = cluster.start()
            cluster.warm(tasks[0])
            up_s = time.perf_counter() - t0
            variants.append(
                Variant(
                    f"(d) Dask, {args.jobs} workers",
                    swept("d", scheduler=address),
                    others=cluster.pids,
                )
            )
            note = (
                f"(d) Dask: scheduler and {args.jobs} workers on {LOOPBACK} up and warm in "
                f"{up_s:.1f} s (not timed); each sweep connects its own client"
            )
        for rep, order in rounds(variants, args.reps, "rotate"):
            for v in order:
                with Clock(v.others) as c:
                    rows = v.run(rep)
                v.walls.append(c.wall)
                v.cpus.append(c.cpu)
                if rows is not None and v.rows is None:
                    v.rows = rows
    finally:
        if cluster is not None:
            cluster.close()
    return report(variants, len(tasks), build_s, args.reps, note)


def report(variants: list[Variant], runs: int, build_s: float, reps: int, note: str) -> int:
    a = variants[0]
    print(
        f"{reps} repetitions, interleaved; medians; CPU: this process, its reaped children and "
        "the cluster's processes"
    )
    print(
        f"  {'':<28}{'s/sweep':>9}{'runs/s':>9}{'x (a)':>8}{'CPU s':>8}{'CPU ms/run':>11}"
        f"{'x (a) CPU':>10}"
    )
    for v in variants:
        wall, cpu = statistics.median(v.walls), statistics.median(v.cpus)
        speed = median_ratio(a.walls, v.walls)
        cpu_x = median_ratio(v.cpus, a.cpus)
        print(
            f"  {v.label:<28}{wall:>9.3f}{runs / wall:>9.1f}{speed:>8.2f}{cpu:>8.2f}"
            f"{1000 * cpu / runs:>11.2f}{cpu_x:>10.2f}"
        )
    if note:
        print(f"  {note}")
    b = variants[1]
    over_wall = 100 * (median_ratio(b.walls, a.walls) - 1)
    over_cpu = 100 * (median_ratio(b.cpus, a.cpus) - 1)
    share = 100 * build_s / statistics.median(a.walls)
    print(
        f"overhead of (b) over (a): {over_wall:+.1f} % by wall clock, {over_cpu:+.1f} % by CPU "
        f"time (the goal: under 10 %); building the scenarios alone (scenario_for, once, "
        f"{1000 * build_s / runs:.2f} ms a run) is {share:.1f} % of (a)"
    )
    for v in variants[2:]:
        print(f"speedup of {v.label} over (a): {median_ratio(a.walls, v.walls):.2f}x by wall clock")
    rc = 0
    ref = without_wall(b.rows or [])
    failed = [r for r in ref if r.get("error")]
    if failed:
        print(f"FAILED RUNS in (b): {len(failed)}, e.g. {failed[0]['error']}")
        rc = 1
    for v in variants[2:]:
        same = without_wall(v.rows or []) == ref
        print(f"table of {v.label}: {'identical to' if same else 'DIFFERS from'} (b)'s but wall_s")
        rc = rc or (0 if same else 1)
    return rc


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=80, help="runs in the sweep, about (default 80)")
    ap.add_argument("--agents", type=int, default=4, help="agents a scenario (default 4)")
    ap.add_argument(
        "--horizon", type=float, default=5.0, help="simulated seconds a run (default 5)"
    )
    ap.add_argument("--reps", type=int, default=5, help="repetitions of each (default 5)")
    ap.add_argument("--jobs", type=int, default=2, help="workers of (c) and (d) (default 2)")
    ap.add_argument("--engine", choices=("auto", "scalar", "fast"), default="auto")
    ap.add_argument(
        "--dask",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="(d), on a local Dask cluster (default on, when distributed is installed)",
    )
    args = ap.parse_args(argv)
    if args.runs < len(LOSSES) or args.reps < 1 or args.agents < 1 or args.jobs < 2:
        ap.error(f"expected --runs >= {len(LOSSES)}, --reps >= 1, --agents >= 1, --jobs >= 2")
    if not args.horizon > 0:
        ap.error("--horizon: expected a time > 0")
    t0 = time.perf_counter()
    print(machine("distributed"))
    with tempfile.TemporaryDirectory(prefix="fleet-bench-sweep-") as tmp:
        rc = bench(args, Path(tmp))
    print(f"({time.perf_counter() - t0:.1f} s in all)")
    return rc


if __name__ == "__main__":
    sys.exit(main())
