"""The ``fleet up`` launcher's state machine with fake agents that hang or crash.

Like Gymnasium's AsyncVectorEnv tests, which drive the vector env with workers that hang or
raise, these replace agent 2's command line (``Launch.overrides``) with
tests/system/fake_agent.py, a real process on the real Zenoh network that gets ready (declares
its liveliness token) and then never answers, or dies. The launcher runs in the test process
(``make_launch(...).run()``, as ``fleet up`` does); the world, the supervisor and the other
agents are the real ones. Short configs (command_timeout 1 s, a handful of steps) keep each
run to a few seconds.
"""

from __future__ import annotations

import re
import secrets
import sys
from pathlib import Path

import pytest
from syshelp import FAKE_AGENT, PAPER, config_copy, describe, events, log_tails

import fleet.launcher
from fleet.core.config import load_scenario
from fleet.launcher import Launch, Phase, make_launch
from fleet.record.reader import read_record

#: the launcher waits this long for processes to end by themselves before SIGTERM (15 s in
#: the product); a hung fake agent would make every test pay it in full
GRACE_S = 3.0
#: long enough that a live agent answers in time on a loaded 2-core machine, short enough that
#: the fake agent's missed steps (one timeout each) keep a run to seconds; the launcher waits
#: for a hung agent the longer of GRACE_S and rejoin_timeout + 5 s before its SIGTERM
NETWORK = {"command_timeout": 1.0, "ready_timeout": 30.0, "rejoin_timeout": 1.5}


@pytest.fixture
def short_grace(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(fleet.launcher, "GRACE_S", GRACE_S)


def fake_launch(tmp_path: Path, launches: list[Launch], horizon: float, *fake: str) -> Launch:
    cfg = config_copy(
        PAPER,
        tmp_path / "short.toml",
        run={"horizon": horizon, "stop_when_done": False},
        network=NETWORK,
    )
    run_id = f"t-fake-{secrets.token_hex(3)}"
    la = make_launch(
        str(cfg),
        out=str(tmp_path / "run.mcap"),
        run_id=run_id,
        logs=str(tmp_path / "logs"),
        quiet=True,
    )
    la.overrides = {
        "agent 2": [
            sys.executable,
            str(FAKE_AGENT),
            "--id",
            "2",
            "--run-id",
            run_id,
            "--connect",
            la.endpoint,
            *fake,
        ]
    }
    launches.append(la)
    return la


def assert_all_ended(la: Launch) -> None:
    """Every worker has ended and was reaped (its exit status collected)."""
    for w in la.workers:
        assert w.proc is not None, f"{w.name} was never started"
        assert w.returncode() is not None, f"{w.name} is still running: {describe(w.pid or 0)}"


@pytest.mark.timeout(120)
def test_hanging_agent_is_stopped_by_the_world_and_the_run_ends(
    tmp_path: Path, launches: list[Launch], short_grace: None, capsys: pytest.CaptureFixture[str]
) -> None:
    la = fake_launch(tmp_path, launches, 0.05, "--mode", "hang")  # 6 steps
    rc = la.run()
    out = capsys.readouterr()
    logs = log_tails(la.log_dir)
    assert rc == 1, f"rc {rc} (agent 2 never moved, so it missed its goal)\n{out.err}\n{logs}"
    assert la.phase == Phase.DONE and la.failure is None, (la.phase, la.failure)
    rec = read_record(la.out)
    sc = load_scenario(la.config_path)
    assert rec.complete
    assert len(rec.steps) == sc.steps + 1, "the run did not go to its horizon"
    n2 = rec.ids.index(2)
    missing = [e for e in events(rec, "command_missing") if e.agents == [2]]
    assert missing and missing[0].step == 0, rec.events
    for s in rec.steps:
        assert 2 in s.stopped, s
        assert (s.cmd[n2].u, s.cmd[n2].omega) == (0.0, 0.0)
        assert (s.x[n2], s.y[n2]) == tuple(sc.agent(2).start)
    # the other agents did answer: each was driven on some step (how many depends on load)
    for i in sc.ids:
        if i != 2:
            assert any(i not in s.stopped for s in rec.steps), f"agent {i} was never driven"
    # the hung process was stopped by the launcher, with the rest
    assert_all_ended(la)
    hung = next(w for w in la.workers if w.name == "agent 2")
    assert hung.returncode() != 0  # killed (it never ends by itself)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("horizon", [10.0, 0.5], ids=["mid-run", "near-the-end"])
def test_crashing_agent_is_lost_and_reported_and_the_run_ends(
    tmp_path: Path,
    launches: list[Launch],
    short_grace: None,
    capsys: pytest.CaptureFixture[str],
    horizon: float,
) -> None:
    """Agent 2 dies (exit 7) after 5 poses. With a 10 s horizon the run goes on for ~1000
    steps after that; with 0.5 s it ends ~45 fast steps (a fraction of a second) later: the
    loss must be recorded either way, since the agent vanished in the middle of the run. The
    scenario did not kill it, so the launch fails (exit 3) naming it, once the run is over."""
    after = 5
    la = fake_launch(tmp_path, launches, horizon, "--mode", "crash", "--after", str(after))
    rc = la.run()
    out = capsys.readouterr()
    logs = log_tails(la.log_dir)
    assert rc == 3, f"rc {rc}\n{out.out}\n{out.err}\n{logs}"
    assert la.phase == Phase.FAILED, (la.phase, la.failure)
    # the launcher reports it by name, with its exit code, as it happens and as the outcome
    crashed = next(w for w in la.workers if w.name == "agent 2")
    assert crashed.returncode() == 7
    assert re.search(rf"agent 2 \(pid {crashed.pid}\) exited with code 7", out.out), out
    assert la.failure is not None
    assert f"agent 2 (pid {crashed.pid}) exited with code 7" in la.failure.message
    assert "did not kill" in la.failure.message and "did not kill" in out.err
    assert_all_ended(la)
    rec = read_record(la.out)
    sc = load_scenario(la.config_path)
    assert rec.complete
    assert len(rec.steps) == sc.steps + 1, "the run did not go on to its horizon"
    n2 = rec.ids.index(2)
    assert all((s.x[n2], s.y[n2]) == tuple(sc.agent(2).start) for s in rec.steps)
    assert all(2 in s.stopped for s in rec.steps)
    # the supervisor recorded the loss
    lost = [e for e in events(rec, "agent_lost") if e.agents == [2]]
    assert len(lost) == 1, f"no agent_lost event for agent 2: {rec.events}\n{logs}"
    # it died on the pose of step after-1; the supervisor dates the loss by the last state
    # it had processed when the token went, so a step or two early at most, never late
    assert 0 < lost[0].step <= after + 1, lost
    assert rec.summary is not None and rec.summary.agents_lost == [2], rec.summary


@pytest.mark.timeout(120)
def test_agent_crashing_before_ready_fails_the_launch_naming_it(
    tmp_path: Path, launches: list[Launch], short_grace: None, capsys: pytest.CaptureFixture[str]
) -> None:
    la = fake_launch(tmp_path, launches, 0.5, "--mode", "crash-before-ready")
    rc = la.run()
    out = capsys.readouterr()
    assert rc == 3, f"rc {rc}\n{out.out}\n{out.err}"
    assert la.phase == Phase.FAILED
    crashed = next(w for w in la.workers if w.name == "agent 2")
    assert crashed.returncode() == 7
    assert la.failure is not None and la.failure.message.startswith(
        f"agent 2 (pid {crashed.pid}) exited with code 7"
    ), la.failure
    assert "fleet up: failure: agent 2" in out.err, out.err
    # the failure message carries the tail of the worker's log
    assert "crashing before it is ready" in out.err, out.err
    assert_all_ended(la)
    # no step was run
    rec = read_record(la.out) if la.out.is_file() else None
    assert rec is None or len(rec.steps) == 0
