"""An agent's plan: its part of a validated scenario, and the light process that runs from it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest

from agent.lbf import PaperLaw
from agent.node import main_plan
from agent.params import paper_params
from agent.plan import PLAN_VERSION, AgentPlan, load_plan, plan_for, write_plan
from fleet.core.config import load_scenario
from fleet.core.errors import BadInputError

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"


@pytest.mark.parametrize("agent_id", [1, 2, 3, 4])
def test_a_plan_holds_what_the_scenario_says_of_its_agent(agent_id: int) -> None:
    sc = load_scenario(PAPER)
    plan = plan_for(sc, agent_id)
    net = sc.network
    assert plan.id == agent_id and plan.run_name == sc.run.name and plan.dt == sc.run.dt
    assert plan.hears == list(sc.hears(agent_id))
    assert plan.controller == paper_params(sc, agent_id)
    assert (plan.clock, plan.control_rate, plan.command_timeout) == (
        net.clock,
        net.control_rate,
        net.command_timeout,
    )
    assert (plan.neighbour_timeout, plan.stale_after, plan.ready_timeout, plan.lease_ms) == (
        net.neighbour_timeout,
        net.stale_after,
        net.ready_timeout,
        net.lease_ms,
    )


def test_a_plan_round_trips_and_drives_the_same_controller(tmp_path: Path) -> None:
    sc = load_scenario(PAPER)
    plan = plan_for(sc, 4)
    write_plan(plan, tmp_path / "p.json")
    back = load_plan(tmp_path / "p.json")
    assert back == plan
    a, b = PaperLaw(plan.controller), PaperLaw(back.controller)
    nbrs = {1: (-1.0, 0.5), 2: (-2.0, -2.5), 3: (-2.5, 2.0)}
    for k in range(50):
        assert a.step(k * 0.01, 0.1, 0.2, 0.3, nbrs) == b.step(k * 0.01, 0.1, 0.2, 0.3, nbrs)


def test_an_unknown_agent_has_no_plan() -> None:
    with pytest.raises(BadInputError, match="9"):
        plan_for(load_scenario(PAPER), 9)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (None, "cannot read"),
        (b"not json", "not an agent plan"),
        (b"{}", "not an agent plan"),
        (b'{"id": 1, "typo": 2}', "not an agent plan"),
    ],
)
def test_a_bad_plan_file_is_bad_input_naming_it(
    tmp_path: Path, content: bytes | None, why: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "plan.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(BadInputError, match=why):
        load_plan(path)
    assert main_plan(["--plan", str(path)]) == 2
    err = capsys.readouterr().err
    assert "--plan" in err and str(path) in err and "Traceback" not in err


def test_a_plan_of_another_version_is_refused(tmp_path: Path) -> None:
    doc = json.loads(msgspec.json.encode(plan_for(load_scenario(PAPER), 1)))
    doc["version"] = PLAN_VERSION + 1
    (tmp_path / "p.json").write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(BadInputError, match="version"):
        load_plan(tmp_path / "p.json")


def test_an_agent_from_a_plan_never_loads_the_scenario_models() -> None:
    """What makes the plan worth having: the agent process skips pydantic and the config's
    models (about 16 MB of memory and a tenth of a second of CPU per process), and numpy
    (about 12 MB: only fleet sim's batched laws use it)."""
    code = (
        "import sys, agent.node, agent.plan\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pydantic', 'numpy')"
        " or m == 'fleet.core.config'))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_the_plan_struct_refuses_unknown_fields() -> None:
    assert AgentPlan.__struct_config__.forbid_unknown_fields
