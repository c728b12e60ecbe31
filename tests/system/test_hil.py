"""A real robot in the loop (``external = true``), as a robot joins a run: ``configs/hil.toml``
through a realtime ``fleet up``, its agent 4 the stand-in robot (``fleet robot``, a process of
its own: its own differential drive with wheel slip, a 30 ms actuation delay, noisy poses at
50 Hz), which connects to the world over TCP as a robot on the network would.

* The world places agent 4 where its poses say, the agents hear it as any neighbour, its law's
  commands reach the robot, and all four reach their goals; the record is whole, marks the
  agent external, and its safety checks and Foxglove scene hold the robot.
* The robot frozen (SIGSTOP) past ``[network] pose_timeout``: the world holds it
  (``pose_lost``: stopped, its radio off) and takes it back when its poses come again
  (``pose_back``); nothing is lost.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from syshelp import CONFIGS, Proc, Procs, events, log_tails, try_read, wait_for

from fleet.core.config import load_scenario
from fleet.net.session import free_tcp_port

HIL = CONFIGS / "hil.toml"
ROBOT = 4
RUN_DEADLINE_S = 200.0
#: how long the robot stays frozen once the world has held it: the fault's length
FROZEN_S = 1.0


def _log(path: Path) -> str:
    return path.read_text(encoding="utf-8", errors="replace") if path.exists() else ""


def _gone(p: Proc) -> str | None:
    rc = p.poll()
    return None if rc is None else f"{p.name} exited with {rc}:\n{p.output()}"


@pytest.mark.timeout(300)
def test_a_stand_in_robot_joins_a_realtime_fleet_and_is_held_while_its_poses_stop(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    sc = load_scenario(HIL)
    assert sc.external == (ROBOT,) and sc.network.clock == "realtime"
    port = free_tcp_port()
    out, logs = tmp_path / "hil.mcap", tmp_path / "logs"
    up = procs.fleet(
        "fleet up", "up", HIL, "--out", out, "--run-id", run_id, "--port", str(port),
        "--logs", logs,
    )  # fmt: skip
    robot = procs.fleet(
        "fleet robot", "robot", HIL, "--id", str(ROBOT), "--run-id", run_id,
        "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}",
    )  # fmt: skip
    # once the robot drives (its first command came), freeze it until the world holds it
    wait_for(
        "the robot's first command",
        lambda: "first command" in robot.stderr,
        90,
        alive=lambda: _gone(robot) or _gone(up),
    )
    os.kill(robot.pid, signal.SIGSTOP)
    try:
        world_log = logs / "world.log"
        wait_for(
            "the world to hold the robot",
            lambda: f"external robot {ROBOT} sent no pose" in _log(world_log),
            30,
            alive=lambda: _gone(up),
        )
        time.sleep(FROZEN_S)  # the length of the freeze (the fault itself), not a readiness wait
    finally:
        os.kill(robot.pid, signal.SIGCONT)
    rc = up.wait(RUN_DEADLINE_S)
    rc_robot = robot.wait(30)
    output = f"{up.output()}\n{robot.output()}\n{log_tails(logs, 30)}"
    assert up.left_over() == [] and robot.left_over() == [], output
    assert (rc, rc_robot) == (0, 0), output
    assert "the run ended after step" in robot.stderr, output

    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None, output
    assert [s.k for s in rec.steps] == list(range(rec.summary.world_k + 1)), output
    # the record says which agent was a real robot
    assert [a.external for a in rec.scenario.agents] == [False, False, False, True]
    assert {e.agents[0] for e in events(rec, "goal_reached")} == set(sc.ids), output
    assert events(rec, "agent_lost") == [] and rec.summary.agents_lost == []
    # held while its poses stopped, then back: stopped meanwhile, driven again after
    (held,) = events(rec, "pose_lost")
    (back,) = events(rec, "pose_back")
    assert held.agents == back.agents == [ROBOT] and held.step < back.step, rec.events
    # held for the freeze (in sim time, which a loaded realtime world may run behind)
    assert back.value is not None and back.value >= 0.5 * FROZEN_S
    assert all(ROBOT in s.stopped for s in rec.steps[held.step : back.step])
    assert any(ROBOT not in s.stopped for s in rec.steps[back.step :])
    # its radio was off meanwhile: the links it hears sent nothing
    stats = {tuple(st.link): st for st in rec.summary.link_stats or []}
    assert stats[(ROBOT, 1)].blocked >= back.step - held.step, stats[(ROBOT, 1)]
    # the robot moved by itself: the world's record of it follows the robot's poses, which
    # the world never integrates, from its start to its goal
    n = sc.index_of(ROBOT)
    first, last = rec.steps[0], rec.steps[len(rec.steps) - 1]
    a = sc.agent(ROBOT)
    assert (first.x[n], first.y[n]) == pytest.approx(a.start, abs=0.05)
    assert (last.x[n], last.y[n]) == pytest.approx(a.goal, abs=sc.run.goal_tolerance + 0.01)
    # the safety checks covered it: its pairs' c is in every step's minimum
    assert rec.summary.min_c_agents is not None and rec.summary.min_c_agents > 0
    # the Foxglove scene shows it, labelled as a real robot
    with open(out, "rb") as f:
        scene = b"".join(m.data for _, _, m in make_reader(f).iter_messages(["/fleet/scene"]))
    assert f"{ROBOT} (external)".encode() in scene


@pytest.mark.timeout(300)
def test_a_stand_in_robot_joins_a_secure_run_with_its_agents_credentials(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    """--secure: the robot uses agent 4's credentials (fleet keys), over TLS; the world's
    access control lets it publish its pose and hear its commands, and the world takes its
    poses by their origin tags: the run is whole and nothing is malformed."""
    keys = tmp_path / "keys"
    made = procs.fleet("fleet keys", "keys", HIL, "--out", keys, "--run-id", run_id)
    assert made.wait(60) == 0, made.output()
    port = free_tcp_port()
    out = tmp_path / "secure.mcap"
    up = procs.fleet(
        "fleet up", "up", HIL, "--out", out, "--run-id", run_id, "--port", str(port),
        "--secure", keys,
    )  # fmt: skip
    robot = procs.fleet(
        "fleet robot", "robot", HIL, "--id", str(ROBOT), "--run-id", run_id,
        "--mode", "client", "--connect", f"tls/127.0.0.1:{port}", "--secure", keys,
    )  # fmt: skip
    rc, rc_robot = up.wait(RUN_DEADLINE_S), robot.wait(60)
    output = f"{up.output()}\n{robot.output()}"
    assert (rc, rc_robot) == (0, 0), output
    rec = try_read(out)
    assert rec is not None and rec.complete and rec.summary is not None, output
    assert {e.agents[0] for e in events(rec, "goal_reached")} == {1, 2, 3, 4}, output
    assert rec.summary.malformed is not None and rec.summary.malformed["world"] == 0
    assert events(rec, "pose_lost") == [], output
