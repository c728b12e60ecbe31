"""How fast ``fleet sim`` runs: agent-steps per second with and without recording.

    python bench/sim_speed.py [CONFIG] [--reps N] [--agents N ...] [--big-reps N]

Runs CONFIG (default configs/paper.toml) in-process through :func:`fleet.sim.run_sim`, once
recording to a temporary MCAP file (as ``fleet sim --out`` does: Recorder opened, run, finished)
and once without a recorder, ``--reps`` times each, and prints the median agent-steps/s of each,
their ratio, and the machine. Then does the same for generated larger fleets (``hears = "all"``
inside a big disc; ``--agents`` with no sizes skips them) so that the scaling is visible.
It only prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from fleet.core.config import Scenario, loads_scenario
from fleet.core.record import Recorder
from fleet.sim import SimResult, run_sim

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = ROOT / "configs" / "paper.toml"


def big_fleet_toml(n: int, horizon: float = 10.0) -> str:
    """``n`` agents on a ring of a big disc, each heading for a point near the opposite side,
    every agent hearing every other (the leader hears nobody, as in the paper)."""
    ring = max(4.0, 0.5 * n / math.pi)  # keeps neighbours on the ring ~1 apart
    R0 = ring + 3.0
    lines = [
        "[run]",
        f'name = "bench{n}"',
        "seed = 0",
        "dt = 0.01",
        f"horizon = {horizon!r}",
        "goal_tolerance = 0.05",
        "stop_when_done = false",
        "",
        "[controller]",
        "delta = 1.5",
        'barrier = "log"',
        'phi_dot = "finite_difference"',
        "",
        "[region]",
        "center = [0.0, 0.0]",
        f"R0 = {R0!r}",
        "",
        "[[obstacles]]",
        "center = [0.3, -0.2]",
        "radius = 0.4",
        "",
    ]
    for i in range(n):
        a = 2.0 * math.pi * i / n
        g = a + math.pi + 0.7  # not exactly antipodal: no symmetric deadlock at the centre
        sx, sy = ring * math.cos(a), ring * math.sin(a)
        gx, gy = 0.8 * ring * math.cos(g), 0.8 * ring * math.sin(g)
        leader = i == 0
        lines += [
            "[[agents]]",
            f"id = {i + 1}",
            f'role = "{"leader" if leader else "follower"}"',
            f"start = [{sx!r}, {sy!r}]",
            f"goal = [{gx!r}, {gy!r}]",
            "radius = 0.2",
            f"k = {0.5 if leader else 1.0}",
            "lambda = 5.0",
            "proximity = true",
            "hears = []" if leader else 'hears = "all"',
            "",
        ]
    return "\n".join(lines)


def _run_once(
    sc: Scenario, toml_text: str, record: bool, tmp: Path
) -> tuple[float, float, int, SimResult]:
    """Wall and CPU seconds of one run, the agent-steps it made, and its result."""
    w0 = time.perf_counter()
    c0 = time.process_time()
    if record:
        with Recorder(tmp / "bench.mcap", sc, mode="sim", toml_text=toml_text) as rec:
            res = run_sim(sc, rec)
            rec.finish(reason=res.reason)
    else:
        res = run_sim(sc)
    return time.perf_counter() - w0, time.process_time() - c0, res.steps * len(sc.agents), res


@dataclass
class Rates:
    """Median agent-steps/s over the repetitions: by wall clock, and per CPU second."""

    wall: float
    cpu: float
    best: float  # the fastest repetition, by wall clock


def measure(sc: Scenario, toml_text: str, reps: int) -> tuple[Rates, Rates, int, SimResult]:
    """Rates with and without recording, the agent-steps of one run, and a run's result."""
    runs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as d:
        tmp = Path(d)
        _, _, work, res = _run_once(sc, toml_text, False, tmp)  # warm-up: imports, caches
        for _ in range(reps):
            for record in (True, False):  # interleaved, so drift hits both alike
                wall, cpu, work, res = _run_once(sc, toml_text, record, tmp)
                runs[record].append((work / wall, work / cpu if cpu > 0 else math.inf))

    def rates(rs: list[tuple[float, float]]) -> Rates:
        return Rates(
            statistics.median(r[0] for r in rs),
            statistics.median(r[1] for r in rs),
            max(r[0] for r in rs),
        )

    return rates(runs[True]), rates(runs[False]), work, res


def report(label: str, sc: Scenario, toml_text: str, reps: int) -> None:
    rec, bare, work, res = measure(sc, toml_text, reps)
    n = len(sc.agents)
    reached = sum(e <= sc.run.goal_tolerance for e in res.final_errors)
    viol = res.monitor.counts["violation"]
    print(
        f"{label}: {n} agents, {work // n} steps a run ({res.reason}, {reached}/{n} at their "
        f"goals, {viol} violation{'' if viol == 1 else 's'}), {reps} runs each, agent-steps/s:"
    )
    print(f"  {'':<14}{'median':>10}{'per CPU s':>12}{'best':>10}")
    for name, r in (("recording", rec), ("no recording", bare)):
        print(f"  {name:<14}{r.wall:>10,.0f}{r.cpu:>12,.0f}{r.best:>10,.0f}")
    print(
        f"  ratio recording / no recording: {rec.wall / bare.wall:.2f} (median), "
        f"{rec.cpu / bare.cpu:.2f} (per CPU s)"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG), metavar="CONFIG")
    ap.add_argument("--reps", type=int, default=7, help="repetitions of each variant (default 7)")
    ap.add_argument(
        "--agents",
        type=int,
        nargs="*",
        default=[20, 50],
        help='sizes of the generated hears="all" fleets (default 20 50)',
    )
    ap.add_argument("--big-reps", type=int, default=3, help="repetitions for those (default 3)")
    args = ap.parse_args(argv)

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else math.nan
    print(
        f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()} ({platform.python_implementation()}), "
        f"{platform.system()} {platform.release()}, load average {load:.2f} at start"
    )
    print(
        "(other load on the machine lowers the wall-clock rates most, the per-CPU-second "
        "ones less; 'best' is the fastest run)"
    )
    path = Path(args.config)
    text = path.read_text(encoding="utf-8")
    report(path.name, loads_scenario(text, source=str(path)), text, args.reps)
    for n in args.agents:
        text = big_fleet_toml(n)
        report(
            f"generated hears=all N={n}",
            loads_scenario(text, source=f"<bench{n}>"),
            text,
            args.big_reps,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
