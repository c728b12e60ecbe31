"""bench/radio_engines.py runs, with tiny sizes, and prints its table (no timing is checked)."""

from __future__ import annotations

import pytest

from bench import radio_engines


@pytest.mark.timeout(600)  # the fast engine's air loop may compile cold here
def test_it_runs_tiny_and_both_engines_agree(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--reps", "1", "--agents", "3", "--short", "0.05", "--long", "0.1"]
    assert radio_engines.main(args) == 0
    out = capsys.readouterr().out
    assert "load average" in out
    for case in ("medium", "air"):
        line = next(ln for ln in out.splitlines() if ln.startswith(f"{case} "))
        assert "N=  3" in line and "same outcome" in line and "first run" in line, line


def test_a_long_horizon_not_above_the_short_is_refused(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert radio_engines.main(["--short", "2", "--long", "1"]) == 2
    assert "--long must be above --short" in capsys.readouterr().err
