"""bench/link_model.py runs, with tiny sizes, and prints its table (no timing is checked)."""

from __future__ import annotations

import pytest

from bench import link_model

ROWS = ("perfect radio", "loss", "latency+jitter", "bursts", "distance", "all together")


def test_it_runs_tiny_without_zenoh(capsys: pytest.CaptureFixture[str]) -> None:
    args = ["--reps", "1", "--messages", "20", "--agents", "3", "--no-zenoh", "--clock", "wall"]
    assert link_model.main(args) == 0
    out = capsys.readouterr().out
    assert "machine: " in out and "load average" in out
    assert "paper.toml: 4 agents, 6 messages a step" in out
    assert 'generated hears="all" N=3: 3 agents, 4 messages a step' in out
    for row in (*ROWS, "encode Obs (yardstick)", "put: skipped (--no-zenoh)"):
        assert row in out


def test_it_runs_tiny_with_a_zenoh_put(capsys: pytest.CaptureFixture[str]) -> None:
    assert link_model.main(["--reps", "1", "--messages", "10", "--agents"]) == 0
    out = capsys.readouterr().out
    assert "generated" not in out  # --agents with no sizes: the paper only
    assert "put, nobody subscribed" in out
    # the subscriber process either matched in time or was skipped, saying so
    assert "put, subscriber process" in out


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        link_model.main(["--help"])
    assert e.value.code == 0
    assert "per message" in capsys.readouterr().out
