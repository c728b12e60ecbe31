"""Ctrl-C (SIGINT) and SIGTERM on a running ``fleet up``: it exits 130 within a deadline, the
record is readable and ``fleet report`` works on it, and no process the run started is left.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from syshelp import (
    FLEET,
    PAPER,
    Procs,
    all_gone,
    config_copy,
    has_a_step,
    raw_topic,
    try_read,
    wait_for,
)

from fleet.core.config import load_scenario
from fleet.core.wire import Done, decode
from fleet.record.reader import iter_messages

#: a run this long never ends by itself within the test
LONG = {"horizon": 600.0, "stop_when_done": False}
START_DEADLINE_S = 90.0
#: the launcher's own budget is a graceful end, then 15 s, then SIGTERM, then 5 s, then SIGKILL
EXIT_DEADLINE_S = 30.0


@pytest.mark.timeout(180)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_stops_the_run_and_everything_it_started(
    tmp_path: Path, procs: Procs, run_id: str, sig: signal.Signals
) -> None:
    cfg = config_copy(PAPER, tmp_path / "long.toml", run=LONG)
    n_workers = 2 + len(load_scenario(cfg).ids)  # world, supervisor, one per agent
    out = tmp_path / "long.mcap"
    logs = tmp_path / "logs"
    up = procs.fleet("fleet up", "up", cfg, "--out", out, "--run-id", run_id, "--logs", logs)

    def died() -> str | None:
        rc = up.popen.poll()
        return None if rc is None else f"fleet up exited {rc} early\n{up.output()}"

    # really running: the record on disk already holds steps (written by the supervisor
    # from the world's states); meanwhile, learn every process the run started
    def record_with_steps() -> bool:
        # cheap on a growing file: stop at the first step message (a whole read of a long
        # record takes seconds, and the run would end before the wait does)
        up.snapshot()
        return has_a_step(out)

    wait_for("steps in the record", record_with_steps, START_DEADLINE_S, interval=0.1, alive=died)
    wait_for(
        f"{n_workers} workers under fleet up",
        lambda: len(up.snapshot()) >= n_workers,
        10.0,
        alive=died,
    )
    started = dict(up.seen)
    assert len(started) >= n_workers

    os.kill(up.pid, sig)  # the `fleet up` process itself, as Ctrl-C or `kill` would
    rc = up.wait(EXIT_DEADLINE_S)
    assert rc == 130, f"fleet up exited {rc} on {sig.name}\n{up.output()}"
    assert "interrupted" in up.stderr

    rec = try_read(out)
    assert rec is not None, f"record unreadable after {sig.name}\n{up.output()}"
    assert rec.steps, "the record holds no steps"
    steps = [s.k for s in rec.steps]
    assert steps == list(range(len(steps))), "the record has a gap in its steps"
    # the world ends the run between two steps and waits for the supervisor to confirm the
    # last one, so the record is finished and whole, with its summary
    assert rec.complete, "the record was not finished"
    assert rec.summary is not None, "the record has no summary"
    assert rec.summary.reason == "interrupted", rec.summary
    assert rec.summary.world_k == steps[-1], rec.summary

    rep = subprocess.run(
        [*FLEET, "report", str(out)], capture_output=True, text=True, timeout=60, check=False
    )
    # 1: the agents were stopped before their goals; the report itself worked
    assert rep.returncode in (0, 1), rep.stderr
    assert "run: up/lockstep" in rep.stdout and "Traceback" not in rep.stderr

    left = all_gone(started.items())
    assert not left, f"processes the run started are still there after {sig.name}: {left}"

    # the world's Done says after which step the run ended: the last one it published
    done = [decode(m.data) for t, m in iter_messages(out) if t == raw_topic(run_id, "world/done")]
    last = steps[-1]
    assert len(done) == 1 and isinstance(done[0], Done), done
    assert done[0].reason == "interrupted"
    assert done[0].k == last, f"Done.k = {done[0].k}, last recorded step {last}"


#: run a command with SIGINT ignored, as a shell without job control starts a background job
IGNORING_SIGINT = [
    sys.executable,
    "-c",
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
    "os.execv(sys.argv[1], sys.argv[1:])",
]


@pytest.mark.timeout(180)
def test_sigint_stops_a_command_that_was_started_with_sigint_ignored(
    procs: Procs, tmp_path: Path
) -> None:
    """A process started in the background by a script inherits SIGINT ignored, and Python
    then installs no Ctrl-C handler: fleet sets its own, so SIGINT still ends it in order."""
    out = tmp_path / "live.mcap"
    exe = shutil.which(FLEET[0]) or FLEET[0]
    argv = [*IGNORING_SIGINT, exe, *FLEET[1:], "sim", str(PAPER), "--out", str(out)]
    sim = procs.start("fleet sim, SIGINT ignored", [*argv, "--live", "0", "--no-wait", "--quiet"])

    def died() -> str | None:
        rc = sim.popen.poll()
        return None if rc is None else f"fleet sim exited {rc} early\n{sim.output()}"

    # paced to real time (--live), it is still running once its record holds steps
    wait_for("steps in the record", lambda: has_a_step(out), START_DEADLINE_S, alive=died)
    sim.popen.send_signal(signal.SIGINT)
    rc = sim.wait(EXIT_DEADLINE_S)
    assert rc == 130, f"fleet sim exited {rc} on SIGINT\n{sim.output()}"
    assert "Traceback" not in sim.stderr
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.steps, sim.output()
