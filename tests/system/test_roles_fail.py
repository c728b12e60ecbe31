"""When a role itself fails, and when the machine is loaded: the record is never cut short
without ``fleet up`` saying so.

* Under CPU load (two busy-loop processes this test starts and stops, by pid) a fast run's
  record still holds every step the world ran: the end of a run is a handshake.
* The world is killed mid-run: the agents and the supervisor notice and exit, the record says
  why it ended, and ``fleet up`` exits 3 naming the world.
* The supervisor is killed mid-run: ``fleet up`` exits 3 naming it, nothing is left running,
  and the record stays readable up to its last flush.
* The supervisor freezes (SIGSTOP) before the end: the world waits for its confirmation until
  ``end_timeout``, then says the record may be incomplete; ``fleet up`` exits 3 and says the
  record is incomplete, never a plain goal miss.

Processes are found as the children of the ``fleet up`` process this test started (by pid,
their command line naming the role) and signalled by pid.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from syshelp import (
    COLLISION,
    PAPER,
    Proc,
    Procs,
    all_gone,
    config_copy,
    has_a_step,
    try_read,
    wait_for,
)

RUN_DEADLINE_S = 150.0
LONG = {"horizon": 600.0, "stop_when_done": False}


@pytest.fixture
def hogs() -> Iterator[list[int]]:
    """Two CPU hogs beside the test (the machine has two cores), stopped by pid."""
    started = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
        for _ in range(2)
    ]
    try:
        yield [p.pid for p in started]
    finally:
        for p in started:
            p.kill()
            p.wait(timeout=10)


def role_pid(up: Proc, role: str) -> int | None:
    """The pid of the ``fleet <role>`` process under this ``fleet up``, once it exists."""
    for pid in up.snapshot():
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"fleet.cli" in argv and role.encode() in argv[argv.index(b"fleet.cli") + 1 :][:1]:
            return pid
    return None


def start_long_run(tmp_path: Path, procs: Procs, run_id: str, **network: float) -> Proc:
    cfg = config_copy(PAPER, tmp_path / "long.toml", run=LONG, network=network or {})
    out = tmp_path / "run.mcap"
    up = procs.fleet(
        "fleet up", "up", cfg, "--out", out, "--run-id", run_id, "--logs", tmp_path / "logs"
    )

    def died() -> str | None:
        rc = up.popen.poll()
        return None if rc is None else f"fleet up exited {rc} early\n{up.output()}"

    wait_for("steps in the record", lambda: has_a_step(out), 90.0, interval=0.1, alive=died)
    wait_for("the world and the supervisor", lambda: role_pid(up, "supervisor"), 10.0)
    return up


@pytest.mark.timeout(300)
def test_a_fast_run_under_cpu_load_records_every_step_the_world_ran(
    tmp_path: Path, procs: Procs, run_id: str, hogs: list[int]
) -> None:
    out = tmp_path / "c.mcap"
    up = procs.fleet("fleet up", "up", COLLISION, "--out", out, "--run-id", run_id, "--quiet")
    rc = up.wait(RUN_DEADLINE_S)
    # the collision scenario violates on purpose: a finished run with a violation is exit 1,
    # and nothing else: an incomplete record would be exit 3
    assert rc == 1, f"fleet up exited {rc}\n{up.output()}"
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None
    assert rec.summary.world_k is not None
    assert [s.k for s in rec.steps] == list(range(rec.summary.world_k + 1))
    assert "incomplete" not in up.stderr


def kill_mid_run(tmp_path: Path, procs: Procs, run_id: str, role: str) -> tuple[Proc, Any]:
    """SIGKILL ``role`` in a long run: fleet up exits 3 naming it, and nothing is left."""
    up = start_long_run(tmp_path, procs, run_id)
    pid = role_pid(up, role)
    assert pid is not None
    started = dict(up.seen)
    assert len(started) >= 6, started  # world, supervisor, four agents
    os.kill(pid, signal.SIGKILL)
    rc = up.wait(RUN_DEADLINE_S)
    assert rc == 3, f"fleet up exited {rc}\n{up.output()}"
    assert f"{role} (pid {pid}) exited with code -9" in up.stderr, up.stderr
    assert all_gone(started.items()) == [], all_gone(started.items())
    rec = try_read(tmp_path / "run.mcap")
    assert rec is not None and rec.steps
    # readable up to what was written, with no gap
    assert [s.k for s in rec.steps] == list(range(len(rec.steps)))
    return up, rec


@pytest.mark.timeout(300)
def test_the_world_killed_mid_run_ends_the_run_with_a_readable_record_and_exit_3(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    _up, rec = kill_mid_run(tmp_path, procs, run_id, "world")
    # the supervisor saw the world go and finished the record saying so
    assert rec.complete and rec.summary is not None, "the supervisor did not finish the record"
    assert rec.summary.reason == "world lost", rec.summary


@pytest.mark.timeout(300)
def test_the_supervisor_killed_mid_run_fails_the_launch_naming_it(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    _up, rec = kill_mid_run(tmp_path, procs, run_id, "supervisor")
    assert not rec.complete  # killed: never finished, read up to its last flush


@pytest.mark.timeout(300)
def test_a_frozen_supervisor_makes_the_record_incomplete_and_fleet_up_says_so(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    """The world ends by itself (a short horizon) while the supervisor is frozen: nothing
    confirms the last step, so the world exits 3 after end_timeout and fleet up reports an
    incomplete record (exit 3), not a goal miss (exit 1)."""
    cfg = config_copy(
        PAPER,
        tmp_path / "short.toml",
        run={"horizon": 3.0, "stop_when_done": False},
        network={"end_timeout": 1.0},
    )
    out = tmp_path / "run.mcap"
    up = procs.fleet("fleet up", "up", cfg, "--out", out, "--run-id", run_id)
    sup = wait_for("the supervisor", lambda: role_pid(up, "supervisor"), 60.0)
    # the supervisor is recording the world's states (its first batch of steps would be
    # written only at the end of so short a run)
    wait_for("states in the record", lambda: has_a_step(out, raw=True), 90.0, interval=0.02)
    started = dict(up.seen)
    os.kill(sup, signal.SIGSTOP)  # frozen: silent, its token goes when its lease runs out
    rc = up.wait(RUN_DEADLINE_S)
    assert rc == 3, f"fleet up exited {rc}\n{up.output()}"
    assert "may be incomplete" in up.stderr, up.stderr  # the world's own words, in its log
    assert "is incomplete" in up.stderr, up.stderr  # the launcher's verdict
    assert all_gone(started.items()) == [], all_gone(started.items())
