"""The law interface (agent/law.py): loading laws, their output, their failures."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from agent.law import (
    CONTROLLER_ERROR,
    FAILED,
    LawError,
    LawRunner,
    LawSpec,
    Neighbour,
    as_command,
    law_class,
    load_law,
)
from agent.lbf import PaperLaw
from agent.params import law_spec, paper_params
from fleet.core.config import parse_scenario
from fleet.core.control import Command

ROOT = Path(__file__).resolve().parents[2]
LAWS = ROOT / "tests" / "system"
EXAMPLE = "examples.controllers.gotogoal:GoToGoal"


def paper_spec(agent: int = 4) -> LawSpec:
    sc = parse_scenario(tomllib.loads((ROOT / "configs" / "paper.toml").read_text()))
    return law_spec(sc, agent)


def test_the_paper_law_behind_the_interface_makes_the_same_command() -> None:
    sc = parse_scenario(tomllib.loads((ROOT / "configs" / "paper.toml").read_text()))
    direct = PaperLaw(paper_params(sc, 4))
    law = load_law("paper", law_spec(sc, 4))
    nbrs = [Neighbour(1, -4.0, -1.0, 0.0), Neighbour(2, -2.0, 3.0, 0.02)]
    for t in (0.0, 0.01, 0.02):
        want = direct.step(t, -2.0, -4.0, 1.0, {1: (-4.0, -1.0), 2: (-2.0, 3.0)})
        assert law.step(t, -2.0, -4.0, 1.0, nbrs) == want


def test_a_module_law_loads(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(ROOT)  # a module of the current directory
    cls = law_class(EXAMPLE)
    c = as_command(cls(paper_spec()).step(0.0, -2.0, -4.0, 1.0, []))
    assert c.u > 0.0 and math.isfinite(c.omega)


@pytest.mark.parametrize(
    ("law", "fragment"),
    [
        ("nosuchmodule_xyz:Law", "cannot import module 'nosuchmodule_xyz': ModuleNotFoundError"),
        ("math:NoSuchThing", "module 'math' has no 'NoSuchThing'"),
        ("math:pi", "is not a controller class"),
        ("laws:NotALaw", "is not a controller class"),
        ("safe_and_sound", "unknown law 'safe_and_sound'"),
    ],
)
def test_a_law_that_cannot_be_used_says_why(
    law: str, fragment: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(LAWS))
    with pytest.raises(LawError) as info:
        law_class(law)
    assert fragment in str(info.value)
    assert info.value.exit_code == 2


def test_a_law_that_fails_to_build_is_bad_input(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(LAWS))
    with pytest.raises(LawError, match="could not be built: RuntimeError: no config for me"):
        LawRunner("laws:RaisesAtBuild", paper_spec())


def test_an_installed_package_registers_a_law_by_entry_point(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A real distribution on the path (its dist-info found by importlib.metadata), declaring
    an entry point of the group fleet.controllers."""
    (tmp_path / "mylaws.py").write_text(
        "class Mine:\n"
        "    def __init__(self, spec):\n"
        "        self.k = spec.params.k\n"
        "    def step(self, t, x, y, theta, neighbours):\n"
        "        return (self.k, 0.5)\n"
    )
    info = tmp_path / "mylaws-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: mylaws\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[fleet.controllers]\nmine = mylaws:Mine\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    d = LawRunner("mine", paper_spec())
    c, err = d.step(0.0, 0.0, 0.0, 0.0, {}, [])
    assert err is None and (c.u, c.omega) == (1.0, 0.5)
    with pytest.raises(LawError, match=r"installed: .*mine"):
        law_class("yours")


def test_a_law_that_raises_stops_its_agent_for_good(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(LAWS))
    d = LawRunner("laws:RaisesLate", paper_spec())
    assert d.step(0.5, 0.0, 0.0, 0.0, {}, []) == (Command(1.0, 0.0, 0.0, 0.0, 0), None)
    c, err = d.step(1.0, 0.0, 0.0, 0.0, {}, [])
    assert c == FAILED and c.status == CONTROLLER_ERROR
    assert err == "ZeroDivisionError: a bug in the user's law"
    # from now on: stopped, and the error is not reported again
    assert d.step(1.01, 0.0, 0.0, 0.0, {}, []) == (FAILED, None)


@pytest.mark.parametrize(
    "out", [None, (1.0,), (1.0, 2.0, 3.0), "ab", (math.nan, 0.0), (0.0, math.inf), ("a", "b")]
)
def test_a_law_returning_garbage_fails_like_a_law_that_raises(out: object) -> None:
    with pytest.raises((ValueError, TypeError)):
        as_command(out)


def test_neighbours_reach_a_law_with_their_ages_in_seconds(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[list[Neighbour]] = []

    class Spy:
        def __init__(self, spec: LawSpec) -> None:
            pass

        def step(
            self, t: float, x: float, y: float, theta: float, neighbours: list[Neighbour]
        ) -> tuple[float, float]:
            seen.append(list(neighbours))
            return 0.0, 0.0

    import agent.law as law_module

    monkeypatch.setattr(law_module, "law_class", lambda law: Spy)
    d = LawRunner("spy", paper_spec())
    d.step(1.0, 0.0, 0.0, 0.0, {1: (1.0, 2.0), 3: (3.0, 4.0)}, [0, 7])
    assert seen == [[Neighbour(1, 1.0, 2.0, 0.0), Neighbour(3, 3.0, 4.0, 0.07)]]


#: a law as the README's "Bring your own controller" showed it before the interface was named
#: agent.law (its imports, its spec's name), verbatim
OLD_README_LAW = """
from collections.abc import Sequence
from agent.controller import ControllerSpec, Neighbour
from fleet.core.control import Command


class MyLaw:
    def __init__(self, spec: ControllerSpec) -> None:
        self.gx, self.gy = spec.params.goal

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command | tuple[float, float]:
        return 1.0, 0.0
"""


def test_a_law_written_against_the_old_names_loads_and_runs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from fleet.sim import run_sim

    (tmp_path / "oldlaw.py").write_text(OLD_README_LAW)
    monkeypatch.syspath_prepend(str(tmp_path))
    d = LawRunner("oldlaw:MyLaw", paper_spec())
    assert d.step(0.0, 0.0, 0.0, 0.0, {1: (1.0, 2.0)}, [0]) == (
        Command(1.0, 0.0, 0.0, 0.0, 0),
        None,
    )
    doc = tomllib.loads((ROOT / "configs" / "paper.toml").read_text())
    doc["controller"]["law"] = "oldlaw:MyLaw"
    doc["run"]["horizon"] = 0.5
    res = run_sim(parse_scenario(doc))
    assert res.steps == 51 and res.monitor.counts.get("controller_error", 0) == 0
