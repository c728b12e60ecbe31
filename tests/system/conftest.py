"""Shared fixtures of the multi-process system tests.

These tests start real OS processes (``fleet up``, ``fleet world`` ...) that talk over real
Zenoh on 127.0.0.1 (free ports, multicast scouting off: the fleet code does that), and read
the real MCAP records they write. Nothing is mocked.

Fixtures:
  procs         a :class:`syshelp.Procs` for the test; what is left of its processes is
                SIGKILLed by process group at teardown
  sim_record    ``sim_record(config)``: the record of ``fleet sim`` on that config, run once
                per session per config file content
  run_id        a fresh run id (the key prefix ``fleet/<run-id>/``) for the test
"""

from __future__ import annotations

import hashlib
import secrets
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from syshelp import FLEET, Procs

from fleet.record.reader import RecordData, read_record


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    p = Procs(tmp_path / "procs")
    try:
        yield p
    finally:
        p.cleanup()


@pytest.fixture
def run_id(request: pytest.FixtureRequest) -> str:
    stem = "".join(ch if ch.isalnum() else "-" for ch in request.node.name)[:40]
    return f"t-{stem}-{secrets.token_hex(3)}"


@pytest.fixture(scope="session")
def sim_record(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., RecordData]:
    """``fleet sim`` (the console script, in a subprocess) on a config, cached by content;
    ``engine`` its ``--engine`` (auto by default)."""
    import subprocess

    cache: dict[str, RecordData] = {}
    base = tmp_path_factory.mktemp("sim")

    def get(config: Path, engine: str = "auto") -> RecordData:
        digest = hashlib.sha256(Path(config).read_bytes()).hexdigest()[:16] + engine
        if digest not in cache:
            out = base / f"{Path(config).stem}-{digest}.mcap"
            res = subprocess.run(
                [*FLEET, "sim", str(config), "--out", str(out), "--quiet", "--engine", engine],
                capture_output=True,
                text=True,
                timeout=120,
                check=False,
            )
            assert res.returncode in (0, 1), f"fleet sim failed:\n{res.stdout}\n{res.stderr}"
            cache[digest] = read_record(out)
        return cache[digest]

    return get
