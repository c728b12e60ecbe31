"""The outcome of an in-process run, whichever engine made it (:mod:`fleet.sim`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from fleet.core.wire import LinkStat
from fleet.supervisor.monitor import Monitor


@dataclass
class SimResult:
    steps: int
    reason: str  # "all_reached" | "horizon"
    monitor: Monitor
    final_errors: list[float]
    link_stats: list[LinkStat] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.monitor.all_reached() and self.monitor.counts["violation"] == 0


@runtime_checkable
class WatchesMonitor(Protocol):
    """A progress callback that also reads the run's monitor as it goes (its event counts):
    an engine hands it its :class:`Monitor` once, before the first step (the live status of
    ``fleet sim``)."""

    def watch(self, monitor: Monitor) -> None: ...


@runtime_checkable
class HearsCompiles(Protocol):
    """A progress callback told when the fast engine's first call of its compiled loop has
    run for :data:`fleet.fast.engine.COMPILE_NOTICE_S` without returning: numba is compiling
    it (the first run after an install), which the user should hear about."""

    def compiling(self, loop: str) -> None: ...
