"""The live status of a run, for ``fleet sim`` and ``fleet up``: sim time, steps per second, the
real-time factor, the agents at their goals, the links up, the violations and events so far.

On a terminal it is a live display (rich) on stderr, redrawn at most :data:`REDRAW_S` apart and
gone when the run ends; when stderr is not a terminal it is plain lines on stderr, one when the
run starts, one every :data:`PLAIN_EVERY_S` seconds of wall time, and one at the end; with
``quiet`` nothing. It only reads what the run reports (the step, the sim time, the counts of
events), so it cannot change what is recorded.

The counts come from the monitor's events: an agent is at its goal once its ``goal_reached``
came, and a link is up unless its last event was a ``link_drop`` (every link starts up; each
drop and each restoration is one event), so the same numbers come from ``fleet sim``'s monitor
and from the supervisor's progress messages in ``fleet up``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from types import TracebackType
from typing import IO, Any

#: seconds of wall time between two plain status lines
PLAIN_EVERY_S = 5.0
#: the least seconds between two redraws of the live display forced by an update (it also
#: redraws by itself, 4 times a second)
REDRAW_S = 0.1
#: the event kinds counted in their own fields, not in "events"
_OWN = ("violation", "goal_reached")


def _rate(value: float | None, unit: str, digits: int = 0) -> str:
    if value is None:
        return f"- {unit}"
    return f"{value:,.{digits}f} {unit}"


class RunStatus:
    """One run's status. ``update`` as the run goes, ``say`` for a line of its own (an event),
    ``finish`` at the end (the last plain line, and the live display taken down).

    ``stream`` is where the status goes (stderr), ``out`` where ``say`` prints (stdout);
    ``clock`` is the wall clock (for tests)."""

    def __init__(
        self,
        command: str,
        *,
        steps: int,
        agents: int,
        links: int,
        quiet: bool = False,
        stream: IO[str] | None = None,
        out: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
        plain_every: float = PLAIN_EVERY_S,
    ) -> None:
        self.command = command
        self.steps = steps
        self.agents = agents
        self.links = links
        self.stream = stream if stream is not None else sys.stderr
        self.out = out if out is not None else sys.stdout
        self.clock = clock
        self.plain_every = plain_every
        tty = _isatty(self.stream)
        self.mode = "off" if quiet else "live" if tty else "plain"
        self._out_tty = _isatty(self.out)
        self._live: Any = None
        self._first: tuple[float, int, float] | None = None  # (wall, k, t) of the first update
        self._last_line = -1e300
        self._last_draw = -1e300
        self._end_wall: float | None = None  # the wall time the run ended at, once known
        self.k = -1
        self.t = 0.0
        self.events: dict[str, int] = {}
        self.lines: list[str] = []  # the plain lines written, for whoever wants them

    # ---- what it shows ----
    def rates(self) -> tuple[float | None, float | None]:
        """Steps per second and the real-time factor (sim time / wall time) since the first
        update, or None before there is a measure."""
        if self._first is None:
            return None, None
        end = self._end_wall if self._end_wall is not None else self.clock()
        wall = end - self._first[0]
        if wall <= 0.0 or self.k <= self._first[1]:
            return None, None
        return (self.k - self._first[1]) / wall, (self.t - self._first[2]) / wall

    def fields(self) -> dict[str, str]:
        """Each shown quantity, as text."""
        ev = self.events
        steps_s, rtf = self.rates()
        up = self.links - ev.get("link_drop", 0) + ev.get("link_restored", 0)
        others = ", ".join(f"{k} {v}" for k, v in sorted(ev.items()) if v and k not in _OWN)
        return {
            "t": f"t = {self.t:.2f} s",
            "step": f"step {max(self.k, 0)}/{self.steps}",
            "speed": _rate(steps_s, "steps/s"),
            "rtf": "- x real time" if rtf is None else f"{rtf:,.3g}x real time",
            "goals": f"{min(ev.get('goal_reached', 0), self.agents)}/{self.agents} at goal",
            "links": f"links {max(0, min(up, self.links))}/{self.links} up",
            "violations": f"{ev.get('violation', 0)} violations",
            "events": f"events: {others}" if others else "no other events",
        }

    def line(self) -> str:
        """The plain status line."""
        f = self.fields()
        return f"{self.command}: " + ", ".join(
            f[k] for k in ("t", "step", "speed", "rtf", "goals", "links", "violations", "events")
        )

    # ---- as the run goes ----
    def update(self, k: int, t: float, events: Mapping[str, int]) -> None:
        """The run is at step ``k`` (sim time ``t``), with these event counts so far."""
        if self.mode == "off":
            return
        now = self.clock()
        if self._first is None:
            self._first = (now, k, t)
        self.k, self.t, self.events = k, t, dict(events)
        if self.mode == "plain":
            if now - self._last_line >= self.plain_every:
                self._plain()
                self._last_line = now
        elif now - self._last_draw >= REDRAW_S:
            self._draw()
            self._last_draw = now

    def say(self, text: str) -> None:
        """A line of its own (an event as it happens), above the live display if there is
        one; on ``out`` otherwise, whatever the mode (``quiet`` silences the status only)."""
        if self._live is not None and self._out_tty:
            self._live.console.print(text, markup=False, highlight=False, soft_wrap=True)
        else:
            print(text, file=self.out, flush=True)

    def finish(
        self,
        k: int | None = None,
        t: float | None = None,
        events: Mapping[str, int] | None = None,
        *,
        at: float | None = None,
    ) -> None:
        """The run has ended (at step ``k``, with these counts, when given; at the wall time
        ``at`` of ``clock``, when it ended before now): the last plain line, or the live
        display taken down. Safe to call twice."""
        if self.mode == "off":
            return
        if k is not None and t is not None:
            if self._first is None:
                self._first = (self.clock(), k, t)
            self.k, self.t = k, t
        if events is not None:
            self.events = dict(events)
        self._end_wall = at
        self.stop()
        if self.mode == "plain" and self.k >= 0:
            self._plain()
            self.mode = "off"

    def stop(self) -> None:
        """Take the live display down (it is transient: the terminal is left as before)."""
        if self._live is not None:
            live, self._live = self._live, None
            live.stop()

    def __enter__(self) -> RunStatus:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # ---- drawing ----
    def _plain(self) -> None:
        text = self.line()
        self.lines.append(text)
        print(text, file=self.stream, flush=True)

    def _renderable(self) -> Any:
        from rich.console import Group
        from rich.progress_bar import ProgressBar
        from rich.table import Table
        from rich.text import Text

        f = self.fields()
        head = Table.grid(padding=(0, 2))
        head.add_row(
            Text(self.command, style="bold"),
            ProgressBar(total=max(self.steps, 1), completed=max(self.k, 0), width=24),
            Text(f"{f['t']} ({f['step']})"),
        )
        viol = self.events.get("violation", 0)
        return Group(
            head,
            Text(f"{f['speed']}, {f['rtf']}, {f['goals']}, {f['links']}"),
            Text.assemble((f["violations"], "bold red" if viol else "green"), ", ", f["events"]),
        )

    def _draw(self) -> None:
        """Start the live display, or redraw it now. It renders the status as it is whenever
        it refreshes (4 times a second, from rich's thread), so it is never stale."""
        if self._live is None:
            from rich.console import Console
            from rich.live import Live

            self._live = Live(
                console=Console(file=self.stream),
                get_renderable=self._renderable,
                refresh_per_second=4,
                transient=True,
                redirect_stdout=False,
                redirect_stderr=False,
            )
            self._live.start()
        else:
            self._live.refresh()


def _isatty(stream: IO[str]) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # a closed or odd stream
        return False
