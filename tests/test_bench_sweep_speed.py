"""bench/sweep_speed.py runs, with tiny sizes, and prints its table (no timing is checked)."""

from __future__ import annotations

import pytest

from bench import sweep_speed

TINY = ["--runs", "2", "--reps", "1", "--horizon", "0.05"]


def test_it_runs_tiny_without_dask(capsys: pytest.CaptureFixture[str]) -> None:
    assert sweep_speed.main([*TINY, "--no-dask"]) == 0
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
    assert sweep_speed.main(TINY) == 0
    out = capsys.readouterr().out
    assert "(d) Dask, 2 workers" in out
    assert "scheduler and 2 workers on 127.0.0.1 up and warm" in out
    assert "table of (d) Dask, 2 workers: identical to (b)'s" in out


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        sweep_speed.main(["--help"])
    assert e.value.code == 0
    assert "Runs per second" in capsys.readouterr().out
