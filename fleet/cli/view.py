"""The commands that show a record: ``fleet play`` (served live to Foxglove), ``layout`` (a
Foxglove layout, also for a scenario), ``report``, ``plot``, ``html`` and ``animate``."""

from __future__ import annotations

import argparse
from pathlib import Path

from fleet.cli.args import LIVE_PORT, Subparsers, add_live_arguments, int_in
from fleet.cli.common import live_server, print_report, refuse_missing_plot_extra, stop_on_signals
from fleet.core.errors import BadInputError


def add_parsers(sub: Subparsers) -> None:
    p = sub.add_parser("play", help="serve a record live to Foxglove, at its pace")
    p.add_argument("record", metavar="RUN.mcap")
    add_live_arguments(p, paced=True)
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("layout", help="write a Foxglove layout for a scenario's or record's fleet")
    p.add_argument("source", metavar="CONFIG|RUN.mcap")
    p.add_argument("--out", metavar="LAYOUT.json", help="file to write (default: stdout)")
    p.set_defaults(func=cmd_layout)

    p = sub.add_parser("report", help="summarise a record")
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "plot", help="draw paths, constraints, V_i, commands and links PNGs from a record"
    )
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--out", metavar="DIR", default=".", help="output folder (default .)")
    p.set_defaults(func=cmd_plot)

    p = sub.add_parser("html", help="write one self-contained HTML page that replays a record")
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--out", metavar="PAGE.html", help="page path (default: RUN with .html)")
    p.set_defaults(func=cmd_html)

    p = sub.add_parser("animate", help="write a record as a GIF (or an MP4, with ffmpeg)")
    p.add_argument("record", metavar="RUN.mcap")
    p.add_argument("--out", metavar="RUN.gif|RUN.mp4", help="file (default: RUN with .gif)")
    p.add_argument(
        "--fps", type=int_in(1, 60), default=15, metavar="N", help="frames a second (15)"
    )
    p.add_argument(
        "--frames",
        type=int_in(2, 5000),
        default=150,
        metavar="N",
        help="at most N frames, evenly over the run (150)",
    )
    p.add_argument("--dpi", type=int_in(20, 300), default=60, metavar="N", help="resolution (60)")
    p.set_defaults(func=cmd_animate)


def cmd_play(args: argparse.Namespace) -> int:
    """``fleet play RUN.mcap``: the record's Foxglove channels served live, at the pace of
    their log times (``--speed``), streamed from the file as the recorder wrote them (in
    step order); a record without them (recorded with the scene off) has them rebuilt from
    its steps and events, as the Recorder would have written them but for the links, which
    the record does not keep."""
    from collections.abc import Iterable

    from fleet.record.foxglove import TOPICS, rebuild
    from fleet.record.reader import iter_messages, read_record

    stop_on_signals()
    path = Path(args.record)
    rec = read_record(path, steps=False)
    has_scene = any(topic in TOPICS for topic, _ in iter_messages(path))
    msgs: Iterable[tuple[str, int, bytes]]
    if has_scene:
        msgs = ((t, m.log_time, m.data) for t, m in iter_messages(path) if t in TOPICS)
    else:
        full = read_record(path)
        msgs = rebuild(full.scenario, full.layout, full.steps, full.events)
    if args.live is None:
        args.live = LIVE_PORT
    count = 0
    t_end = 0.0
    with live_server(rec.scenario, args) as live:
        for topic, t_ns, data in msgs:
            live.at(t_ns * 1e-9)
            live.publish(topic, t_ns, data)
            count += 1
            t_end = max(t_end, t_ns * 1e-9)
    print(f"played {count} messages, {t_end:.2f} s of sim time, from {path}")
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    """``fleet layout CONFIG|RUN.mcap``: the Foxglove layout of docs/foxglove-layout.json for
    another fleet (its Plot panel names every agent's V and min c)."""
    from fleet.record.layout import layout_json

    src = Path(args.source)
    if src.suffix == ".mcap":
        from fleet.record.reader import read_record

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
    rep = print_report(Path(args.record), args.json)
    return 0 if rep["ok"] else 1


def cmd_plot(args: argparse.Namespace) -> int:
    try:
        from fleet.plot import plot_record
    except ModuleNotFoundError as err:
        refuse_missing_plot_extra("plot", err)
        raise

    written = plot_record(Path(args.record), Path(args.out))
    for p in written:
        print(p)
    return 0


def cmd_html(args: argparse.Namespace) -> int:
    from fleet.html import write_html

    print(write_html(Path(args.record), Path(args.out) if args.out else None))
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    try:
        from fleet.animate import animate_record
    except ModuleNotFoundError as err:
        refuse_missing_plot_extra("animate", err)
        raise

    out, frames = animate_record(
        Path(args.record),
        Path(args.out) if args.out else None,
        fps=args.fps,
        frames=args.frames,
        dpi=args.dpi,
    )
    print(f"{out} ({frames} frames)")
    return 0
