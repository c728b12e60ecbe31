"""``fleet gen`` and ``fleet sweep``: scenarios made by the program, one random scenario or many
runs over scenarios and parameters, with their table and statistics."""

from __future__ import annotations

import argparse
import os
import re
import sys
from pathlib import Path

from fleet.cli.args import Subparsers, positive_int
from fleet.cli.common import stop_on_signals
from fleet.core.errors import BadInputError, MissingExtraError


def add_parsers(sub: Subparsers) -> None:
    p = sub.add_parser("gen", help="write a random scenario, feasible by construction")
    p.add_argument("--agents", type=int, required=True, metavar="N", help="number of agents")
    p.add_argument("--obstacles", type=int, default=0, metavar="M", help="obstacles (default 0)")
    p.add_argument(
        "--hears",
        default="all",
        metavar="all|half|K|ring",
        help="whom a follower hears (default all; K: K others; half: K = (N-1)//2 of them; "
        "ring: its two neighbours by id)",
    )
    p.add_argument(
        "--pick",
        choices=["random", "nearest"],
        default="random",
        help="how --hears K (or half) picks the others: random (default), or the K nearest starts",
    )
    p.add_argument(
        "--leader",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="agent 1 is the leader and hears nobody (default: on)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--models",
        default="unicycle",
        metavar="M1,M2,...",
        help="each agent's robot, drawn from these: unicycle, diff_drive, bicycle "
        "(default unicycle)",
    )
    p.add_argument("--out", metavar="FILE.toml", required=True, help="scenario path to write")
    p.set_defaults(func=cmd_gen)

    p = sub.add_parser("sweep", help="many runs over scenarios and parameters, with statistics")
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--out", metavar="RESULTS", required=True, help="the table: .csv or .parquet")
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=os.cpu_count() or 1,
        metavar="N",
        help="local worker processes (default: the machine's cores)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on this Dask distributed cluster instead (the extra 'cluster')",
    )
    p.add_argument(
        "--networked", action="store_true", help="run each through fleet up (processes, Zenoh)"
    )
    p.add_argument("--keep-records", metavar="DIR", help="keep each run's MCAP record in DIR")
    p.add_argument("--plot", metavar="DIR", help="draw the rates against each axis into DIR")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)


def cmd_gen(args: argparse.Namespace) -> int:
    from fleet.gen import generate, parse_spec, render

    hears: int | str = args.hears
    if re.fullmatch(r"[+-]?[0-9]+", args.hears):
        hears = int(args.hears)
    spec = parse_spec(
        {
            "agents": args.agents,
            "obstacles": args.obstacles,
            "hears": hears,
            "pick": args.pick,
            "leader": args.leader,
            "seed": args.seed,
            "models": args.models,
        }
    )
    doc = generate(spec)
    text = render(spec, doc)
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    except OSError as err:
        raise BadInputError(f"--out: cannot write {str(out)!r}: {err}") from None
    print(
        f"{out}: scenario {doc['run']['name']!r}, {spec.agents} agents, {spec.obstacles} "
        f"obstacles, R0 = {doc['region']['R0']:g}, horizon = {doc['run']['horizon']:g} s"
    )
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from fleet.progress import SweepProgress
    from fleet.sweep import load_sweep, render_stats, run_sweep

    stop_on_signals()  # the table is closed in order
    sweep = load_sweep(args.sweep)
    out = Path(args.out)
    if args.plot:
        _check_plot_extra()
    keep = Path(args.keep_records) if args.keep_records else None
    with SweepProgress(args.quiet) as bar:
        res = run_sweep(
            sweep,
            out,
            jobs=args.jobs,
            scheduler=args.scheduler,
            networked=args.networked,
            keep=keep,
            progress=bar,
        )
    print(
        f"{out}: {res.total} runs ({res.skipped} already in the table, {res.ran} run now, "
        f"{res.failed} failed)"
    )
    print(render_stats(res.stats))
    if args.plot:
        from fleet.plot import RatePoint, plot_sweep

        axes: dict[str, list[RatePoint]] = {}
        for st in res.stats:
            axes.setdefault(st.axis, []).append(
                RatePoint(
                    st.value, st.runs, st.safe_rate, st.safe_ci, st.reached_rate, st.reached_ci
                )
            )
        for p in plot_sweep(axes, args.plot):
            print(p)
    if res.interrupted:
        print(
            f"fleet sweep: interrupted; the table {out} holds every run that ended", file=sys.stderr
        )
        return 130
    return 1 if any(r.get("error") for r in res.rows) else 0


def _check_plot_extra() -> None:
    """``--plot`` without matplotlib: refused before any run (exit 3)."""
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        raise MissingExtraError(
            "--plot needs matplotlib, the optional extra 'plot': pip install -e '.[plot]'"
        )
