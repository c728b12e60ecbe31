"""The progress displays of ``fleet sim`` and ``fleet sweep`` (fleet/progress.py): what they
print on a terminal, when stderr is not one, and with ``quiet``; and that the sim's never
changes the engine's run. Streams are strings (one that says it is a terminal), the wall clock
a fake one; the engine is the real one."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from simhelp import FakeClock, Tty

from fleet.core.config import load_scenario
from fleet.progress import SimProgress, SweepProgress
from fleet.sim import simulate

REPO = Path(__file__).resolve().parents[2]
LOSSY = REPO / "configs" / "lossy_collision.toml"


# ---- fleet sim ------------------------------------------------------------------------


@pytest.mark.parametrize("quiet", [False, True])
def test_the_live_status_never_changes_the_engines_run(quiet: bool) -> None:
    """The status reads the monitor's counts; the engine's result is the same with it."""
    sc = load_scenario(LOSSY)
    progress = SimProgress(quiet, sc, stream=io.StringIO())
    with_status = simulate(sc, None, progress, "scalar")
    bare = simulate(sc, None, None, "scalar")
    assert with_status.monitor.counts == bare.monitor.counts
    assert with_status.final_errors == bare.final_errors
    assert progress.monitor is with_status.monitor  # handed over by the engine


def test_sim_progress_off_a_terminal_is_a_first_and_a_last_plain_line() -> None:
    sc = load_scenario(LOSSY)
    err = io.StringIO()
    progress = SimProgress(False, sc, stream=err, clock=FakeClock())  # the clock never moves
    assert progress.status.mode == "plain"
    res = simulate(sc, None, progress, "scalar")
    progress.done(res)
    lines = err.getvalue().splitlines()
    assert lines == progress.status.lines and len(lines) == 2
    first, last = lines
    assert first.startswith(f"fleet sim: t = 0.00 s, step 0/{sc.steps}, ")
    assert "0/2 at goal, links 1/1 up, 0 violations" in first
    k = res.steps - 1
    assert f"t = {k * sc.run.dt:.2f} s, step {k}/{sc.steps}, " in last
    assert res.monitor.counts["violation"] == 1  # the scenario collides on purpose
    assert "2/2 at goal, links 1/1 up, 1 violations" in last
    assert "events: link_drop 3, link_restored 3" in last


def test_sim_progress_quiet_prints_nothing() -> None:
    sc = load_scenario(LOSSY)
    err = Tty()  # not even on a terminal
    progress = SimProgress(True, sc, stream=err)
    assert progress.status.mode == "off"
    with progress.status:
        res = simulate(sc, None, progress, "scalar")
    progress.done(res)
    assert err.getvalue() == "" and progress.status.lines == []


def test_sim_progress_on_a_terminal_is_a_live_display() -> None:
    sc = load_scenario(LOSSY)
    err, clock = Tty(), FakeClock()
    progress = SimProgress(False, sc, stream=err, clock=clock)
    assert progress.status.mode == "live"
    with progress.status:
        progress(0, sc.steps - 1)
        clock.now += 1.0
        progress(200, sc.steps - 1)
    text = err.getvalue()
    assert "fleet sim" in text and "at goal" in text and "\x1b[" in text
    assert progress.status.lines == []  # no plain line on a terminal


# ---- fleet sweep ----------------------------------------------------------------------


def test_sweep_progress_on_a_terminal_shows_done_rate_and_failures() -> None:
    err, clock = Tty(), FakeClock()
    with SweepProgress(False, stream=err, clock=clock) as bar:
        assert bar.on
        bar(2, 10, 0)  # two already in the table: not in the rate
        clock.now += 2.0
        bar(6, 10, 1)
    text = err.getvalue()
    assert "sweep" in text and "6/10" in text
    assert "2.0 runs/s" in text  # 4 runs in 2 s
    assert "1 failed" in text


@pytest.mark.parametrize(
    ("quiet", "stream"),
    [
        pytest.param(False, io.StringIO(), id="not a terminal"),
        pytest.param(True, Tty(), id="quiet"),
    ],
)
def test_sweep_progress_prints_nothing_off_a_terminal_or_quiet(
    quiet: bool, stream: io.StringIO
) -> None:
    with SweepProgress(quiet, stream=stream, clock=FakeClock()) as bar:
        assert not bar.on
        bar(0, 10, 0)
        bar(10, 10, 3)
    assert stream.getvalue() == ""
