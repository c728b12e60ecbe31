"""bench/secure_speed.py runs, with a tiny size, and prints its table (no timing is checked)."""

from __future__ import annotations

import pytest

from bench import secure_speed


@pytest.mark.timeout(240)
def test_it_runs_tiny(capsys: pytest.CaptureFixture[str]) -> None:
    assert secure_speed.main(["--steps", "40", "--reps", "1"]) == 0
    out = capsys.readouterr().out
    assert "machine: " in out and "load average" in out
    assert "40 lockstep steps a run, 1 round(s)" in out
    assert "round 1: insecure " in out and "trajectories identical" in out
    for row in ("  insecure ", "  secure "):
        assert row in out
    assert "secure / insecure steps/s: " in out


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        secure_speed.main(["--help"])
    assert e.value.code == 0
    assert "steps per second of fleet up --secure" in capsys.readouterr().out
