"""What several commands' bodies share: signals that stop a command as Ctrl-C does, warnings,
the live server of ``--live``, a record's report, the plotting extra's absence. Each imports the
modules it needs when it is called, so that importing the CLI stays cheap."""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType
from typing import Any

from fleet.core.errors import MissingExtraError


def _interrupt(signum: int, frame: FrameType | None) -> None:
    """SIGTERM behaves like Ctrl-C: ``with`` blocks finish the record, exit code 130."""
    raise KeyboardInterrupt


def stop_on_signals() -> None:
    """SIGINT and SIGTERM both stop the command as Ctrl-C does, set here rather than inherited:
    a process started in the background by a non-interactive shell inherits SIGINT ignored,
    and Python then installs no Ctrl-C handler of its own."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupt)


def warn(msgs: Sequence[str]) -> None:
    """Each message on stderr, as ``fleet: warning: ...``."""
    for m in msgs:
        print(f"fleet: warning: {m}", file=sys.stderr)


def print_report(path: Path, as_json: bool = False) -> dict[str, Any]:
    """The report of the record at ``path`` printed (as text, or one JSON object), and returned."""
    from fleet.record.reader import read_record
    from fleet.report import render, summarize

    rec = read_record(path, steps=False)  # the summary and events will do, unless unfinished
    if rec.summary is None or (rec.summary.t_end is None and rec.summary.steps):
        rec = read_record(path)
    rep = summarize(rec)
    if as_json:
        print(json.dumps(rep))
    else:
        print(render(rep, rec.events))
    return rep


def live_server(sc: Any, args: argparse.Namespace) -> Any:
    """The live server of ``--live`` for a scenario's channels, its URL printed; with
    ``--speed``, paced; unless ``--no-wait``, once a viewer has subscribed."""
    from fleet.record.foxglove import channels_for
    from fleet.record.live import LiveServer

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


def refuse_missing_plot_extra(command: str, err: ModuleNotFoundError) -> None:
    """In the handler of a failed import for ``fleet <command>``: when the module missing is
    matplotlib, the extra 'plot' is named (exit 3); any other missing module is left to the
    caller to re-raise."""
    if (err.name or "").split(".")[0] == "matplotlib":
        raise MissingExtraError(
            f"fleet {command} needs matplotlib, the optional extra 'plot': "
            "pip install -e '.[plot]' (or pip install 'fleet[plot]')"
        ) from None
