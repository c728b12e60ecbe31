"""A law other than the paper's through ``fleet up``: the lockstep record is still sim's."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Callable
from pathlib import Path

import pytest
from syshelp import CONFIGS, FLEET, PAPER, Procs, assert_same_run, events, log_tails, try_read

from fleet.core.config import dumps_toml
from fleet.record.reader import RecordData

LAWS = Path(__file__).resolve().parent
RUN_DEADLINE_S = 150.0


def config(tmp_path: Path, name: str, controller_law: str | None, agent4_law: str | None) -> Path:
    base = CONFIGS / "crowd.toml" if name.startswith("crowd") else PAPER
    doc = tomllib.loads(base.read_text(encoding="utf-8"))
    if controller_law:
        doc["controller"]["law"] = controller_law
    if agent4_law:
        doc["agents"][3]["law"] = agent4_law
    if agent4_law:
        doc["run"]["horizon"] = 3.0  # agent 4 never arrives: no need to wait for 60 s
    p = tmp_path / f"{name}.toml"
    p.write_text(dumps_toml(doc), encoding="utf-8")
    return p


@pytest.mark.timeout(240)
@pytest.mark.parametrize(
    ("name", "law", "agent4", "rc"),
    [
        ("example", "examples.controllers.gotogoal:GoToGoal", None, 0),
        ("raising", None, "laws:RaisesLate", 1),
        # the crowd where the paper's law collides: safe's escape, stall recovery and clamp
        # all act in it (status bits), and the CBF-QP's solver runs
        ("crowd-safe", "safe", None, 0),
        ("crowd-cbf", "cbf_qp", None, 0),
    ],
)
def test_a_user_law_in_up_equals_sim(
    name: str,
    law: str | None,
    agent4: str | None,
    rc: int,
    tmp_path: Path,
    procs: Procs,
    run_id: str,
    sim_record: Callable[[Path], RecordData],
) -> None:
    cfg = config(tmp_path, name, law, agent4)
    out = tmp_path / "up.mcap"
    logs = tmp_path / "logs"
    # the laws of this folder are importable by the agent processes through PYTHONPATH, and
    # the example by the current directory (the repository root), as a user's would be
    env = {"PYTHONPATH": os.pathsep.join([str(LAWS), os.environ.get("PYTHONPATH", "")])}
    up = procs.start(
        "fleet up",
        [
            *FLEET,
            "up",
            str(cfg),
            "--out",
            str(out),
            "--run-id",
            run_id,
            "--logs",
            str(logs),
            "--quiet",
        ],
        env=env,
    )
    got = up.wait(RUN_DEADLINE_S)
    assert got == rc, f"fleet up exited {got}\n{up.output()}\n{log_tails(logs)}"
    rec = try_read(out)
    assert rec is not None and rec.complete
    before = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = env["PYTHONPATH"]  # for the sim_record subprocess, too
    try:
        sim = sim_record(cfg)
    finally:
        if before is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = before
    assert_same_run(rec, sim)
    if agent4:
        (ev,) = events(rec, "controller_error")
        assert (ev.step, ev.agents) == (100, [4]), ev
        assert [(e.step, e.agents) for e in events(sim, "controller_error")] == [(100, [4])]
        assert "ZeroDivisionError" in ev.detail
        assert "the control law raised" in (logs / "agent-4.log").read_text()
    else:
        assert events(rec, "controller_error") == []
    if name.startswith("crowd"):
        assert events(rec, "violation") == []  # the paper's law has two here
        bits = 0
        for st in rec.steps:
            for c in st.cmd:
                bits |= int(c[4])
        want = (512 | 1024 | 2048) if law == "safe" else 128  # the parts that acted
        assert bits & want == want, f"status bits {bits:#x}"
