"""bench/sweep_speed.py runs, with tiny sizes, and prints its table (no timing is checked)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--runs", "2", "--reps", "1", "--horizon", "0.05"]


def _bench() -> ModuleType:
    name = "bench_sweep_speed"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / "sweep_speed.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_it_runs_tiny_without_dask(capsys: pytest.CaptureFixture[str]) -> None:
    assert _bench().main([*TINY, "--no-dask"]) == 0
    out = capsys.readouterr().out
    assert "machine: " in out and "load average" in out
    assert "sweep: 2 runs: 1 generated scenarios" in out
    for row in ("(a) bare simulate() loop", "(b) run_sweep jobs=1", "(c) run_sweep jobs=2"):
        assert row in out
    assert "(d) Dask: skipped (--no-dask)" in out
    assert "overhead of (b) over (a): " in out
    assert "table of (c) run_sweep jobs=2: identical to (b)'s" in out


def test_it_runs_tiny_on_a_local_dask_cluster(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("distributed", reason="(d) needs the extra 'cluster' (distributed)")
    assert _bench().main(TINY) == 0
    out = capsys.readouterr().out
    assert "(d) Dask, 2 workers" in out
    assert "scheduler and 2 workers on 127.0.0.1 up and warm" in out
    assert "table of (d) Dask, 2 workers: identical to (b)'s" in out


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        _bench().main(["--help"])
    assert e.value.code == 0
    assert "Runs per second" in capsys.readouterr().out
