"""The scale goals of ``fleet sim`` and ``fleet sweep``, measured as a new user sees them.

    python -m bench.sim_scale [--case paper|n1000|n10k|start|sweep|install ...] [--reps N]
                              [--quick] [--cap S] [--mem-cap-gb G]

Every figure is the wall time of a CLI command (``python -m fleet.cli``, this Python's install:
the default one, numba included), run as a subprocess from the repository's root. A rate is
the extra work of a long horizon over a short one divided by the extra wall time, so that the
start-up (imports, loading the compiled kernels, building the scenario), the record's end and
the kernels' load count once and cancel; each horizon runs ``--reps`` times, interleaved, and
the medians are taken. Each case prints its figure, the goal and the ratio figure / goal
(>= 1: met; for a ceiling, goal / figure), with the load average when it ran.

Cases (``--case``, any number; all by default):

  paper    configs/paper.toml recorded with the default channels (``stop_when_done = false``),
           horizon 600 s against 150 s: agent-steps/s (goal >= 300,000)
  n1000    N = 1,000, every follower hears all (``fleet gen --agents 1000 --hears all``),
           recorded: steps/s (goal >= 25)
  n10k     configs/fleet10k.toml (10,000 agents, each follower hears its 8 nearest, 3
           obstacles), recorded: steps/s (goal >= 100)
  start    configs/fleet10k.toml: the peak RSS of the command (VmHWM, polled from /proc) and
           its start-up to step 0: from the command's start to its first progress line on
           stderr (``fleet sim: t = ..., step K/...``, the plain status of a run whose stderr
           is not a terminal; K is the first step reported, printed), goals <= 2 GB, <= 10 s
  sweep    80 runs of 20 s: 20 scenarios of 6-12 agents (``fleet gen``, seeds 0-19, 6 + seed % 7
           agents) x controller.law [paper, safe] x links.loss [0, 0.2], ``fleet sweep --jobs 2``:
           runs/s of the whole command, and the marginal rate against a 0.01 s horizon
           (goal >= 20 runs/s)
  install  ``fleet sim configs/paper.toml`` with a cold numba cache (an empty NUMBA_CACHE_DIR:
           as right after install) and again (goals <= 20 s; <= 0.8 s); the same with
           ``--engine fast`` and for configs/fleet50.toml (a 50-agent crowd, ``--no-record``);
           and where a cold compile goes: numba's compile events per function, the signatures
           compiled and loaded from the cache (a second run must load, not compile)

A command that runs longer than ``--cap`` seconds, or whose RSS passes ``--mem-cap-gb``, is
ended (by its pid) and its case reported as not run, saying why. ``--quick`` shrinks every case
(small fleets, short horizons, one rep) for the test; its figures mean nothing.

``python -m bench.sim_scale --probe CONFIG [--engine E]`` (used by the install case and the
tests) runs CONFIG in this process with no record and prints one JSON line: the engine and
backend, the wall seconds of the run, numba's compile events by function, and each kernel's
signatures, cache hits and misses.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.common import (
    PAPER,
    ROOT,
    children_cpu,
    end_by_pid,
    fleet_cli,
    load_average,
    machine,
    proc_stat,
    rounds,
    scenario_copy,
)

CASES = ("paper", "n1000", "n10k", "start", "sweep", "install")
FLEET10K = ROOT / "configs" / "fleet10k.toml"
FLEET50 = ROOT / "configs" / "fleet50.toml"
#: the first plain status line of fleet sim (fleet/status.py, RunStatus.line)
STATUS_PREFIX = "fleet sim: t = "
GB = 1024.0


# ---- running a command -----------------------------------------------------------------------


@dataclass
class Run:
    """A finished (or ended) command: exit code, wall time, CPU time (its and its reaped
    children's, from this process's RUSAGE_CHILDREN), peak RSS (MB, the largest VmHWM polled),
    when its first status line came (s after its start, or None), that line, and why it was
    ended (None: it ended by itself)."""

    code: int | None
    wall_s: float
    cpu_s: float
    peak_mb: float
    first_status_s: float | None = None
    first_status: str = ""
    ended: str | None = None
    stdout: str = ""
    stderr: str = ""

    @property
    def ok(self) -> bool:
        return self.ended is None and self.code in (0, 1)  # 1: a goal missed, ran to the end

    def why(self) -> str:
        if self.ended is not None:
            return f"{self.ended}, after {self.wall_s:.0f} s"
        tail = (self.stderr.strip().splitlines() or ["no output"])[-1]
        return f"exit {self.code}: {tail}"


def run_command(
    argv: list[str],
    cap_s: float,
    mem_cap_mb: float,
    env: dict[str, str] | None = None,
    poll_s: float = 0.05,
) -> Run:
    """Run ``argv`` from the repository's root, its stdout and stderr read in threads (each
    stderr line timestamped), its VmHWM polled every ``poll_s``; ended by pid past ``cap_s``
    or ``mem_cap_mb``."""
    c0 = children_cpu()  # one command at a time: the difference is this one's
    t0 = time.perf_counter()
    p = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=env,
    )
    out: list[str] = []
    err: list[str] = []
    first: list[tuple[float, str]] = []

    def read_out() -> None:
        assert p.stdout is not None
        out.extend(p.stdout)

    def read_err() -> None:
        assert p.stderr is not None
        for line in p.stderr:
            if not first and line.startswith(STATUS_PREFIX):
                first.append((time.perf_counter() - t0, line.strip()))
            err.append(line)

    readers = [threading.Thread(target=f, daemon=True) for f in (read_out, read_err)]
    for r in readers:
        r.start()
    peak = 0.0
    ended: str | None = None
    while p.poll() is None:
        st = proc_stat(p.pid)
        if st is not None:
            peak = max(peak, st.hwm_mb, st.rss_mb)
        if peak > mem_cap_mb:
            ended = f"ended: its RSS passed {mem_cap_mb / GB:g} GB (--mem-cap-gb)"
        elif time.perf_counter() - t0 > cap_s:
            ended = f"ended: still running after {cap_s:g} s (--cap)"
        if ended is not None:
            end_by_pid([p.pid])
            break
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=poll_s)  # the poll period: waiting for the exit, or the next sample
    code = p.wait()
    wall = time.perf_counter() - t0
    cpu = children_cpu() - c0
    for r in readers:
        r.join(timeout=10)
    f = first[0] if first else (None, "")
    return Run(code, wall, cpu, peak, f[0], f[1], ended, "".join(out), "".join(err))


# ---- the figures -----------------------------------------------------------------------------


@dataclass
class Figure:
    """One measured figure beside its goal: ``at_least`` (a rate) or a ceiling."""

    case: str
    label: str
    value: float | None  # None: not measured (why in note)
    unit: str
    goal: float
    at_least: bool
    note: str = ""
    load: str = field(default_factory=load_average)

    def ratio(self) -> float | None:
        if self.value is None:
            return None
        if self.at_least:
            return self.value / self.goal
        return self.goal / self.value if self.value > 0 else math.inf

    def line(self) -> str:
        sign = ">=" if self.at_least else "<="
        if self.value is None:
            return f"  {self.label}: not run ({self.note}); goal {sign} {self.goal:,g} {self.unit}"
        r = self.ratio()
        met = "met" if r is not None and r >= 1.0 else "not met"
        note = f"; {self.note}" if self.note else ""
        return (
            f"  {self.label}: {_num(self.value)} {self.unit}; goal {sign} {self.goal:,g}; "
            f"ratio {r:.3g} ({met}){note}  [{self.load}]"
        )


def _num(x: float | None) -> str:
    if x is None:
        return "not measured"
    return f"{x:,.0f}" if abs(x) >= 100 else f"{x:.3g}"


@dataclass
class Bench:
    args: argparse.Namespace
    tmp: Path
    figures: list[Figure] = field(default_factory=list)

    @property
    def cap(self) -> float:
        return float(self.args.cap)

    @property
    def mem_mb(self) -> float:
        return float(self.args.mem_cap_gb) * GB

    def add(self, fig: Figure) -> None:
        self.figures.append(fig)
        print(fig.line(), flush=True)

    def run(self, argv: list[str], env: dict[str, str] | None = None) -> Run:
        return run_command(argv, self.cap, self.mem_mb, env)

    def horizons(
        self, make: Callable[[float], Path], short: float, long: float, extra: Sequence[str]
    ) -> tuple[dict[float, list[Run]], str | None]:
        """``fleet sim CONFIG --quiet EXTRA`` at two horizons, ``--reps`` times each,
        interleaved; the runs by horizon, or why it stopped (a run that failed or was ended)."""
        cfgs = {h: make(h) for h in (short, long)}
        runs: dict[float, list[Run]] = {short: [], long: []}
        for _, order in rounds([short, long], self.args.reps):
            for h in order:
                r = self.run(fleet_cli("sim", str(cfgs[h]), "--quiet", *extra))
                if not r.ok:
                    return runs, f"the {h:g} s run: {r.why()}"
                runs[h].append(r)
        return runs, None


def rate(
    runs: dict[float, list[Run]], short: float, long: float, work: float, clock: str = "wall"
) -> float | None:
    """``work`` (the long horizon's extra work) over the difference of the median wall (or
    CPU) times; None when the long run took no longer than the short (the difference is
    below the noise: no figure, rather than an infinite one)."""

    def med(h: float) -> float:
        return statistics.median(r.wall_s if clock == "wall" else r.cpu_s for r in runs[h])

    dw = med(long) - med(short)
    return work / dw if dw > 0 else None


def steps_of(path: Path) -> int:
    run = tomllib.loads(path.read_text(encoding="utf-8"))["run"]
    return math.floor(run["horizon"] / run.get("dt", 0.01) + 1e-9) + 1


def at_horizon(src: Path, dest_dir: Path, tag: str) -> Callable[[float], Path]:
    """``src`` at a horizon, run to it (``stop_when_done = false``), as a file."""

    def make(h: float) -> Path:
        return scenario_copy(
            src,
            dest_dir / f"{tag}-{h:g}.toml",
            run={"horizon": h, "stop_when_done": False},
        )

    return make


def gen_file(dest: Path, *options: str) -> Path:
    """A scenario made by ``fleet gen OPTIONS --out DEST`` (the CLI, as a user makes it)."""
    subprocess.run(
        fleet_cli("gen", *options, "--out", str(dest)),
        check=True,
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
    )
    return dest


def fleet_rate_case(
    b: Bench, case: str, label: str, src: Path, n: int, short: float, long: float, goal: float
) -> None:
    """steps/s of a recorded ``fleet sim`` of ``src`` (``n`` agents), long minus short."""
    make = at_horizon(src, b.tmp, case)
    out = ["--out", str(b.tmp / f"{case}.mcap")]
    runs, why = b.horizons(make, short, long, out)
    if why is not None:
        b.add(Figure(case, label, None, "steps/s", goal, True, why))
        return
    extra = steps_of(make(long)) - steps_of(make(short))
    short_s = statistics.median(r.wall_s for r in runs[short])
    note = (
        f"per CPU second {_num(rate(runs, short, long, extra, 'cpu'))}; {extra} steps more at "
        f"{long:g} s than at {short:g} s; the {short:g} s command takes {short_s:.1f} s; peak "
        f"RSS {max(r.peak_mb for rs in runs.values() for r in rs):,.0f} MB"
    )
    value = rate(runs, short, long, extra)
    if value is None:
        note = f"the long horizon took no longer than the short: below the noise; {note}"
    b.add(Figure(case, label, value, "steps/s", goal, True, note))


# ---- the cases -------------------------------------------------------------------------------


def case_paper(b: Bench) -> None:
    """The default (engine auto: fast at these horizons), and the scalar engine beside it."""
    short, long = (5.0, 20.0) if b.args.quick else (150.0, 600.0)
    make = at_horizon(PAPER, b.tmp, "paper")
    out = ["--out", str(b.tmp / "paper.mcap")]
    for engine in ("auto", "scalar"):
        runs, why = b.horizons(make, short, long, [*out, "--engine", engine])
        label = (
            f"paper, recorded with the default channels ({long:g} s - {short:g} s horizon), "
            f"--engine {engine}"
        )
        if why is not None:
            b.add(Figure("paper", label, None, "agent-steps/s", 300_000, True, why))
            continue
        work = 4 * (steps_of(make(long)) - steps_of(make(short)))
        note = f"per CPU second {_num(rate(runs, short, long, work, 'cpu'))}"
        value = rate(runs, short, long, work)
        if value is None:
            note = f"the long horizon took no longer than the short: below the noise; {note}"
        b.add(Figure("paper", label, value, "agent-steps/s", 300_000, True, note))


def case_n1000(b: Bench) -> None:
    n = 60 if b.args.quick else 1000
    src = gen_file(b.tmp / f"all{n}.toml", "--agents", str(n), "--hears", "all", "--seed", "0")
    short, long = (0.02, 5.0) if b.args.quick else (0.05, 0.5)
    label = f"N = {n:,}, every follower hears all, recorded"
    fleet_rate_case(b, "n1000", label, src, n, short, long, 25)


def sparse_fleet(b: Bench) -> tuple[Path, int]:
    """configs/fleet10k.toml, or (quick) a fleet of 300 made the same way."""
    if not b.args.quick:
        return FLEET10K, 10_000
    opts = ("--agents", "300", "--obstacles", "3", "--hears", "8", "--pick", "nearest")
    return gen_file(b.tmp / "sparse300.toml", *opts, "--seed", "0"), 300


def case_n10k(b: Bench) -> None:
    src, n = sparse_fleet(b)
    short, long = (0.01, 2.0) if b.args.quick else (0.05, 0.5)
    label = f"N = {n:,}, each follower hears 8, 3 obstacles, recorded"
    fleet_rate_case(b, "n10k", label, src, n, short, long, 100)


def case_start(b: Bench) -> None:
    src, n = sparse_fleet(b)
    cfg = at_horizon(src, b.tmp, "start")(0.02)
    r = b.run(fleet_cli("sim", str(cfg), "--out", str(b.tmp / "start.mcap")))
    label = f"N = {n:,}"
    if r.ended is not None:
        note = f"{r.why()}; peak RSS so far {r.peak_mb:,.0f} MB"
        b.add(Figure("start", f"{label}: peak RSS", None, "MB", 2 * GB, False, note))
        b.add(Figure("start", f"{label}: start-up to step 0", None, "s", 10, False, r.why()))
        return
    b.add(Figure("start", f"{label}: peak RSS", r.peak_mb, "MB", 2 * GB, False, "VmHWM"))
    if r.first_status_s is None:
        why = f"no status line on stderr ({r.why()})"
        b.add(Figure("start", f"{label}: start-up to step 0", None, "s", 10, False, why))
        return
    step = r.first_status.split("step ", 1)[-1].split(",", 1)[0]
    note = f"to the first status line, at step {step}; the command took {r.wall_s:.1f} s"
    b.add(Figure("start", f"{label}: start-up to step 0", r.first_status_s, "s", 10, False, note))


def sweep_files(b: Bench, scenarios: int, horizon: float) -> Path:
    """The sweep of the case: ``scenarios`` files from fleet gen (6 + seed % 7 agents) x law x
    loss, every run ``horizon`` s long."""
    d = b.tmp / "sweep"
    d.mkdir(exist_ok=True)
    names = []
    for s in range(scenarios):
        name = f"s{s}.toml"
        if not (d / name).exists():
            gen_file(d / name, "--agents", str(6 + s % 7), "--seed", str(s))
        names.append(name)
    path = d / f"sweep-{horizon:g}.toml"
    path.write_text(
        "[sweep]\n"
        f"base = {json.dumps(names)}\n\n"
        "[axes]\n"
        '"controller.law" = ["paper", "safe"]\n'
        '"links.loss" = [0.0, 0.2]\n'
        f'"run.horizon" = [{horizon!r}]\n'
        '"run.stop_when_done" = [false]\n',
        encoding="utf-8",
    )
    return path


def case_sweep(b: Bench) -> None:
    scenarios, horizon = (2, 0.5) if b.args.quick else (20, 20.0)
    runs = 4 * scenarios
    label = f"{runs} runs of {horizon:g} s, fleet sweep --jobs 2"
    walls: dict[float, list[float]] = {horizon: [], 0.01: []}
    cpus: list[float] = []
    for _, order in rounds([horizon, 0.01], b.args.reps):
        for h in order:
            sw = sweep_files(b, scenarios, h)
            out = b.tmp / f"sweep-{h:g}.csv"
            out.unlink(missing_ok=True)  # a sweep resumes a table it finds: start afresh
            r = b.run(fleet_cli("sweep", str(sw), "--out", str(out), "--jobs", "2", "--quiet"))
            if not r.ok:
                b.add(Figure("sweep", label, None, "runs/s", 20, True, r.why()))
                return
            walls[h].append(r.wall_s)
            if h == horizon:
                cpus.append(r.cpu_s)
    whole = statistics.median(walls[horizon])
    dw = whole - statistics.median(walls[0.01])
    marginal = runs / dw if dw > 0 else math.inf
    cpu = statistics.median(cpus)
    note = (
        f"the whole command, {whole:.1f} s wall, {cpu:.1f} s CPU (all its processes); marginal "
        f"(against a 0.01 s horizon) {marginal:.3g} runs/s"
    )
    b.add(Figure("sweep", label, runs / whole, "runs/s", 20, True, note))


def probe_command(cfg: Path, engine: str) -> list[str]:
    return [sys.executable, "-m", "bench.sim_scale", "--probe", str(cfg), "--engine", engine]


def probe_env(cache: Path) -> dict[str, str]:
    return dict(os.environ, NUMBA_CACHE_DIR=str(cache))


def case_install(b: Bench) -> None:
    quick = b.args.quick
    paper = at_horizon(PAPER, b.tmp, "install")(1.0) if quick else PAPER
    out = ["--out", str(b.tmp / "install.mcap")]
    # (label, args, the goal of its second run: the paper's, which auto runs on the scalar
    # engine; the fast engine's second runs are told beside, with what the compile cost)
    cases: list[tuple[str, list[str], float | None]] = [
        ("fleet sim configs/paper.toml", ["sim", str(paper), "--quiet", *out], 0.8),
    ]
    if not quick:  # a cold compile takes minutes of CPU: not in the quick mode
        fast = ["sim", str(paper), "--quiet", "--engine", "fast", *out]
        crowd = ["sim", str(FLEET50), "--quiet", "--no-record"]
        cases.append(("fleet sim configs/paper.toml --engine fast", fast, None))
        cases.append(("fleet sim configs/fleet50.toml --no-record (auto: fast)", crowd, None))
    for label, args, warm_goal in cases:
        cache = Path(tempfile.mkdtemp(prefix="numba-cold-", dir=b.tmp))
        env = probe_env(cache)
        cold = b.run(fleet_cli(*args), env)
        warm = b.run(fleet_cli(*args), env)
        for name, r, goal in (("right after install", cold, 20.0), ("again", warm, warm_goal)):
            fig = f"{label}, {name}"
            note = f"{r.cpu_s:.2f} s CPU; peak RSS {r.peak_mb:,.0f} MB"
            if goal is None:
                print(f"  {fig}: {r.wall_s:.2f} s ({note})  [{load_average()}]")
            elif not r.ok:
                b.add(Figure("install", fig, None, "s", goal, False, r.why()))
            else:
                b.add(Figure("install", fig, r.wall_s, "s", goal, False, note))
        if cold.ok and warm.ok:
            print(
                f"  {label}: the first run's extra (the compile): {cold.wall_s - warm.wall_s:.1f} s"
                f" wall, {cold.cpu_s - warm.cpu_s:.1f} s CPU"
            )
    # where a cold compile goes, and a second run loads it all (quick: numba's own cache
    # locator, beside the kernels' source or the user's cache directory, cold or not)
    cache = Path(tempfile.mkdtemp(prefix="numba-probe-", dir=b.tmp))
    env = None if quick else probe_env(cache)
    for name in ("default", "default again") if quick else ("cold", "warm"):
        r = b.run(probe_command(paper, "fast"), env)
        if not r.ok:
            print(f"  compile probe ({name}): {r.why()}")
            continue
        print_probe(name, json.loads(r.stdout.strip().splitlines()[-1]))


def print_probe(name: str, got: dict[str, Any]) -> None:
    kernels = got["kernels"]
    misses = sum(k["misses"] for k in kernels.values())
    hits = sum(k["hits"] for k in kernels.values())
    sigs = sum(k["signatures"] for k in kernels.values())
    print(
        f"  compile probe ({name} cache), paper --engine fast in one process: run "
        f"{got['run_s']:.2f} s wall, {got['run_cpu_s']:.2f} s CPU; {sigs} kernel signatures, "
        f"{misses} compiled (cache misses), {hits} loaded (cache hits); backend {got['backend']}"
    )
    events = got["compile"]
    if events:
        total = sum(e["self_s"] for e in events.values())
        print(f"    numba compile events, {total:.1f} s in all (self time, wall):")
        top = sorted(events.items(), key=lambda kv: -kv[1]["self_s"])[:10]
        for fn, e in top:
            print(f"      {fn:<34}{e['count']:>4} x {e['self_s']:>7.2f} s")


# ---- the probe (a child process) -------------------------------------------------------------


def probe(config: str, engine: str) -> dict[str, Any]:
    """Run ``config`` with no record in this process; numba's compile events by function
    (self time: a compile's own, without the compiles it set off) and each kernel's
    signatures, cache hits and misses."""
    from fleet.core.config import load_scenario
    from fleet.sim import choose_engine, fast_backend, simulate

    sc = load_scenario(config)
    chosen = choose_engine(sc, engine)
    backend = fast_backend() if chosen == "fast" else "scalar"
    recorder: Any = None
    events: list[tuple[float, Any]] = []
    if backend == "numba":
        from numba.core import event

        recorder = event.RecordingListener()
        event.register("numba:compile", recorder)
    w0, c0 = time.perf_counter(), time.process_time()
    simulate(sc, None, None, chosen)
    w1, c1 = time.perf_counter(), time.process_time()
    compile_s: dict[str, dict[str, float]] = {}
    kernels: dict[str, dict[str, int]] = {}
    if recorder is not None:
        from numba.core import event

        event.unregister("numba:compile", recorder)
        events = list(recorder.buffer)
        compile_s = _compile_times(events)
        kernels = kernel_stats()
    return {
        "engine": chosen,
        "backend": backend,
        "run_s": w1 - w0,
        "run_cpu_s": c1 - c0,
        "compile": compile_s,
        "kernels": kernels,
    }


def _compile_times(events: list[tuple[float, Any]]) -> dict[str, dict[str, float]]:
    stack: list[list[Any]] = []  # [start, name, child time]
    out: dict[str, dict[str, float]] = {}
    for ts, ev in events:
        d = ev.data.get("dispatcher")
        fn = getattr(d, "py_func", None)
        name = f"{fn.__module__.rsplit('.', 1)[-1]}.{fn.__name__}" if fn is not None else "?"
        if ev.is_start:
            stack.append([ts, name, 0.0])
        elif stack:
            t0, nm, child = stack.pop()
            took = ts - t0
            if stack:
                stack[-1][2] += took
            e = out.setdefault(nm, {"count": 0, "self_s": 0.0})
            e["count"] += 1
            e["self_s"] += took - child
    return out


def kernel_stats() -> dict[str, dict[str, int]]:
    """Each numba dispatcher of fleet.fast.kernel: signatures compiled or loaded in this
    process, and its cache hits and misses."""
    import numba

    from fleet.fast import kernel

    out: dict[str, dict[str, int]] = {}
    for name in sorted(vars(kernel)):
        f = getattr(kernel, name)
        if isinstance(f, numba.core.registry.CPUDispatcher):
            st = f.stats
            out[name] = {
                "signatures": len(f.signatures),
                "hits": sum(st.cache_hits.values()),
                "misses": sum(st.cache_misses.values()),
            }
    return out


# ---- main ------------------------------------------------------------------------------------

RUNNERS: dict[str, Callable[[Bench], None]] = {
    "paper": case_paper,
    "n1000": case_n1000,
    "n10k": case_n10k,
    "start": case_start,
    "sweep": case_sweep,
    "install": case_install,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--case", nargs="+", choices=CASES, default=list(CASES), help="(default all)")
    ap.add_argument("--reps", type=int, default=3, help="runs of each horizon (default 3)")
    ap.add_argument("--quick", action="store_true", help="tiny cases, one rep (for the test)")
    ap.add_argument("--cap", type=float, default=900.0, help="the most s a command may run")
    ap.add_argument("--mem-cap-gb", type=float, default=8.0, help="the most RSS a command may use")
    ap.add_argument("--probe", metavar="CONFIG", help=argparse.SUPPRESS)
    ap.add_argument("--engine", default="fast", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.probe is not None:
        print(json.dumps(probe(args.probe, args.engine)))
        return 0
    if args.reps < 1 or not args.cap > 0 or not args.mem_cap_gb > 0:
        ap.error("expected --reps >= 1, --cap > 0 and --mem-cap-gb > 0")
    if args.quick:
        args.reps = 1
    print(machine("scipy", "llvmlite"))
    print(
        "each figure: the wall time of the CLI command (long horizon minus short), medians of "
        f"{args.reps} interleaved runs; ratio = figure / goal (a ceiling: goal / figure)"
    )
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fleet-bench-scale-") as tmp:
        b = Bench(args, Path(tmp))
        for case in args.case:
            print(f"{case}:", flush=True)
            RUNNERS[case](b)
    print(f"({time.perf_counter() - t0:.0f} s in all; {load_average()} at the end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
