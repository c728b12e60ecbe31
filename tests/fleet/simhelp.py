"""The helpers the tests of fleet share: a scenario run by ``fleet sim``'s engine into a record,
and a fake wall clock and a terminal for the progress displays."""

from __future__ import annotations

import io
from pathlib import Path

from fleet.core.config import loads_scenario
from fleet.core.wire import Summary
from fleet.record import open_recorder
from fleet.sim import run_sim


def record_run(path: Path, toml_text: str) -> Path:
    """Run the scenario ``toml_text`` into a record at ``path``, finished with its summary (the
    run's reason and link statistics, as ``fleet sim`` writes them); returns ``path``."""
    sc = loads_scenario(toml_text)
    with open_recorder(path, sc, toml_text=toml_text) as rec:
        res = run_sim(sc, rec)
        rec.finish(Summary(steps=rec.steps, reason=res.reason, link_stats=res.link_stats))
    return path


class FakeClock:
    """A wall clock that moves only when a test sets ``now``."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Tty(io.StringIO):
    """A string stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True
