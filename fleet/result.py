"""The outcome of an in-process run, whichever engine made it (:mod:`fleet.sim`)."""

from __future__ import annotations

from dataclasses import dataclass, field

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
