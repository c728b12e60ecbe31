"""One helper the tests of fleet share: a scenario run by ``fleet sim``'s engine into a record."""

from __future__ import annotations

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
