"""The ``fleet`` command line. Exit codes: see :data:`fleet.core.errors.EXIT_CODES`."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import signal
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from fleet.core.errors import EXIT_CODES, BadInputError, FleetError, MissingExtraError
from fleet.core.role import non_negative_int


def _tcp_port(text: str) -> int:
    v = non_negative_int(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"expected a TCP port 0-65535, got {v}")
    return v


#: ``--live`` with no port: Foxglove's default, the app's default connection URL
LIVE_PORT = 8765


def _speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 < v <= 1e6:
        raise argparse.ArgumentTypeError(f"expected a factor > 0 and <= 1e6, got {text}")
    return v


def _add_live_arguments(p: argparse.ArgumentParser, paced: bool) -> None:
    """``--live [PORT]`` and ``--live-host``; with ``paced``, ``--speed`` and ``--no-wait``."""
    p.add_argument(
        "--live",
        nargs="?",
        const=LIVE_PORT,
        type=_tcp_port,
        metavar="PORT",
        help="serve the scene, log and plot channels on a Foxglove WebSocket server "
        f"(default port {LIVE_PORT}; 0: a free one); prints the URL to open",
    )
    p.add_argument(
        "--live-host",
        default="127.0.0.1",
        metavar="HOST",
        help="address the live server listens on (default 127.0.0.1; 0.0.0.0 opens it to "
        "the network)",
    )
    if paced:
        p.add_argument(
            "--speed",
            type=_speed,
            default=1.0,
            metavar="F",
            help="live: F times real time (default 1)",
        )
        p.add_argument(
            "--no-wait",
            action="store_true",
            help="live: start at once (by default, when the first viewer subscribes)",
        )


#: the role commands, each a process of a networked run
ROLE_HELP = {
    "world": "run the world process alone (multi-host use)",
    "agent": "run one agent process alone (multi-host use)",
    "supervisor": "run the recording supervisor alone (multi-host use)",
}


def _role_module(name: str) -> Any:
    import importlib

    return importlib.import_module(
        {"supervisor": "fleet.supervisor.node"}.get(name, f"{name}.node")
    )


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; ``only`` (a role command) skips the other roles' modules."""
    epilog = "exit codes:\n" + "\n".join(f"  {k:>3}  {v}" for k, v in EXIT_CODES.items())
    parser = argparse.ArgumentParser(
        prog="fleet",
        description="Emulate a networked robot fleet running the LBF controller.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("check", help="validate a scenario and print what it holds")
    p.add_argument("config", metavar="CONFIG")

    p = sub.add_parser("sim", help="run a scenario in one process and record it")
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--out", metavar="RUN.mcap", help="record path (default runs/<name>.mcap)")
    p.add_argument("--quiet", action="store_true", help="no live status")
    p.add_argument(
        "--engine",
        choices=["auto", "scalar", "fast"],
        default="auto",
        help="scalar: one controller object per agent (the reference); fast: across agents "
        "(numba if installed, else numpy), the same floats; auto (default): fast from 8 "
        "agents or 50,000 agent-steps on with numba, from 24 agents without",
    )
    p.add_argument(
        "--no-record", action="store_true", help="write no record; print the outcome only"
    )
    _add_live_arguments(p, paced=True)

    p = sub.add_parser("play", help="serve a record live to Foxglove, at its pace")
    p.add_argument("record", metavar="RUN.mcap")
    _add_live_arguments(p, paced=True)

    p = sub.add_parser("layout", help="write a Foxglove layout for a scenario's or record's fleet")
    p.add_argument("source", metavar="CONFIG|RUN.mcap")
    p.add_argument("--out", metavar="LAYOUT.json", help="file to write (default: stdout)")

    p = sub.add_parser("report", help="summarise a record")
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser(
        "plot", help="draw paths, constraints, V_i, commands and links PNGs from a record"
    )
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--out", metavar="DIR", default=".", help="output folder (default .)")

    p = sub.add_parser("html", help="write one self-contained HTML page that replays a record")
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--out", metavar="PAGE.html", help="page path (default: RUN with .html)")

    p = sub.add_parser("animate", help="write a record as a GIF (or an MP4, with ffmpeg)")
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--out", metavar="RUN.gif|RUN.mp4", help="file (default: RUN with .gif)")
    p.add_argument(
        "--fps", type=_int_in(1, 60), default=15, metavar="N", help="frames a second (15)"
    )
    p.add_argument(
        "--frames",
        type=_int_in(2, 5000),
        default=150,
        metavar="N",
        help="at most N frames, evenly over the run (150)",
    )
    p.add_argument("--dpi", type=_int_in(20, 300), default=60, metavar="N", help="resolution (60)")

    p = sub.add_parser("gen", help="write a random scenario, feasible by construction")
    p.add_argument("--agents", type=int, required=True, metavar="N", help="number of agents")
    p.add_argument("--obstacles", type=int, default=0, metavar="M", help="obstacles (default 0)")
    p.add_argument(
        "--hears",
        default="all",
        metavar="all|half|K|ring",
        help="whom a follower hears (default all; half: a random (N-1)//2 of the others)",
    )
    p.add_argument(
        "--leader",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="agent 1 is the leader and hears nobody (default: on)",
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--out", metavar="FILE.toml", required=True, help="scenario path to write")

    p = sub.add_parser("sweep", help="many runs over scenarios and parameters, with statistics")
    p.add_argument("sweep", metavar="SWEEP.toml")
    p.add_argument("--out", metavar="RESULTS", required=True, help="the table: .csv or .parquet")
    p.add_argument(
        "--jobs",
        type=_positive_int,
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

    p = sub.add_parser("up", help="launch world, supervisor and agents as processes over Zenoh")
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--out", metavar="RUN.mcap", help="record path (default runs/<name>.mcap)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="override [network].clock")
    p.add_argument("--run-id", help="key prefix fleet/<run-id>/ (default: <name>-<random>)")
    p.add_argument(
        "--port",
        type=_tcp_port,
        default=0,
        help="TCP port the world listens on (default: free)",
    )
    p.add_argument("--logs", metavar="DIR", help="keep each process's output in DIR")
    p.add_argument("--quiet", action="store_true", help="no live status")
    _add_live_arguments(p, paced=False)
    p.add_argument(
        "--secure",
        nargs="?",
        const="",
        metavar="DIR",
        help="TLS, authentication and the access control (the world enforces it), with the "
        "credentials in DIR (fleet keys), or fresh ones for this run with no DIR",
    )

    p = sub.add_parser(
        "keys", help="make a CA and one credential per role (world, supervisor, agents ...)"
    )
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--out", metavar="DIR", required=True, help="a new (or empty) directory")
    p.add_argument(
        "--days", type=_positive_int, default=365, metavar="N", help="validity (default 365)"
    )
    p.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="an address or name the hub (world or router) is reached at, beside localhost "
        "(repeatable); clients verify it",
    )
    p.add_argument(
        "--run-id",
        help="the run the router's access control is for (default: the scenario name; '*': any)",
    )

    p = sub.add_parser("acl", help="print the Zenoh access control generated from a scenario")
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--run-id", help="the run (default: the scenario name; '*': any run)")

    p = sub.add_parser(
        "router",
        help="a Zenoh router for roles on several hosts (when there is no zenohd at hand)",
    )
    from fleet.core.transport import add_zenoh_arguments

    add_zenoh_arguments(p)

    # each role's flags live with the role; a role process imports its own module only, so
    # that an agent does not carry the world's or the supervisor's code (and memory)
    for name, text in ROLE_HELP.items():
        rp = sub.add_parser(name, help=text)
        if only in (None, name):
            _role_module(name).add_arguments(rp)
    return parser


def _interrupt(signum: int, frame: FrameType | None) -> None:
    """SIGTERM behaves like Ctrl-C: ``with`` blocks finish the record, exit code 130."""
    raise KeyboardInterrupt


def _stop_on_signals() -> None:
    """SIGINT and SIGTERM both stop the command as Ctrl-C does, set here rather than inherited:
    a process started in the background by a non-interactive shell inherits SIGINT ignored,
    and Python then installs no Ctrl-C handler of its own."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)


def _warn(msgs: Sequence[str]) -> None:
    for m in msgs:
        print(f"fleet: warning: {m}", file=sys.stderr)


def cmd_check(args: argparse.Namespace) -> int:
    from fleet.core.config import load_scenario, scenario_warnings

    sc = load_scenario(args.config)
    from agent.params import check_laws

    check_laws(sc)  # every law loads and builds, or this is bad input
    print(f"{args.config}: valid and feasible scenario {sc.run.name!r}")
    print(
        f"  {len(sc.agents)} agents, {len(sc.obstacles)} obstacles, disc O centre "
        f"{sc.region.center} R0 = {sc.region.R0:g} (wireless range {2 * sc.region.R0:g})"
    )
    print(
        f"  dt = {sc.run.dt:g} s, horizon = {sc.run.horizon:g} s ({sc.steps} steps), "
        f"goal tolerance {sc.run.goal_tolerance:g}, seed {sc.run.seed}"
    )
    print(
        f"  controller: delta = {sc.controller.delta:g}, barrier {sc.controller.barrier}, "
        f"phi_dot {sc.controller.phi_dot}"
    )
    for a in sc.agents:
        hears = sc.hears(a.id)
        print(
            f"  agent {a.id} ({a.role}): start {a.start} -> goal {a.goal}, r = {a.radius:g}, "
            f"k = {a.k:g}, lambda = {a.lam:g}, proximity {'on' if a.proximity else 'off'}, "
            f"hears {list(hears) if hears else 'nobody'}"
        )
    from agent.params import law_name

    laws = sorted({law_name(sc, i)[0] for i in sc.ids})
    print(f"  control law: {', '.join(laws)}")
    lk = sc.links
    if lk.active:
        print(
            f"  radio: latency {lk.latency:g} s, jitter {lk.jitter:g} s (exponential mean), "
            f"loss {lk.loss:g}, bursts {lk.burst_loss:g} (mean length {lk.burst_length:g}), "
            f"edge loss {lk.edge_loss:g} from {lk.edge_start:g} of 2 R0"
            + (f", {len(lk.overrides)} link override(s)" if lk.overrides else "")
        )
    else:
        print("  radio: perfect within range (no [links] model)")
    from fleet.core.faults import FaultSchedule

    for f in FaultSchedule.for_scenario(sc).faults:
        until = "" if f.kind == "kill" else f" to step {f.end}"
        print(f"  faults[{f.index}]: {f.describe()} at step {f.start}{until}")
    warns = scenario_warnings(sc)
    _warn(warns)
    print(f"  {len(warns)} warning(s)")
    return 0


class _Progress:
    """``fleet sim``'s live status (:class:`fleet.status.RunStatus`): the engine calls it every
    few steps and hands it its monitor, whose event counts it shows."""

    def __init__(self, quiet: bool, sc: Any) -> None:
        from fleet.status import RunStatus

        self.dt = sc.run.dt
        self.status = RunStatus(
            "fleet sim",
            steps=sc.steps,
            agents=len(sc.agents),
            links=len(sc.hearing_pairs()),
            quiet=quiet,
        )
        self.monitor: Any = None

    def watch(self, monitor: Any) -> None:
        self.monitor = monitor

    def __call__(self, k: int, last: int) -> None:
        counts = self.monitor.counts if self.monitor is not None else {}
        self.status.update(k, k * self.dt, counts)

    def done(self, res: Any) -> None:
        """The run ended: its last step and counts, from its result."""
        k = res.steps - 1
        self.status.finish(k, k * self.dt, res.monitor.counts)


def _print_report(path: Path, as_json: bool = False) -> dict[str, Any]:
    from fleet.core.record import read_record
    from fleet.report import render, summarize

    rec = read_record(path)
    rep = summarize(rec)
    if as_json:
        print(json.dumps(rep))
    else:
        print(render(rep, rec.events))
    return rep


def cmd_sim(args: argparse.Namespace) -> int:
    from fleet.core.config import load_scenario, scenario_warnings
    from fleet.core.record import default_record_path, make_parent
    from fleet.core.wire import Summary
    from fleet.report import render, summarize
    from fleet.sim import KeepingRecorder, choose_engine, simulate

    _stop_on_signals()
    sc = load_scenario(args.config)
    _warn(scenario_warnings(sc))
    engine = choose_engine(sc, args.engine)  # --engine fast on what it cannot run: exit 2
    from agent.params import check_laws

    check_laws(sc)  # a law that cannot be loaded: exit 2, before a record is opened
    progress = _Progress(args.quiet, sc)
    if args.live is None and (args.speed != 1.0 or args.no_wait):
        raise BadInputError("--speed and --no-wait pace a live run: add --live [PORT]")
    if args.live is not None and args.no_record:
        raise BadInputError("--live serves what the record holds: drop --no-record")
    if args.no_record:
        with progress.status:  # the live display taken down, however the run ends
            res = simulate(sc, None, progress, engine)
        progress.done(res)
        tol = sc.run.goal_tolerance
        reached = sum(e <= tol for e in res.final_errors)
        print(
            f"{sc.run.name}: {res.steps} steps ({res.reason}), {reached}/{len(sc.agents)} "
            f"agents at their goals, {res.monitor.counts['violation']} violation(s), "
            f"engine {engine}; no record"
        )
        return 0 if res.ok else 1
    out = Path(args.out) if args.out else default_record_path(sc.run.name)
    make_parent(out)
    toml_text = Path(args.config).read_text(encoding="utf-8")
    with contextlib.ExitStack() as stack:
        stack.enter_context(progress.status)  # the live display taken down, however it ends
        live = None
        if args.live is not None:
            live = stack.enter_context(_live_server(sc, args))
        rec = KeepingRecorder(out, sc, mode="sim", toml_text=toml_text, live=live)
        with rec:
            res = simulate(sc, rec, progress, engine)
            summary = Summary(
                steps=rec.steps,
                reason=res.reason,
                link_stats=res.link_stats,
                agents_lost=res.monitor.lost or None,
            )
            rec.finish(summary)
    progress.done(res)
    print(f"record: {out}")
    data = rec.record_data()  # what was written, kept: the report without reading it back
    if data is None:
        rep = _print_report(out)
    else:
        rep = summarize(data)
        print(render(rep, data.events))
    return 0 if rep["ok"] else 1


def _live_server(sc: Any, args: argparse.Namespace) -> Any:
    """The live server of ``--live`` for a scenario's channels, its URL printed; with
    ``--speed``, paced; unless ``--no-wait``, once a viewer has subscribed."""
    from fleet.core.scene import LiveServer, channels_for

    live = LiveServer(channels_for(sc), args.live_host, args.live, speed=args.speed)
    print(
        f"live: {live.url}  (Foxglove: Open connection, Foxglove WebSocket, this URL; "
        "layout: docs/foxglove-layout.json)",
        flush=True,
    )
    if not args.no_wait:
        print("live: waiting for a viewer to subscribe (--no-wait starts at once)", flush=True)
        try:
            live.wait_for_viewer()
        except BaseException:
            live.close()
            raise
    return live


def cmd_play(args: argparse.Namespace) -> int:
    """``fleet play RUN.mcap``: the record's Foxglove channels served live, at the pace of
    their log times (``--speed``); a record without them (older than version 4) has them
    rebuilt from its steps and events, as the Recorder would have written them."""
    from fleet.core.record import iter_messages, read_record
    from fleet.core.scene import TOPICS, rebuild

    _stop_on_signals()
    path = Path(args.record)
    rec = read_record(path)
    msgs = [(topic, m.log_time, m.data) for topic, m in iter_messages(path) if topic in TOPICS]
    if not msgs:
        msgs = rebuild(rec.scenario, rec.layout, rec.steps, rec.events)
    msgs.sort(key=lambda m: m[1])  # stable: the file's order within a log time
    if args.live is None:
        args.live = LIVE_PORT
    with _live_server(rec.scenario, args) as live:
        for topic, t_ns, data in msgs:
            live.at(t_ns * 1e-9)
            live.publish(topic, t_ns, data)
    t_end = msgs[-1][1] * 1e-9 if msgs else 0.0
    print(f"played {len(msgs)} messages, {t_end:.2f} s of sim time, from {path}")
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    """``fleet layout CONFIG|RUN.mcap``: the Foxglove layout of docs/foxglove-layout.json for
    another fleet (its Plot panel names every agent's V and min c)."""
    from fleet.core.scene import layout_json

    src = Path(args.source)
    if src.suffix == ".mcap":
        from fleet.core.record import read_record

        sc = read_record(src).scenario
    else:
        from fleet.core.config import load_scenario

        sc = load_scenario(src)
    text = layout_json(sc)
    if not args.out:
        print(text, end="")
        return 0
    out = Path(args.out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
    except OSError as err:
        raise BadInputError(f"--out: cannot write {str(out)!r}: {err.strerror}") from None
    print(out)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    rep = _print_report(Path(args.record), args.json)
    return 0 if rep["ok"] else 1


def cmd_plot(args: argparse.Namespace) -> int:
    try:
        from fleet.plot import plot_record
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] != "matplotlib":
            raise
        raise MissingExtraError(
            "fleet plot needs matplotlib, the optional extra 'plot': "
            "pip install -e '.[plot]' (or pip install 'fleet[plot]')"
        ) from None

    written = plot_record(Path(args.record), Path(args.out))
    for p in written:
        print(p)
    return 0


def _int_in(lo: int, hi: int) -> Any:
    """An argparse type: a whole number from ``lo`` to ``hi``."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if not lo <= n <= hi:
            raise argparse.ArgumentTypeError(f"expected {lo} to {hi}, got {n}")
        return n

    return parse


def cmd_animate(args: argparse.Namespace) -> int:
    try:
        from fleet.animate import animate_record
    except ModuleNotFoundError as err:
        if (err.name or "").split(".")[0] != "matplotlib":
            raise
        raise MissingExtraError(
            "fleet animate needs matplotlib, the optional extra 'plot': "
            "pip install -e '.[plot]' (or pip install 'fleet[plot]')"
        ) from None

    out, frames = animate_record(
        Path(args.record),
        Path(args.out) if args.out else None,
        fps=args.fps,
        frames=args.frames,
        dpi=args.dpi,
    )
    print(f"{out} ({frames} frames)")
    return 0


def cmd_html(args: argparse.Namespace) -> int:
    from fleet.html import write_html

    print(write_html(Path(args.record), Path(args.out) if args.out else None))
    return 0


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
            "leader": args.leader,
            "seed": args.seed,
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


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected 1 or more, got {n}")
    return n


def cmd_sweep(args: argparse.Namespace) -> int:
    from fleet.sweep import load_sweep, render_stats, run_sweep

    _stop_on_signals()  # the table is closed in order
    sweep = load_sweep(args.sweep)
    out = Path(args.out)
    if args.plot:
        _check_plot_extra()
    keep = Path(args.keep_records) if args.keep_records else None
    with _SweepProgress(args.quiet) as bar:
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
    import importlib.util

    if importlib.util.find_spec("matplotlib") is None:
        raise MissingExtraError(
            "--plot needs matplotlib, the optional extra 'plot': pip install -e '.[plot]'"
        )


class _SweepProgress:
    """A rich progress bar on a terminal (done out of total, rate, ETA, failures); nothing
    otherwise."""

    def __init__(self, quiet: bool) -> None:
        self.on = not quiet and sys.stderr.isatty()
        self._bar: Any = None
        self._task: Any = None

    def __enter__(self) -> _SweepProgress:
        if self.on:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("sweep"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                TextColumn("{task.fields[failed]} failed"),
                console=Console(stderr=True),
            )
            self._bar.start()
            self._task = self._bar.add_task("sweep", total=None, rate="", failed=0)
            self._t0 = time.monotonic()
            self._first: int | None = None
        return self

    def __call__(self, done: int, total: int, failed: int) -> None:
        if self._bar is None:
            return
        if self._first is None:
            self._first = done
        took = time.monotonic() - self._t0
        ran = done - self._first
        rate = f"{ran / took:.1f} runs/s" if took > 0 and ran else ""
        self._bar.update(self._task, completed=done, total=total, rate=rate, failed=failed)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()


def cmd_keys(args: argparse.Namespace) -> int:
    """``fleet keys CONFIG --out DIR``: a CA and every role's credentials (see
    :mod:`fleet.core.security`); directories 0700, files 0600."""
    from fleet.core.config import load_scenario
    from fleet.core.security import make_keys

    sc = load_scenario(args.config)
    out = Path(args.out)
    roles = make_keys(sc, out, days=args.days, hosts=args.host, run_id=args.run_id)
    print(
        f"{out}: a CA and the credentials of {len(roles)} roles for {sc.run.name!r}, valid "
        f"{args.days} days: {', '.join(roles)}"
    )
    print(
        f"  copy {out}/<role> to the role's host and give it --secure {out}/<role> (or the "
        f"whole {out}); the CA's private key was not kept"
    )
    return 0


def cmd_acl(args: argparse.Namespace) -> int:
    """``fleet acl CONFIG``: the access control a secure hub enforces for the scenario."""
    from fleet.core.config import load_scenario
    from fleet.core.security import acl_text

    sc = load_scenario(args.config)
    print(acl_text(sc, args.run_id or sc.run.name, args.config), end="")
    return 0


def cmd_up(args: argparse.Namespace) -> int:
    from fleet.launcher import launch

    return launch(args)


def cmd_router(args: argparse.Namespace) -> int:
    """``fleet router --listen ENDPOINT``: a plain Zenoh router until SIGINT or SIGTERM (exit 0).
    Every role connects to it as a client; it routes any run's keys and knows nothing of them."""
    import dataclasses
    import threading

    from fleet.core.transport import ZenohOptions, open_session

    if args.mode not in ("peer", "router"):
        raise BadInputError(f"--mode: fleet router runs as a router, not a {args.mode}")
    from fleet.core.security import ROUTER, load_acl_file

    opts = dataclasses.replace(ZenohOptions.from_args(args, role=ROUTER), mode="router")
    if opts.secure is not None and opts.secure.acl is not None:
        # the access control fleet keys wrote for the scenario (fleet acl prints another run's)
        opts = dataclasses.replace(opts, access_control=load_acl_file(opts.secure.acl))
    if not opts.listen and not opts.config_file:
        raise BadInputError(
            "--listen: a router needs an endpoint to listen on, e.g. tcp/0.0.0.0:7447"
        )
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    session = open_session(opts)
    try:
        where = ", ".join(opts.listen) or f"the endpoints of {opts.config_file}"
        print(f"fleet router: routing on {where}; Ctrl-C or SIGTERM stops it", flush=True)
        while not stop.wait(1.0):
            pass
    finally:
        session.close()
    print("fleet router: stopped", flush=True)
    return 0


def cmd_role(args: argparse.Namespace) -> int:
    rc: int = _role_module(args.command).main(args)
    return rc


COMMANDS = {
    "check": cmd_check,
    "sim": cmd_sim,
    "report": cmd_report,
    "plot": cmd_plot,
    "html": cmd_html,
    "animate": cmd_animate,
    "play": cmd_play,
    "layout": cmd_layout,
    "gen": cmd_gen,
    "up": cmd_up,
    "sweep": cmd_sweep,
    "router": cmd_router,
    "keys": cmd_keys,
    "acl": cmd_acl,
    "world": cmd_role,
    "agent": cmd_role,
    "supervisor": cmd_role,
}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=argv[0] if argv and argv[0] in ROLE_HELP else None)
    args = parser.parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except FleetError as err:
        kind = "error" if isinstance(err, BadInputError) else "failure"
        print(f"fleet {args.command}: {kind}: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print(f"fleet {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
