"""How fast ``fleet sim`` runs: agent-steps per second, scalar and fast engine side by side.

    python -m bench.sim_speed [CONFIG] [--reps N] [--agents N ...] [--big-reps N]
                              [--goals | --no-goals] [--orca | --no-orca] [--quick]
                              [--scene | --no-scene] [--scene-reps N]

1. In-process: CONFIG (default configs/paper.toml) and generated fleets (``hears = "all"``
   inside a big disc; ``--agents`` with no sizes skips them), each with both engines, once
   recording to a temporary MCAP file (Recorder opened, run, finished, as ``fleet sim`` does)
   and once without, ``--reps`` times each: the median agent-steps/s, per CPU second, best.
   Recording includes the record's Foxglove channels (fleet/record/foxglove.py), as fleet sim's.
1b. What those channels add: CPU per step not recording, recording without them and with
   them, at N = 4 (the paper) and N = 50, with both engines.
2. The goals, as a user sees them: the ``fleet sim`` command run as a subprocess, its wall
   time (and its CPU time) taken as the difference between a long and a short horizon, so
   that start-up (imports, loading the compiled kernels, building the scenario) cancels:
   N = 4 recording; N = 4, 20, 50 with ``--no-record``; N = 1000 everyone hearing everyone.
3. ORCA (``pyrvo``, RVO2's C++ through pybind11; skipped when it is not installed): the cost
   of one agent-step at N = 50 and N = 1000 on the same ring, next to the fast engine's.

It only prints; it asserts nothing. On a loaded machine the wall-clock rates drop most; the
per-CPU-second ones are the machine's, and the table shows both.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from bench.common import PAPER, fleet_cli, machine, rounds, run_timed
from fleet.core.config import Scenario, loads_scenario
from fleet.record import open_recorder
from fleet.record.writer import Recorder
from fleet.sim import SimResult, choose_engine, run_sim, simulate

#: the longest a `fleet sim` command may take (N = 1000 on the scalar engine: ~20 s of set-up)
COMMAND_TIMEOUT_S = 900.0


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


Runner = Callable[[Scenario, "Recorder | None"], SimResult]


def _engine(name: str) -> Runner:
    if name == "scalar":
        return lambda sc, rec: run_sim(sc, rec)
    return lambda sc, rec: simulate(sc, rec, engine="fast")


SCALAR = _engine("scalar")


def _run_once(
    sc: Scenario,
    toml_text: str,
    record: bool,
    tmp: Path,
    runner: Runner = SCALAR,
    scene: bool = True,
) -> tuple[float, float, int, SimResult]:
    """Wall and CPU seconds of one run, the agent-steps it made, and its result. ``scene``:
    the record's Foxglove channels (fleet/record/foxglove.py), on as in ``fleet sim``."""
    w0 = time.perf_counter()
    c0 = time.process_time()
    if record:
        rec_path = tmp / "bench.mcap"
        with open_recorder(rec_path, sc, mode="sim", toml_text=toml_text, scene=scene) as rec:
            res = runner(sc, rec)
            rec.finish(reason=res.reason)
    else:
        res = runner(sc, None)
    return time.perf_counter() - w0, time.process_time() - c0, res.steps * len(sc.agents), res


@dataclass
class Rates:
    """Median agent-steps/s over the repetitions: by wall clock, and per CPU second."""

    wall: float
    cpu: float
    best: float  # the fastest repetition, by wall clock


def measure(
    sc: Scenario, toml_text: str, reps: int, runner: Runner = SCALAR
) -> tuple[Rates, Rates, int, SimResult]:
    """Rates with and without recording, the agent-steps of one run, and a run's result."""
    runs: dict[bool, list[tuple[float, float]]] = {True: [], False: []}
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as d:
        tmp = Path(d)
        _, _, work, res = _run_once(sc, toml_text, False, tmp, runner)  # warm-up: imports
        for _, order in rounds((True, False), reps):  # interleaved, so drift hits both alike
            for record in order:
                wall, cpu, work, res = _run_once(sc, toml_text, record, tmp, runner)
                runs[record].append((work / wall, work / cpu if cpu > 0 else math.inf))

    def rates(rs: list[tuple[float, float]]) -> Rates:
        return Rates(
            statistics.median(r[0] for r in rs),
            statistics.median(r[1] for r in rs),
            max(r[0] for r in rs),
        )

    return rates(runs[True]), rates(runs[False]), work, res


def report(label: str, sc: Scenario, toml_text: str, reps: int) -> None:
    n = len(sc.agents)
    results = {e: measure(sc, toml_text, reps, _engine(e)) for e in ("scalar", "fast")}
    _, _, work, res = results["scalar"]
    reached = sum(e <= sc.run.goal_tolerance for e in res.final_errors)
    viol = res.monitor.counts["violation"]
    print(
        f"{label}: {n} agents, {work // n} steps a run ({res.reason}, {reached}/{n} at their "
        f"goals, {viol} violation{'' if viol == 1 else 's'}), {reps} runs each, "
        f"auto picks {choose_engine(sc)}; agent-steps/s:"
    )
    print(f"  {'':<24}{'median':>11}{'per CPU s':>12}{'best':>11}")
    for engine, (rec, bare, _, _) in results.items():
        for name, r in (("recording", rec), ("no recording", bare)):
            print(f"  {engine + ' ' + name:<24}{r.wall:>11,.0f}{r.cpu:>12,.0f}{r.best:>11,.0f}")
    for engine, (rec, bare, _, _) in results.items():
        print(
            f"  {engine}: recording / no recording {rec.wall / bare.wall:.2f} (median), "
            f"{rec.cpu / bare.cpu:.2f} (per CPU s)"
        )
    fast_bare = results["fast"][1]
    print(
        f"  fast / scalar, no recording: {fast_bare.cpu / results['scalar'][1].cpu:.1f}x per CPU s"
    )


# --- 1b. what the Foxglove scene adds to recording ----------------------------------------------


def report_scene(reps: int) -> None:
    """CPU per step of a run not recording, recording without the Foxglove channels and with
    them (the default: scene and /tf at [record] scene_rate, plot at plot_rate, 10 Hz), at
    N = 4 (the paper) and N = 50 (everyone hearing everyone), with both engines."""
    print()
    print(
        "the Foxglove channels (/fleet/scene and /tf at 10 Hz, /fleet/plot at 10 Hz, /fleet/log"
        f" per event; dt = 0.01 s), CPU us a step, median of {reps} runs each:"
    )
    print(
        f"  {'':<22}{'no record':>11}{'record':>9}{'+ scene':>9}{'scene adds':>12}"
        f"{'a scene':>10}{'record x':>10}"
    )
    paper = _paper_forever(20.0)
    cases = [("N=4 paper", paper), ("N=50 all hear all", big_fleet_toml(50, 4.0))]
    with tempfile.TemporaryDirectory(prefix="fleet-bench-") as d:
        tmp = Path(d)
        for label, text in cases:
            sc = loads_scenario(text, feasible=False)
            every = max(1, round(1.0 / (sc.record.scene_rate * sc.run.dt)))
            for engine in ("scalar", "fast"):
                runner = _engine(engine)
                _run_once(sc, text, True, tmp, runner)  # warm-up: imports, kernels
                cpu: dict[str, list[float]] = {"none": [], "plain": [], "scene": []}
                for _, order in rounds(list(cpu), reps):  # interleaved, so drift hits all alike
                    for variant in order:
                        _, c, _, res = _run_once(
                            sc, text, variant != "none", tmp, runner, scene=variant == "scene"
                        )
                        cpu[variant].append(1e6 * c / res.steps)
                none, plain, scene = (statistics.median(cpu[v]) for v in cpu)
                print(
                    f"  {label + ' ' + engine:<22}{none:>11.1f}{plain:>9.1f}{scene:>9.1f}"
                    f"{scene - plain:>+12.1f}{(scene - plain) * every:>10.0f}"
                    f"{scene / plain:>10.2f}"
                )
    print(
        "  (scene adds: CPU a step; a scene: that times the steps between two scenes, i.e. "
        "the cost of one scene with its /tf and plot; record x: with / without)"
    )


# --- 2. the goals, through the fleet sim command ----------------------------------------------


@dataclass
class Goal:
    label: str
    n: int
    record: bool
    target: float  # agent-steps/s, or steps/s when per_step
    per_step: bool
    toml: Callable[[float], str]  # the scenario at a horizon (s)
    horizons: dict[str, tuple[float, float]]  # engine -> (short, long)


def _paper_forever(horizon: float) -> str:
    text = PAPER.read_text(encoding="utf-8")
    text = text.replace("stop_when_done = true", "stop_when_done = false")
    return text.replace("horizon = 60.0", f"horizon = {horizon!r}")


def goals(quick: bool) -> list[Goal]:
    """The goal cases. Each long horizon makes about a second or more of work for its engine,
    so that the start-up's jitter (~0.1 s) does not swamp the difference."""
    q = 0.25 if quick else 1.0
    out = [
        Goal("N=4 recording", 4, True, 200_000, False, _paper_forever,
             {"scalar": (5.0, 5 + 100 * q), "fast": (5.0, 5 + 500 * q)}),
    ]  # fmt: skip
    for n, sc_long, fast_long in ((4, 100.0, 2000.0), (20, 20.0, 400.0), (50, 8.0, 200.0)):
        toml = _paper_forever if n == 4 else (lambda h, n=n: big_fleet_toml(n, h))
        out.append(
            Goal(f"N={n} no recording", n, False, 1_000_000, False, toml,
                 {"scalar": (1.0, 1 + sc_long * q), "fast": (1.0, 1 + fast_long * q)})
        )  # fmt: skip
    out.append(
        Goal("N=1000 all hear all, no recording", 1000, False, 20, True,
             lambda h: big_fleet_toml(1000, h),
             {"scalar": (0.01, 0.01 + 0.03 * q), "fast": (0.02, 0.02 + 1.5 * q)})
    )  # fmt: skip
    return out


def command_rate(goal: Goal, engine: str, reps: int, tmp: Path) -> tuple[float, float]:
    """(wall, CPU) rate of ``fleet sim``: the extra work of the long horizon over the short
    one, divided by the extra time; the fastest of ``reps`` runs of each horizon."""
    times: list[tuple[float, float]] = []
    steps: list[int] = []
    for h in goal.horizons[engine]:
        cfg = tmp / f"goal{goal.n}-{h}.toml"
        text = goal.toml(h)
        cfg.write_text(text, encoding="utf-8")
        steps.append(loads_scenario(text).steps + 1)
        args = fleet_cli("sim", str(cfg), "--engine", engine, "--quiet")
        args += ["--out", str(tmp / "goal.mcap")] if goal.record else ["--no-record"]
        slow = engine == "scalar" and goal.n >= 1000  # ~20 s of set-up a run
        runs = [run_timed(args, COMMAND_TIMEOUT_S) for _ in range(1 if slow else reps)]
        times.append((min(r.wall_s for r in runs), min(r.cpu_s for r in runs)))
    work = (steps[1] - steps[0]) * (1 if goal.per_step else goal.n)
    dw = times[1][0] - times[0][0]
    dc = times[1][1] - times[0][1]
    return (work / dw if dw > 0 else math.inf), (work / dc if dc > 0 else math.inf)


def report_goals(reps: int, quick: bool) -> dict[str, float]:
    """The goal table; returns the fast engine's CPU cost of an agent-step (us) by N."""
    print()
    print(
        "goals, through `fleet sim` (subprocess; rate = extra work of a long horizon over a "
        f"short one / extra time; fastest of {reps} runs each):"
    )
    head = f"  {'':<36}{'goal':>11}{'scalar wall':>13}{'cpu':>11}{'fast wall':>13}{'cpu':>11}"
    print(head + "  met (wall / cpu)")
    costs: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="fleet-goals-") as d:
        tmp = Path(d)
        for g in goals(quick):
            rates = {e: command_rate(g, e, reps, tmp) for e in ("scalar", "fast")}
            fw, fc = rates["fast"]
            unit = "steps/s" if g.per_step else "agent-steps/s"
            met = f"{'yes' if fw >= g.target else 'no'} / {'yes' if fc >= g.target else 'no'}"
            print(
                f"  {g.label:<36}{g.target:>11,.0f}{rates['scalar'][0]:>13,.0f}"
                f"{rates['scalar'][1]:>11,.0f}{fw:>13,.0f}{fc:>11,.0f}  {met}  ({unit})"
            )
            if not g.record:
                costs[str(g.n)] = 1e6 / (fc * (g.n if g.per_step else 1))
    return costs


# --- 3. ORCA ------------------------------------------------------------------------------------


def orca_cost(n: int, steps: int, max_neighbors: int) -> tuple[float, float]:
    """us per agent-step of ORCA (pyrvo) on the bench ring: its do_step alone, and with the
    per-step Python that sets each agent's preferred velocity (unit vector to its goal)."""
    import pyrvo  # type: ignore[import-not-found]

    ring = max(4.0, 0.5 * n / math.pi)
    r0 = ring + 3.0
    sim = pyrvo.RVOSimulator(0.01, 2.0 * r0, max_neighbors, 2.0, 2.0, 0.2, 1.0)
    goals_: list[tuple[float, float]] = []
    for i in range(n):
        a = 2.0 * math.pi * i / n
        g = a + math.pi + 0.7
        sim.add_agent((ring * math.cos(a), ring * math.sin(a)))
        goals_.append((0.8 * ring * math.cos(g), 0.8 * ring * math.sin(g)))
    step_time = 0.0
    t0 = time.process_time()
    for _ in range(steps):
        for i, (gx, gy) in enumerate(goals_):
            p = sim.get_agent_position(i)
            dx, dy = gx - p.x, gy - p.y
            d = math.hypot(dx, dy)
            sim.set_agent_pref_velocity(i, (dx / d, dy / d) if d > 1.0 else (dx, dy))
        s0 = time.process_time()
        sim.do_step()
        step_time += time.process_time() - s0
    total = time.process_time() - t0
    return 1e6 * step_time / (n * steps), 1e6 * total / (n * steps)


def report_orca(costs: dict[str, float], quick: bool) -> None:
    print()
    if importlib.util.find_spec("pyrvo") is None:
        print("ORCA: pyrvo is not installed (pip install pyrvo), skipped")
        return
    print("ORCA (pyrvo, RVO2 C++), us per agent-step (CPU), on the same ring, next to fast:")
    print(f"  {'':<10}{'maxNeighbors':>13}{'do_step':>10}{'+ Python':>10}{'fleet fast':>12}"
          f"{'fast / ORCA do_step':>21}")  # fmt: skip
    for n, steps in ((50, 200 if quick else 1000), (1000, 5 if quick else 20)):
        for mn in (10, n - 1):
            step, total = orca_cost(n, steps, mn)
            fast = costs.get(str(n), math.nan)
            print(f"  N={n:<8}{mn:>13}{step:>10.2f}{total:>10.2f}{fast:>12.2f}{fast / step:>21.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("config", nargs="?", default=str(PAPER), metavar="CONFIG")
    ap.add_argument("--reps", type=int, default=7, help="repetitions of each variant (default 7)")
    ap.add_argument(
        "--agents",
        type=int,
        nargs="*",
        default=[20, 50],
        help='sizes of the generated hears="all" fleets (default 20 50)',
    )
    ap.add_argument("--big-reps", type=int, default=3, help="repetitions for those (default 3)")
    ap.add_argument(
        "--goals",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the goal table through the fleet sim command (default on)",
    )
    ap.add_argument("--goal-reps", type=int, default=3, help="runs of each horizon (default 3)")
    ap.add_argument(
        "--orca", action=argparse.BooleanOptionalAction, default=True, help="ORCA (default on)"
    )
    ap.add_argument("--quick", action="store_true", help="shorter horizons for the goals")
    ap.add_argument(
        "--scene",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="what the Foxglove channels add to recording, N = 4 and 50 (default on)",
    )
    ap.add_argument("--scene-reps", type=int, default=5, help="runs of each (default 5)")
    args = ap.parse_args(argv)

    print(machine())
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
    if args.scene:
        report_scene(args.scene_reps)
    costs = report_goals(args.goal_reps, args.quick) if args.goals else {}
    if args.orca:
        report_orca(costs, args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
