"""The progress displays of the commands that run in this process: ``fleet sim``'s live status
(:class:`SimProgress`, a :class:`fleet.status.RunStatus` fed by the engine) and ``fleet
sweep``'s progress bar (:class:`SweepProgress`).

Both write to stderr only, and only read what they are handed, so they cannot change a run or
its record. On a terminal they are live displays (rich); when stderr is not a terminal the sim's
status is plain lines (see :mod:`fleet.status`) and the sweep's bar is nothing; ``quiet``
silences both.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import IO, TYPE_CHECKING, Any

from fleet.status import RunStatus

if TYPE_CHECKING:
    from fleet.core.config import Scenario
    from fleet.result import SimResult
    from fleet.supervisor.monitor import Monitor


class SimProgress:
    """``fleet sim``'s live status: the engine calls it every few steps (``progress(k, last)``)
    and, before the first, hands it its monitor (``watch``), whose event counts it shows;
    ``done`` with the result gives the last step and counts. ``status`` is the display, to
    take down in a ``with`` however the run ends.

    ``stream`` is where the status goes (stderr), ``clock`` the wall clock (for tests)."""

    def __init__(
        self,
        quiet: bool,
        sc: Scenario,
        *,
        stream: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.dt = sc.run.dt
        self.status = RunStatus(
            "fleet sim",
            steps=sc.steps,
            agents=len(sc.agents),
            links=len(sc.hearing_pairs()),
            quiet=quiet,
            stream=stream,
            clock=clock,
        )
        self.monitor: Monitor | None = None

    def watch(self, monitor: Monitor) -> None:
        self.monitor = monitor

    def compiling(self, loop: str) -> None:
        """The fast engine's loop ``loop`` is compiling: said on stderr, quiet or not."""
        print(
            f"fleet: note: numba is compiling the fast engine's loop {loop}, once after an "
            "install or an upgrade (1 to 3 minutes); `fleet compile` does it ahead",
            file=self.status.stream,
            flush=True,
        )

    def __call__(self, k: int, last: int) -> None:
        counts = self.monitor.counts if self.monitor is not None else {}
        self.status.update(k, k * self.dt, counts)

    def done(self, res: SimResult) -> None:
        """The run ended: its last step and counts, from its result."""
        k = res.steps - 1
        self.status.finish(k, k * self.dt, res.monitor.counts)


class SweepProgress:
    """``fleet sweep``'s progress bar, on a terminal (rich): done out of total, the rate since
    the first call, elapsed time, ETA and failures; nothing when ``stream`` is not a terminal,
    nor with ``quiet``. A context manager; called as ``progress(done, total, failed)``.

    ``stream`` is where the bar goes (stderr), ``clock`` the wall clock of the rate (for tests).
    """

    def __init__(
        self,
        quiet: bool,
        *,
        stream: IO[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.on = not quiet and self.stream.isatty()
        self._bar: Any = None
        self._task: Any = None
        self._t0 = 0.0
        self._first: int | None = None  # the runs done at the first call (already in the table)

    def __enter__(self) -> SweepProgress:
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
                console=Console(file=self.stream),
            )
            self._bar.start()
            self._task = self._bar.add_task("sweep", total=None, rate="", failed=0)
            self._t0 = self.clock()
            self._first = None
        return self

    def __call__(self, done: int, total: int, failed: int) -> None:
        if self._bar is None:
            return
        if self._first is None:
            self._first = done
        took = self.clock() - self._t0
        ran = done - self._first
        rate = f"{ran / took:.1f} runs/s" if took > 0 and ran else ""
        self._bar.update(self._task, completed=done, total=total, rate=rate, failed=failed)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()
