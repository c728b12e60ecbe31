"""bench/realtime_delay.py runs, short, and prints its distributions (no share is checked)."""

from __future__ import annotations

import re

import pytest

from bench import realtime_delay

AGES = re.compile(r"ages ((?:\d+: \d+(?:, )?)+) \((\d+) positions\); at (\d+): ")


def distribution(line: str) -> tuple[dict[int, int], int, int]:
    """A printed line's ages and counts, its total, and the age its share is of."""
    m = AGES.search(line)
    assert m is not None, line
    pairs = (p.split(": ") for p in m[1].split(", "))
    return {int(a): int(n) for a, n in pairs}, int(m[2]), int(m[3])


@pytest.mark.timeout(240)
def test_it_runs_short_and_its_distributions_parse(capsys: pytest.CaptureFixture[str]) -> None:
    assert realtime_delay.main(["--reps", "1", "--horizon", "1.0"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("machine: ") and "load average" in out and "numba" in out
    (sim,) = [ln for ln in out.splitlines() if ln.startswith("  fleet sim: ")]
    (up,) = [ln for ln in out.splitlines() if ln.startswith("  fleet up --clock realtime, 1: ")]
    ages, total, at = distribution(sim)
    assert at == 5 and total > 0 and ages == {5: total}  # lockstep rounds 5.3 steps to 5
    ages, total, at = distribution(up)
    assert at == 6 and total == sum(ages.values()) > 0
    assert min(ages) >= 5  # never younger than the delay allows, whatever the load
    assert "fleet sim: at 5 steps 100.0%" in out


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        realtime_delay.main(["--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the description
    assert "the age of the positions an agent uses" in text
