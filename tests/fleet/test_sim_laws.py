"""``fleet sim`` with laws other than the paper's: a user law, one per agent, one that raises."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest

from agent.law import FAILED
from fleet.core.config import dumps_toml, parse_scenario
from fleet.core.errors import ConfigError
from fleet.core.wire import Summary
from fleet.record import viewer_sinks
from fleet.record.keeping import KeepingRecorder
from fleet.record.reader import read_record
from fleet.sim import choose_engine, run_sim

ROOT = Path(__file__).resolve().parents[2]
LAWS = ROOT / "tests" / "system"
EXAMPLE = "examples.controllers.gotogoal:GoToGoal"


def paper_doc() -> dict[str, Any]:
    return tomllib.loads((ROOT / "configs" / "paper.toml").read_text(encoding="utf-8"))


def test_the_example_law_reaches_every_goal_in_the_paper_scenario(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(ROOT)
    doc = paper_doc()
    doc["controller"]["law"] = EXAMPLE
    sc = parse_scenario(doc)
    assert choose_engine(sc) == "scalar"  # the fast engine runs the built-in laws only
    res = run_sim(sc)
    assert res.ok, res.final_errors
    paper = run_sim(parse_scenario(paper_doc()))
    # another law, another run (the slowest agent, the leader, arrives at the same step: its
    # speed is k tanh(distance) under both)
    assert res.monitor.min_c_agents != paper.monitor.min_c_agents


def test_one_agent_may_run_its_own_law(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.syspath_prepend(str(LAWS))
    doc = paper_doc()
    doc["agents"][3]["law"] = "laws:RaisesLate"
    sc = parse_scenario(doc)
    out = tmp_path / "mixed.mcap"
    with KeepingRecorder(out, sc, mode="sim", sinks=viewer_sinks(sc)) as rec:
        res = run_sim(sc, rec)
        rec.finish(Summary(steps=rec.steps, reason=res.reason))
    data = read_record(out)
    n4 = data.ids.index(4)
    # agent 4 drove straight at k until t = 1 s, then its law raised: stopped for good
    (ev,) = [e for e in data.events if e.kind == "controller_error"]
    assert (ev.step, ev.agents) == (100, [4]) and "ZeroDivisionError" in ev.detail
    assert all(s.cmd[n4][:2] == (1.0, 0.0) for s in data.steps[:100])
    assert all(tuple(s.cmd[n4]) == FAILED for s in data.steps[100:])
    assert data.steps[100].errors == [(4, "ZeroDivisionError: a bug in the user's law")]
    assert all(s.errors == [] for s in data.steps[101:])
    # the others ran the paper's law on: the run went on to its horizon without agent 4
    assert len(data.steps) == sc.steps + 1
    n2 = data.ids.index(2)
    assert abs(data.steps[-1].x[n2] - sc.agent(2).goal[0]) < 0.05


@pytest.mark.parametrize(
    ("where", "law", "path"),
    [
        ("controller", "nosuchmodule_xyz:Law", "controller.law"),
        ("agent", "laws:NotALaw", "agents[1].law"),
        ("controller", "not-a-law", "controller.law"),
    ],
)
def test_a_bad_law_is_bad_input_naming_the_field(
    where: str, law: str, path: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    doc = paper_doc()
    if where == "controller":
        doc["controller"]["law"] = law
    else:
        doc["agents"][1]["law"] = law
    sc = parse_scenario(doc)
    monkeypatch.syspath_prepend(str(LAWS))
    with pytest.raises(ConfigError) as info:
        run_sim(sc)
    assert [p for p, _ in info.value.problems] == [path]
    # and through the command line: exit 2, the field named, no traceback, no record
    cfg = tmp_path / "bad.toml"
    cfg.write_text(dumps_toml(doc), encoding="utf-8")
    out = tmp_path / "bad.mcap"
    res = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "sim", str(cfg), "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={"PYTHONPATH": str(LAWS), "PATH": "/usr/bin:/bin"},
        check=False,
    )
    assert res.returncode == 2, res.stderr
    assert path in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()


def crowd(law: str, **safe: bool) -> Any:
    doc = tomllib.loads((ROOT / "configs" / "crowd.toml").read_text(encoding="utf-8"))
    doc["controller"]["law"] = law
    doc["controller"]["safe"] = safe
    return run_sim(parse_scenario(doc))


def test_in_the_crowd_the_paper_law_collides_and_the_safe_law_escapes() -> None:
    paper = crowd("paper")
    # the leader avoids no one and drives into two followers that hear it
    assert paper.monitor.violation_pairs == {"mutual": 0, "one_way": 2, "unheard": 0}
    safe = crowd("safe")
    assert safe.ok and safe.monitor.counts["violation"] == 0
    assert crowd("cbf_qp").monitor.counts["violation"] == 0
    # each part can be switched off: without the escape, the leader's collisions are back
    assert crowd("safe", escape=False).monitor.violation_pairs["one_way"] == 2


def test_the_safe_law_with_every_part_off_is_the_paper_law() -> None:
    off = crowd("safe", escape=False, clamp=False, stall=False)
    paper = crowd("paper")
    assert off.steps == paper.steps and off.final_errors == paper.final_errors
    assert off.monitor.min_c_agents == paper.monitor.min_c_agents


def test_an_unknown_option_of_the_safe_law_names_its_field() -> None:
    doc = paper_doc()
    doc["controller"]["safe"] = {"gama": 0.2}
    with pytest.raises(ConfigError) as err:
        parse_scenario(doc)
    assert [p for p, _ in err.value.problems] == ["controller.safe.gama"]


def test_a_batched_law_is_called_once_a_step_and_makes_steps_commands(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A law with a batched step (agent.law.BATCH_METHOD): the scalar engine calls it once a
    step for all its agents, not step per agent, and it makes the commands step makes for the
    same inputs, bit for bit; the run is the per-agent law's."""
    from examples.controllers import gotogoal

    monkeypatch.chdir(ROOT)
    doc = paper_doc()
    doc["controller"]["law"] = EXAMPLE
    doc["run"]["horizon"] = 20.0
    sc = parse_scenario(doc)
    calls: list[int] = []
    steps: list[int] = []
    many = gotogoal.GoToGoal.step_many.__func__  # type: ignore[attr-defined]
    one = gotogoal.GoToGoal.step

    def counted_many(cls: Any, laws: Any, t: float, *rest: Any) -> Any:
        calls.append(len(laws))
        out = many(cls, laws, t, *rest)
        x, y, theta, near = rest
        for m, w in enumerate(laws):
            c = one(w, t, float(x[m]), float(y[m]), float(theta[m]), near[m])
            assert out[m] == c  # bit for bit: fleet up's agents call step
        return out

    def counted_one(self: Any, *args: Any) -> Any:
        steps.append(1)
        return one(self, *args)

    monkeypatch.setattr(gotogoal.GoToGoal, "step_many", classmethod(counted_many))
    monkeypatch.setattr(gotogoal.GoToGoal, "step", counted_one)
    batched = run_sim(sc)
    assert len(calls) == batched.steps and set(calls) == {len(sc.agents)}
    assert steps == []  # the engine never called step (the check above calls the original)
    monkeypatch.delattr(gotogoal.GoToGoal, "step_many")
    steps.clear()
    alone = run_sim(sc)
    assert len(steps) == alone.steps * len(sc.agents)
    assert (batched.steps, batched.reason, batched.ok) == (alone.steps, alone.reason, alone.ok)
    assert batched.final_errors == alone.final_errors


def test_a_batched_law_that_raises_stops_its_agents_for_good(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from examples.controllers import gotogoal

    monkeypatch.chdir(ROOT)
    doc = paper_doc()
    doc["controller"]["law"] = EXAMPLE
    doc["agents"][0]["law"] = "paper"
    doc["run"]["horizon"] = 2.0
    sc = parse_scenario(doc)
    many = gotogoal.GoToGoal.__dict__["step_many"].__func__

    def broken(cls: Any, laws: Any, t: float, *rest: Any) -> Any:
        if t >= 1.0:
            raise RuntimeError("the batch broke")
        return many(cls, laws, t, *rest)

    monkeypatch.setattr(gotogoal.GoToGoal, "step_many", classmethod(broken))
    res = run_sim(sc)
    # the three agents of the batch stop at t = 1 s, each with the batch's error; agent 1
    # (the paper's law) goes on
    assert res.monitor.counts["controller_error"] == 3
