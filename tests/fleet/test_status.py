"""The live status of ``fleet sim`` (and of ``fleet up``, which shares it: tests/system/
test_status_up.py): plain lines when stderr is not a terminal, a live display on a terminal,
nothing with --quiet, and never a change to what is recorded.

:class:`RunStatus` is checked with a fake wall clock and string streams; the command as a
subprocess, with its output a pipe (and once in a pseudo-terminal)."""

from __future__ import annotations

import io
import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

from simhelp import FakeClock, Tty

from fleet.record.reader import read_record
from fleet.status import PLAIN_EVERY_S, RunStatus

REPO = Path(__file__).resolve().parents[2]
LOSSY = REPO / "configs" / "lossy_collision.toml"
#: a deadline for one short fleet sim in a subprocess
RUN_DEADLINE_S = 120.0


def _status(quiet: bool = False) -> tuple[RunStatus, io.StringIO, io.StringIO, FakeClock]:
    err, out, clock = io.StringIO(), io.StringIO(), FakeClock()
    st = RunStatus(
        "fleet sim", steps=1000, agents=4, links=6, quiet=quiet, stream=err, out=out, clock=clock
    )
    return st, err, out, clock


def test_plain_lines_at_the_start_every_few_seconds_and_at_the_end() -> None:
    st, err, out, clock = _status()
    assert st.mode == "plain"
    st.update(0, 0.0, {})
    assert len(st.lines) == 1
    clock.now += 1.0
    st.update(200, 2.0, {"goal_reached": 1})
    assert len(st.lines) == 1  # less than PLAIN_EVERY_S since the last line
    clock.now += PLAIN_EVERY_S
    st.update(800, 8.0, {"goal_reached": 2, "link_drop": 3, "link_restored": 1})
    assert len(st.lines) == 2
    st.finish(999, 9.99, {"goal_reached": 4, "violation": 1, "link_drop": 3, "link_restored": 3})
    st.finish(999, 9.99, {})  # twice: nothing more
    assert err.getvalue().splitlines() == st.lines and len(st.lines) == 3
    first, middle, last = st.lines
    assert first.startswith("fleet sim: t = 0.00 s, step 0/1000, - steps/s, - x real time")
    assert "0/4 at goal, links 6/6 up, 0 violations, no other events" in first
    # 800 steps and 8 s of sim time in 6 s of wall time
    assert "step 800/1000, 133 steps/s, 1.33x real time, 2/4 at goal, links 4/6 up" in middle
    assert "events: link_drop 3, link_restored 1" in middle
    assert "t = 9.99 s, step 999/1000" in last
    assert "4/4 at goal, links 6/6 up, 1 violations, events: link_drop 3, link_restored 3" in last
    assert out.getvalue() == ""  # the status never goes to stdout


def test_the_rates_stop_at_the_end_the_run_gives() -> None:
    st, _, _, clock = _status()
    st.update(0, 0.0, {})
    clock.now += 60.0  # shutting down after the run took long
    st.finish(1000, 10.0, {}, at=clock.now - 58.0)
    assert st.rates() == (500.0, 5.0)
    assert "500 steps/s, 5x real time" in st.lines[-1]


def test_quiet_shows_nothing_but_lines_said() -> None:
    st, err, out, clock = _status(quiet=True)
    assert st.mode == "off"
    st.update(0, 0.0, {})
    clock.now += 100.0
    st.update(500, 5.0, {"violation": 2})
    st.say("step 3 t=0.030s violation 1-2: ...")
    st.finish(999, 9.99, {})
    assert err.getvalue() == "" and st.lines == []
    assert out.getvalue() == "step 3 t=0.030s violation 1-2: ...\n"


def test_on_a_terminal_it_is_a_live_display_and_no_plain_line() -> None:
    err, out, clock = Tty(), Tty(), FakeClock()
    st = RunStatus("fleet up", steps=100, agents=2, links=1, stream=err, out=out, clock=clock)
    assert st.mode == "live"
    with st:
        st.update(0, 0.0, {})
        clock.now += 1.0
        st.update(50, 0.5, {"goal_reached": 1, "violation": 1})
        st.say("an event line")
        st.finish(99, 0.99, {"goal_reached": 2, "violation": 1})
    text = err.getvalue()
    assert "fleet up" in text and "at goal" in text and "an event line" in text
    assert st.lines == []  # no plain line on a terminal
    assert "\x1b[" in text  # drawn with terminal controls (and taken down at the end)


def _sim(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "fleet.cli", "sim", *map(str, args)],
        capture_output=True,
        text=True,
        check=False,
        cwd=cwd,
        timeout=RUN_DEADLINE_S,
    )


def test_fleet_sim_with_its_output_a_pipe_prints_plain_status_lines(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    res = _sim(LOSSY, "--out", out, "--engine", "scalar", cwd=tmp_path)
    assert res.returncode == 1, res.stderr  # the scenario collides on purpose
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("fleet sim: t = ")]
    assert len(lines) >= 2, res.stderr
    assert "step 0/" in lines[0] and "0/2 at goal" in lines[0]
    rec = read_record(out)
    last = rec.steps[-1]
    assert f"t = {last.t:.2f} s, step {last.k}/" in lines[-1]
    drops = sum(e.kind == "link_drop" for e in rec.events)
    restored = sum(e.kind == "link_restored" for e in rec.events)
    assert drops == restored == 3
    assert "2/2 at goal, links 1/1 up, 1 violations" in lines[-1]
    assert f"events: link_drop {drops}, link_restored {restored}" in lines[-1]
    assert "\x1b[" not in res.stderr and "\r" not in res.stderr  # no terminal controls
    assert "fleet sim: t =" not in res.stdout  # the report alone on stdout
    assert "Traceback" not in res.stderr


def test_fleet_sim_quiet_prints_no_status_and_records_the_same_run(tmp_path: Path) -> None:
    loud, quiet = tmp_path / "loud.mcap", tmp_path / "quiet.mcap"
    a = _sim(LOSSY, "--out", loud, cwd=tmp_path)
    b = _sim(LOSSY, "--out", quiet, "--quiet", cwd=tmp_path)
    assert a.returncode == b.returncode == 1
    assert b.stderr == "", b.stderr
    assert b.stdout.replace(str(quiet), "X") == a.stdout.replace(str(loud), "X")
    ra, rb = read_record(loud), read_record(quiet)
    assert ra.steps == rb.steps and ra.events == rb.events


def test_fleet_sim_no_record_shows_the_status_too(tmp_path: Path) -> None:
    res = _sim(LOSSY, "--no-record", cwd=tmp_path)
    assert res.returncode == 1, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("fleet sim: t = ")]
    assert len(lines) >= 2 and "1 violations" in lines[-1]


def test_fleet_sim_on_a_terminal_draws_a_live_status(tmp_path: Path) -> None:
    """In a pseudo-terminal: the live display is drawn and taken down, the report follows."""
    master, slave = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "sim", str(LOSSY), "--out", str(tmp_path / "r.mcap")],
        stdin=slave,
        stdout=slave,
        stderr=slave,
        cwd=tmp_path,
        close_fds=True,
    )
    os.close(slave)
    chunks: list[bytes] = []
    deadline = time.monotonic() + RUN_DEADLINE_S
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 1.0)
            if not ready:
                if proc.poll() is not None:
                    break
                continue
            try:
                data = os.read(master, 65536)
            except OSError:  # the other end closed: the process is gone
                break
            if not data:
                break
            chunks.append(data)
        rc = proc.wait(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
    text = b"".join(chunks).decode("utf-8", errors="replace")
    assert rc == 1, text
    assert "at goal" in text and "violations" in text, text
    assert "fleet sim: t = " not in text  # not the plain lines
    assert "record: " in text and "result: FAILED" in text
    assert "Traceback" not in text
