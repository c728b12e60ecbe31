"""``fleet sim`` with the medium and the air, on the scalar and the fast engine, as a user sees it.

    python -m bench.radio_engines [--reps 3] [--agents 20 50] [--short 2] [--long 8]

For each case, a fleet made by ``fleet gen`` (``hears = "all"``, 3 obstacles, the leader
hearing nobody) with one radio, recorded (``--out`` a temporary MCAP file):

* ``medium``: configs/medium.toml's ``[links]`` (duplicates, line of sight blocked by the
  obstacles, log-distance path loss with shadowing);
* ``air``: configs/warehouse.toml's ``[links]`` (250 kbit/s radios, ALOHA, bit errors, line
  of sight, path loss with shadowing).

Each runs ``fleet sim --engine scalar`` and ``--engine fast`` as a subprocess from the
repository's root, at a short and a long horizon (``stop_when_done = false``), ``--reps``
times each, interleaved. The rate is the extra steps of the long horizon over the extra wall
time (the medians), so that start-up (imports, loading the compiled kernels, building the
scenario) cancels and the record's writing counts; beside it, the fast engine's rate over
the scalar one's. The fast engine's kernels are compiled first, once per case, outside the
timing (a run of 0.01 s). Both engines make the same run (tests/fleet/test_fastsim.py); the
table also says whether the two summaries agree. It only prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any

from bench.common import ROOT, fleet_cli, machine, rounds, run_timed
from fleet.core.config import dumps_toml
from fleet.gen import generate, parse_spec

CASES = {"medium": ROOT / "configs" / "medium.toml", "air": ROOT / "configs" / "warehouse.toml"}
ENGINES = ("scalar", "fast")
TIMEOUT_S = 1800.0


def scenario(n: int, case: str, horizon: float) -> dict[str, Any]:
    """A generated fleet of ``n`` with the case's radio, run to ``horizon``."""
    doc = generate(parse_spec({"agents": n, "hears": "all", "obstacles": 3}))
    links = tomllib.loads(CASES[case].read_text(encoding="utf-8"))["links"]
    doc["links"] = links
    doc["run"]["horizon"] = horizon
    doc["run"]["stop_when_done"] = False
    return doc


def summary(stdout: str) -> str:
    """The outcome line of ``fleet sim`` without its engine."""
    lines = [ln for ln in stdout.splitlines() if " steps (" in ln]
    return lines[-1].split(", engine ")[0] if lines else ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.radio_engines",
        description="fleet sim with the medium and the air: scalar and fast engine, wall time "
        "of the command, long minus short horizon",
    )
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--agents", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--cases", nargs="+", choices=sorted(CASES), default=list(CASES))
    ap.add_argument("--short", type=float, default=2.0, help="the short horizon (s of sim)")
    ap.add_argument("--long", type=float, default=8.0, help="the long horizon (s of sim)")
    args = ap.parse_args(argv)
    if args.long <= args.short:
        print("bench.radio_engines: --long must be above --short", file=sys.stderr)
        return 2
    print(machine())
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        for case in args.cases:
            for n in args.agents:
                paths = {}
                for h in (0.01, args.short, args.long):
                    p = base / f"{case}{n}-{h:g}.toml"
                    p.write_text(dumps_toml(scenario(n, case, h)), encoding="utf-8")
                    paths[h] = p
                dt = float(scenario(n, case, 1.0)["run"]["dt"])
                warm = run_timed(
                    fleet_cli(
                        "sim", str(paths[0.01]), "--engine", "fast", "--no-record", "--quiet"
                    ),
                    TIMEOUT_S,
                )
                walls: dict[tuple[str, float], list[float]] = {}
                outs: dict[str, str] = {}
                runs = [(e, h) for e in ENGINES for h in (args.short, args.long)]
                for _rep, order in rounds(runs, args.reps, "rotate"):
                    for engine, h in order:
                        out = base / "run.mcap"
                        cmd = ["sim", str(paths[h]), "--engine", engine, "--out", str(out)]
                        ran = run_timed(fleet_cli(*cmd, "--quiet"), TIMEOUT_S, capture=True)
                        walls.setdefault((engine, h), []).append(ran.wall_s)
                        if h == args.long:
                            outs[engine] = summary(ran.stdout)
                steps = (args.long - args.short) / dt
                rate = {
                    e: steps
                    / (
                        statistics.median(walls[(e, args.long)])
                        - statistics.median(walls[(e, args.short)])
                    )
                    for e in ENGINES
                }
                same = "same outcome" if outs["scalar"] == outs["fast"] else "OUTCOMES DIFFER"
                print(
                    f"{case:6s} N={n:3d}: scalar {rate['scalar']:8.1f} steps/s, fast "
                    f"{rate['fast']:8.1f} steps/s (x{rate['fast'] / rate['scalar']:.1f}); "
                    f"{same}; the fast engine's first run {warm.wall_s:.1f} s "
                    f"(exit {warm.returncode})"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
