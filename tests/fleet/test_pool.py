"""The agent zygote (agent/zygote.py) and the launcher's side of it (fleet/pool.py), with real
processes: the zygote, and agents forked from it that fail on bad input, or wait on a real
Zenoh session on loopback (a peer listening on 127.0.0.1, scouting off) until a signal ends
them.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from agent.plan import plan_for, write_plan
from fleet.core.config import load_scenario
from fleet.core.errors import LaunchError
from fleet.pool import AgentPool

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"
DEADLINE_S = 30.0


@pytest.fixture
def pool(tmp_path: Path) -> Iterator[AgentPool]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = AgentPool(sys.executable, env, tmp_path / "zygote.log")
    try:
        yield p
    finally:
        for c in p.children.values():
            if c.poll() is None:
                os.killpg(c.pid, signal.SIGKILL)
        p.close()


def waiting_agent(tmp_path: Path) -> list[str]:
    """The command line of agent 1 of the paper that waits (up to a minute) for a supervisor
    that never comes, on a Zenoh peer session of its own on loopback."""
    plan = msgspec.structs.replace(plan_for(load_scenario(PAPER), 1), ready_timeout=60.0)
    path = tmp_path / "agent-1.plan.json"
    write_plan(plan, path)
    endpoint = "tcp/127.0.0.1:0"
    return ["--plan", str(path), "--run-id", "t-pool", "--mode", "peer", "--listen", endpoint]


def until(what: str, ok: object, timeout: float = DEADLINE_S) -> None:
    deadline = time.monotonic() + timeout
    while not ok():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout:g} s: {what}")
        time.sleep(0.01)  # polling a condition, with a deadline


def test_a_forked_agent_reports_its_exit_code_and_writes_its_own_log(
    tmp_path: Path, pool: AgentPool
) -> None:
    log = tmp_path / "agent-9.log"
    child = pool.spawn(["--plan", str(tmp_path / "missing.json")], log, "agent 9")
    assert child.wait(DEADLINE_S) == 2  # bad input, as python -m agent --plan exits
    assert child.poll() == 2
    text = log.read_text()
    assert "agent: error: --plan: cannot read" in text and "missing.json" in text, text
    # argparse's own exit (an unknown flag) travels back too
    child = pool.spawn(["--no-such-flag"], tmp_path / "bad-flag.log", "agent 8")
    assert child.wait(DEADLINE_S) == 2
    assert "the following arguments are required: --plan" in (tmp_path / "bad-flag.log").read_text()


def test_a_forked_agent_is_a_named_process_in_its_own_session_and_its_signal_is_reported(
    tmp_path: Path, pool: AgentPool
) -> None:
    child = pool.spawn(waiting_agent(tmp_path), tmp_path / "agent-1.log", "agent 1")
    comm = Path(f"/proc/{child.pid}/comm")
    until("the child to take its name", lambda: comm.read_text().strip() == "agent 1")
    assert os.getsid(child.pid) == child.pid and os.getpgid(child.pid) == child.pid
    assert os.getppid() != child.pid and child.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(0.2)  # it waits for a supervisor: still running
    os.killpg(child.pid, signal.SIGKILL)
    assert child.wait(DEADLINE_S) == -signal.SIGKILL


def test_a_bad_request_gets_an_error_and_the_zygote_goes_on(
    tmp_path: Path, pool: AgentPool
) -> None:
    assert "argv: not a list of strings" in pool.request({"argv": 5, "log": "x"})["error"]
    assert "log: not a path" in pool.request({"argv": [], "log": 3})["error"]
    assert "name: not a string" in pool.request({"argv": [], "log": "x", "name": 1})["error"]
    stdin = pool.proc.stdin
    assert stdin is not None
    stdin.write(b"{not json\n")
    stdin.flush()
    until("the zygote to answer garbage", lambda: bool(pool._answers))
    assert "not JSON" in pool._answers.pop(0)["error"]
    child = pool.spawn(["--plan", str(tmp_path / "missing.json")], tmp_path / "a.log", "agent 2")
    assert child.wait(DEADLINE_S) == 2


def test_the_zygote_has_one_thread_and_close_ends_it_once_every_child_is_reported(
    tmp_path: Path, pool: AgentPool
) -> None:
    # no thread, no Zenoh session: forking it is safe
    assert len(os.listdir(f"/proc/{pool.proc.pid}/task")) == 1
    child = pool.spawn(["--plan", str(tmp_path / "none.json")], tmp_path / "a.log", "agent 3")
    pool.close()
    assert child.returncode == 2, "close() ended the zygote before it reported its child"
    assert pool.proc.returncode == 0
    pool.close()  # idempotent
    assert pool.proc.returncode == 0


def test_a_zygote_that_died_fails_the_next_spawn_naming_it(tmp_path: Path, pool: AgentPool) -> None:
    pool.proc.kill()
    until("the pool to see its zygote gone", lambda: pool.dead)
    with pytest.raises(LaunchError, match=r"agent zygote \(pid \d+\)"):
        pool.spawn(["--plan", "x"], tmp_path / "a.log", "agent 4")


def test_a_zygote_that_cannot_start_is_a_launch_error_with_its_log(tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    # a module named like the zygote's first import, broken, ahead on the path
    (tmp_path / "zenoh.py").write_text("raise ImportError('zenoh is broken here')\n")
    with pytest.raises(LaunchError, match="failed to be ready: it exited") as err:
        AgentPool(sys.executable, env, tmp_path / "zygote.log")
    assert "zenoh is broken here" in str(err.value)
