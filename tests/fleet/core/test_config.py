"""Scenario validation: every bad input names its field path and value (fleet.core.config).

Each case starts from configs/paper.toml, mutates the decoded document, writes it
back as TOML text with :func:`fleet.core.config.dumps_toml` and loads it with ``loads_scenario``, so
the TOML decoder is part of every test (``nan``, ``inf``, ``true`` are TOML
literals here, not Python objects passed around the parser).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.core.config import (
    Scenario,
    _toml,
    dumps_toml,
    feasibility_problems,
    load_scenario,
    loads_scenario,
    scenario_warnings,
    warning_problems,
)
from fleet.core.errors import BadInputError, ConfigError, InfeasibleScenarioError

ROOT = Path(__file__).resolve().parents[3]
PAPER = ROOT / "configs" / "paper.toml"
PAPER_TEXT = PAPER.read_text(encoding="utf-8")

Doc = dict[str, Any]


# --- a tiny TOML writer (enough for scenario files) -------------------------------


def paper_doc() -> Doc:
    return tomllib.loads(PAPER_TEXT)


def mutated(change: Callable[[Doc], object]) -> str:
    """The paper scenario as TOML text after ``change`` edits its decoded document."""
    doc = paper_doc()
    change(doc)
    return dumps_toml(doc)


def config_error(text: str, *, feasible: bool = True) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        loads_scenario(text, source="case.toml", feasible=feasible)
    return info.value


def setting(section: str, key: str, value: Any, index: int | None = None) -> Callable[[Doc], None]:
    def change(doc: Doc) -> None:
        table = doc[section] if index is None else doc[section][index]
        table[key] = value

    return change


def removing(section: str | None, key: str, index: int | None = None) -> Callable[[Doc], None]:
    def change(doc: Doc) -> None:
        table: Any = doc if section is None else doc[section]
        if index is not None:
            table = table[index]
        del table[key]

    return change


def follower_k(n: int, k: Any) -> Callable[[Doc], None]:
    return setting("agents", "k", k, n)


# --- the paper scenario and the writer ---------------------------------------------


def test_writer_round_trips_the_paper_config() -> None:
    doc = paper_doc()
    assert tomllib.loads(dumps_toml(doc)) == doc


def test_writer_writes_nan_inf_and_booleans_as_toml_literals() -> None:
    back = tomllib.loads(dumps_toml({"a": [math.nan, -math.inf], "b": True}))
    assert math.isnan(back["a"][0]) and back["a"][1] == -math.inf and back["b"] is True


def test_paper_config_is_valid_feasible_and_without_warnings() -> None:
    sc = load_scenario(PAPER)
    assert isinstance(sc, Scenario)
    assert sc.ids == (1, 2, 3, 4)
    assert sc.hears(4) == (1, 2, 3)
    assert sc.agent(1).role == "leader"
    assert sc.steps == 6000
    assert feasibility_problems(sc) == []
    assert scenario_warnings(sc) == []


def test_hears_all_means_every_other_agent() -> None:
    sc = loads_scenario(mutated(setting("agents", "hears", "all", 2)))
    assert sc.hears(3) == (1, 2, 4)


def test_integers_are_accepted_where_floats_are_expected() -> None:
    sc = loads_scenario(mutated(setting("agents", "start", [-2, -4], 3)))
    assert sc.agents[3].start == [-2.0, -4.0]


def test_unknown_agent_id_for_agent_lookup_names_the_flag() -> None:
    sc = load_scenario(PAPER)
    with pytest.raises(BadInputError, match=r"--id: no agent with id 9"):
        sc.agent(9)


# --- bad input: one problem, at the right path, showing the value ------------------

# (case id, change, field path, fragments the message must hold: the value first)
BAD_INPUT: list[tuple[str, Callable[[Doc], object], str, tuple[str, ...]]] = [
    # unknown keys
    ("unknown top-level key", lambda d: d.update(colour="red"), "colour", ('"red"', "unknown key")),
    ("unknown key in [run]", setting("run", "speed", 3.5), "run.speed", ("3.5", "unknown key")),
    ("unknown agent key", setting("agents", "kk", 2.0, 2), "agents[2].kk", ("2.0", "'k'")),
    ("python name of lambda", setting("agents", "lam", 4.0, 0), "agents[0].lam", ("'lambda'",)),
    # wrong types
    ("k is a string", follower_k(2, "fast"), "agents[2].k", ('"fast"', "number")),
    ("dt is a string", setting("run", "dt", "0.01"), "run.dt", ('"0.01"', "number")),
    ("seed is a float", setting("run", "seed", 1.5), "run.seed", ("1.5", "integer")),
    ("id is a float", setting("agents", "id", 2.0, 1), "agents[1].id", ("2.0", "integer")),
    (
        "proximity is an int",
        setting("agents", "proximity", 1, 0),
        "agents[0].proximity",
        ("(got 1)", "boolean"),
    ),
    ("start is a string", setting("agents", "start", "0,0", 0), "agents[0].start", ('"0,0"',)),
    ("run is not a table", lambda d: d.update(run=3), "run", ("(got 3)", "table")),
    ("agents is one table", lambda d: d.update(agents={"id": 1}), "agents", ("id = 1", "array")),
    ("role unknown", setting("agents", "role", "boss", 0), "agents[0].role", ('"boss"', "leader")),
    ("barrier unknown", setting("controller", "barrier", "exp"), "controller.barrier", ('"exp"',)),
    # out of range
    ("dt zero", setting("run", "dt", 0.0), "run.dt", ("(got 0.0)", "greater than 0")),
    ("dt above 1", setting("run", "dt", 2.5), "run.dt", ("2.5", "less than or equal to 1")),
    ("k negative", follower_k(2, -1.0), "agents[2].k", ("-1.0", "greater than 0")),
    ("R0 zero", setting("region", "R0", 0.0), "region.R0", ("(got 0.0)",)),
    ("delta below 1", setting("controller", "delta", 0.5), "controller.delta", ("0.5",)),
    ("lease too short", setting("network", "lease_ms", 5), "network.lease_ms", ("(got 5)", "100")),
    (
        "rejoin zero",
        setting("network", "rejoin_timeout", 0.0),
        "network.rejoin_timeout",
        ("(got 0.0)", "greater than 0"),
    ),
    (
        "rejoin a string",
        setting("network", "rejoin_timeout", "10"),
        "network.rejoin_timeout",
        ('"10"', "number"),
    ),
    (
        "rejoin within the lease",
        setting("network", "rejoin_timeout", 1.0),
        "network.rejoin_timeout",
        ("(got 1)", "longer than the lease", "lease_ms = 1000"),
    ),
    (
        "attenuate without path loss",
        lambda d: d.setdefault("links", {}).update(line_of_sight="attenuate"),
        "links.line_of_sight",
        ('"attenuate"', 'links.pathloss = "log_distance"', '(got links.pathloss = "none")'),
    ),
    (
        "line of sight unknown",
        lambda d: d.setdefault("links", {}).update(line_of_sight="wall"),
        "links.line_of_sight",
        ('"wall"', "'block'"),
    ),
    (
        "shadowing negative",
        lambda d: d.setdefault("links", {}).update(shadowing_db=-3.0),
        "links.shadowing_db",
        ("-3.0", "greater than or equal to 0"),
    ),
    (
        "duplicate above 1",
        lambda d: d.setdefault("links", {}).update(duplicate=1.5),
        "links.duplicate",
        ("1.5", "less than or equal to 1"),
    ),
    (
        "mac without a bit rate",
        lambda d: d.setdefault("links", {}).update(mac="csma"),
        "links.mac",
        ('"csma"', "links.bitrate = 0"),
    ),
    (
        "mac unknown",
        lambda d: d.setdefault("links", {}).update(mac="tdma", bitrate=1e6),
        "links.mac",
        ('"tdma"', "'aloha'"),
    ),
    (
        "bit error rate of 1",
        lambda d: d.setdefault("links", {}).update(ber=1.0),
        "links.ber",
        ("1.0", "less than 1"),
    ),
    (
        "queue of none",
        lambda d: d.setdefault("links", {}).update(queue=0),
        "links.queue",
        ("0", "greater than or equal to 1"),
    ),
    (
        "bit rate negative",
        lambda d: d.setdefault("links", {}).update(bitrate=-250e3),
        "links.bitrate",
        ("-250000.0", "greater than or equal to 0"),
    ),
    (
        "clock drift out of range",
        setting("agents", "clock_drift_ppm", 2e6, 2),
        "agents[2].clock_drift_ppm",
        ("2000000.0", "less than or equal to 100000"),
    ),
    ("id too large", setting("agents", "id", 70000, 3), "agents[3].id", ("(got 70000)",)),
    ("negative seed", setting("run", "seed", -1), "run.seed", ("(got -1)",)),
    ("bad run name", setting("run", "name", "a b"), "run.name", ('"a b"',)),
    (
        "obstacle radius",
        lambda d: d["obstacles"][0].update(radius=-0.2),
        "obstacles[0].radius",
        ("-0.2",),
    ),
    ("point of one number", setting("agents", "goal", [1.0], 1), "agents[1].goal", ("[1.0]", "2")),
    (
        "point of three",
        setting("agents", "goal", [1.0, 2.0, 3.0], 1),
        "agents[1].goal",
        ("[1.0, 2.0, 3.0]",),
    ),
    ("no agents", lambda d: d.update(agents=[]), "agents", ("[]",)),
    (
        "negative hears id",
        setting("agents", "hears", [1, -2], 3),
        "agents[3].hears[1]",
        ("(got -2)",),
    ),
    # NaN and infinity (TOML allows both)
    ("k nan", follower_k(2, math.nan), "agents[2].k", ("nan", "finite")),
    ("dt inf", setting("run", "dt", math.inf), "run.dt", ("inf", "finite")),
    ("horizon -inf", setting("run", "horizon", -math.inf), "run.horizon", ("-inf",)),
    ("start x nan", setting("agents", "start", [math.nan, 0.0], 0), "agents[0].start[0]", ("nan",)),
    ("heading inf", setting("agents", "heading", math.inf, 0), "agents[0].heading", ("inf",)),
    ("R0 nan", setting("region", "R0", math.nan), "region.R0", ("nan",)),
    # booleans are not numbers
    ("k true", follower_k(2, True), "agents[2].k", ("true", "boolean")),
    ("seed true", setting("run", "seed", True), "run.seed", ("true", "boolean")),
    ("id false", setting("agents", "id", False, 1), "agents[1].id", ("false", "boolean")),
    (
        "hears a boolean id",
        setting("agents", "hears", [True], 1),
        "agents[1].hears[0]",
        ("true", "boolean"),
    ),
    ("centre of booleans", setting("region", "center", [True, 0.0]), "region.center[0]", ("true",)),
    # missing required keys
    ("k missing", removing("agents", "k", 2), "agents[2].k", ("required key is missing",)),
    ("goal missing", removing("agents", "goal", 0), "agents[0].goal", ("missing",)),
    ("region missing", removing(None, "region"), "region", ("missing",)),
    ("R0 missing", removing("region", "R0"), "region.R0", ("missing",)),
    ("agents missing", removing(None, "agents"), "agents", ("missing",)),
    # hears: a list of ids or "all", one message whatever the branch
    (
        "hears a word",
        setting("agents", "hears", "some", 1),
        "agents[1].hears",
        ('"some"', '"all"', "list of agent ids"),
    ),
    ("hears a number", setting("agents", "hears", 1, 1), "agents[1].hears", ("(got 1)", '"all"')),
    ("hears ALL", setting("agents", "hears", "ALL", 1), "agents[1].hears", ('"ALL"',)),
    (
        "hears a word in the list",
        setting("agents", "hears", [1, "two"], 2),
        "agents[2].hears[1]",
        ('"two"', "integer"),
    ),
    # references between agents
    (
        "duplicate id",
        lambda d: d["agents"][3].update(id=2, hears=[1]),
        "agents[3].id",
        ("duplicate id 2", "agents[1].id"),
    ),
    (
        "hears a missing agent",
        setting("agents", "hears", [1, 9], 2),
        "agents[2].hears[1]",
        ("no agent with id 9", "[1, 2, 3, 4]"),
    ),
    (
        "hears itself",
        setting("agents", "hears", [1, 2], 1),
        "agents[1].hears[1]",
        ("cannot hear itself", "2"),
    ),
    (
        "hears an id twice",
        setting("agents", "hears", [1, 1], 1),
        "agents[1].hears",
        ("twice", "[1, 1]"),
    ),
    ("no leader", setting("agents", "role", "follower", 0), "agents", ("leader", "found 0")),
    (
        "two leaders",
        setting("agents", "role", "leader", 2),
        "agents[2].role",
        ('"leader"', "agents[0]"),
    ),
]


@pytest.mark.parametrize(
    ("change", "path", "fragments"),
    [pytest.param(c, p, f, id=name) for name, c, p, f in BAD_INPUT],
)
def test_bad_input_names_the_field_path_and_value(
    change: Callable[[Doc], object], path: str, fragments: tuple[str, ...]
) -> None:
    err = config_error(mutated(change))
    assert not isinstance(err, InfeasibleScenarioError)
    assert err.exit_code == 2
    assert [p for p, _ in err.problems] == [path], err.problems
    message = err.problems[0][1]
    for fragment in fragments:
        assert fragment in message
    # the exception text (what the CLI prints) carries source, path and message
    assert f"case.toml: {path}: {message}" in str(err).splitlines()


def test_several_problems_are_reported_together_in_file_order() -> None:
    def change(doc: Doc) -> None:
        doc["run"]["dt"] = -0.1
        doc["agents"][1]["k"] = "x"
        doc["agents"][3]["lambda"] = math.nan

    err = config_error(mutated(change))
    assert [p for p, _ in err.problems] == ["run.dt", "agents[1].k", "agents[3].lambda"]
    assert len(str(err).splitlines()) == 3


def test_a_bad_hears_list_gives_one_problem_per_bad_element_not_per_union_branch() -> None:
    err = config_error(mutated(setting("agents", "hears", ["x", 1, "y"], 3)))
    assert [p for p, _ in err.problems] == ["agents[3].hears[0]", "agents[3].hears[2]"]
    assert all("'all'" not in msg for _, msg in err.problems)


def test_unknown_top_level_key_lists_the_sections() -> None:
    err = config_error(mutated(lambda d: d.update(zzz=1)))
    assert "run, controller, region, obstacles, agents" in err.problems[0][1]


def test_long_values_are_shortened() -> None:
    err = config_error(mutated(setting("agents", "hears", "x" * 500, 1)))
    assert err.problems[0][1].count("x") < 100


# --- TOML and file errors ------------------------------------------------------------


def test_invalid_toml_reports_line_and_column() -> None:
    lines = PAPER_TEXT.splitlines()
    n = next(i for i, line in enumerate(lines) if line.startswith("dt ="))
    lines[n] = "dt = = 0.01"
    err = config_error("\n".join(lines))
    assert len(err.problems) == 1
    path, message = err.problems[0]
    assert path == ""
    assert "not valid TOML" in message
    assert f"line {n + 1}, column 6" in message


def test_duplicate_toml_key_is_invalid_toml() -> None:
    err = config_error(PAPER_TEXT.replace("seed = 0\n", "seed = 0\nseed = 1\n"))
    assert "not valid TOML" in err.problems[0][1]


def test_deeply_nested_toml_is_a_config_error_not_a_recursion_error() -> None:
    err = config_error("x = " + "[" * 5000 + "]" * 5000)
    assert "not valid TOML" in err.problems[0][1]


def test_missing_file_is_bad_input_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(BadInputError) as info:
        load_scenario(path)
    assert info.value.exit_code == 2
    assert "no such file" in str(info.value)
    assert str(path) in str(info.value)


def test_a_directory_is_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="cannot read"):
        load_scenario(tmp_path)


def test_non_utf8_file_is_bad_input(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(PAPER_TEXT.replace("paper", "pap\xe9r").encode("latin-1"))
    with pytest.raises(BadInputError, match="cannot read"):
        load_scenario(path)


def test_load_scenario_reads_a_file_and_names_it_in_errors(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(mutated(follower_k(2, -3.0)), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.source == str(path)
    assert str(info.value).startswith(f"{path}: agents[2].k: ")


# --- feasibility -----------------------------------------------------------------------

# paper: O is centred at (-3, 0) with R0 = 6; every radius is 0.2; the obstacle is at
# (-3, -1) with radius 0.2. So a centre must stay < 5.8 from (-3, 0).
INFEASIBLE: list[tuple[str, Callable[[Doc], object], str, tuple[str, ...]]] = [
    (
        "start outside O",
        setting("agents", "start", [4.0, 0.0], 1),
        "agents[1].start",
        ("[4.0, 0.0]", "outside the disc O", "5.8"),
    ),
    (
        "goal outside O",
        setting("agents", "goal", [-3.0, -7.0], 2),
        "agents[2].goal",
        ("[-3.0, -7.0]", "outside the disc O"),
    ),
    (
        "body crosses the edge of O",
        setting("agents", "start", [2.9, 0.0], 0),
        "agents[0].start",
        ("[2.9, 0.0]", "outside"),
    ),
    (
        "starts overlap",
        setting("agents", "start", [-2.1, -2.1], 3),
        "agents[3].start",
        ("[-2.1, -2.1]", "overlaps the start", "agents[2]"),
    ),
    (
        "goal inside the obstacle",
        setting("agents", "goal", [-3.0, -1.0], 3),
        "agents[3].goal",
        ("[-3.0, -1.0]", "inside obstacles[0]"),
    ),
    (
        "goal touching the obstacle",
        setting("agents", "goal", [-3.0, -0.65], 1),
        "agents[1].goal",
        ("[-3.0, -0.65]", "obstacles[0]"),
    ),
    (
        "start on the obstacle",
        setting("agents", "start", [-3.1, -1.0], 0),
        "agents[0].start",
        ("obstacles[0]",),
    ),
    (
        "goals overlap",
        setting("agents", "goal", [-4.0, -2.75], 3),
        "agents[3].goal",
        ("[-4.0, -2.75]", "overlaps the goal", "agents[1]"),
    ),
]


@pytest.mark.parametrize(
    ("change", "path", "fragments"),
    [pytest.param(c, p, f, id=name) for name, c, p, f in INFEASIBLE],
)
def test_infeasible_scenario_is_refused_with_the_reason(
    change: Callable[[Doc], object], path: str, fragments: tuple[str, ...]
) -> None:
    text = mutated(change)
    sc = loads_scenario(text, feasible=False)  # it validates ...
    problems = feasibility_problems(sc)
    assert [p for p, _ in problems] == [path], problems
    for fragment in fragments:
        assert fragment in problems[0][1]
    err = config_error(text)  # ... but is refused
    assert isinstance(err, InfeasibleScenarioError)
    assert err.exit_code == 2
    assert err.problems == problems


def test_just_inside_the_disc_and_just_clear_of_the_obstacle_is_feasible() -> None:
    def change(doc: Doc) -> None:
        doc["agents"][0]["start"] = [2.79, 0.0]  # 5.79 < 5.8 from the centre
        doc["agents"][1]["goal"] = [-3.0, -0.59]  # 0.41 > 0.4 from the obstacle

    assert feasibility_problems(loads_scenario(mutated(change))) == []


def test_distinct_overlaps_are_all_listed() -> None:
    def change(doc: Doc) -> None:
        doc["agents"][1]["start"] = [10.0, 0.0]
        doc["agents"][3]["goal"] = doc["agents"][2]["goal"]

    err = config_error(mutated(change))
    assert [p for p, _ in err.problems] == ["agents[1].start", "agents[3].goal"]


def plain_feasibility_problems(sc: Scenario) -> list[tuple[str, str]]:
    """feasibility_problems as it was written before its grid: every pair, in plain loops (the
    reference the grid must match, problem for problem and in order)."""
    problems: list[tuple[str, str]] = []
    c0, R0 = sc.region.center, sc.region.R0
    for n, a in enumerate(sc.agents):
        for key, p in (("start", a.start), ("goal", a.goal)):
            if key == "goal" and not a.proximity:
                continue
            d = math.dist(p, c0)
            if d >= R0 - a.radius:
                problems.append(
                    (
                        f"agents[{n}].{key}",
                        f"{_toml(p)} is outside the disc O: distance {d:.6g} from the centre "
                        f"{_toml(c0)}, must be < R0 - radius = {R0 - a.radius:.6g}",
                    )
                )
        for m, ob in enumerate(sc.obstacles):
            for key, p in (("start", a.start), ("goal", a.goal)):
                d = math.dist(p, ob.center)
                if d <= a.radius + ob.radius:
                    where = "inside" if d < ob.radius else "overlapping"
                    problems.append(
                        (
                            f"agents[{n}].{key}",
                            f"{_toml(p)} is {where} obstacles[{m}] at {_toml(ob.center)}: "
                            f"distance {d:.6g} <= radius sum {a.radius + ob.radius:.6g}",
                        )
                    )
    for n, a in enumerate(sc.agents):
        for m in range(n + 1, len(sc.agents)):
            b = sc.agents[m]
            dmin = a.radius + b.radius
            for key in ("start", "goal"):
                pa, pb = getattr(a, key), getattr(b, key)
                d = math.dist(pa, pb)
                if d <= dmin:
                    problems.append(
                        (
                            f"agents[{m}].{key}",
                            f"{_toml(pb)} (agent {b.id}) overlaps the {key} {_toml(pa)} of "
                            f"agents[{n}] (agent {a.id}): distance {d:.6g} "
                            f"<= radius sum {dmin:.6g}",
                        )
                    )
    return problems


#: a coordinate on a coarse lattice (exact touches, d == r_i + r_j, are common) or anywhere
COORD = st.one_of(
    st.integers(-12, 12).map(lambda i: i * 0.1),
    st.floats(-3.0, 3.0, allow_nan=False),
    st.sampled_from([0.0, 1e-300, -1e-300, 2.5e6]),
)
POINT = st.lists(COORD, min_size=2, max_size=2)
RADIUS = st.sampled_from([0.05, 0.1, 0.2, 0.25, 0.5, 1e-9])


@st.composite
def crowded(draw: st.DrawFn) -> Scenario:
    """A scenario of up to 40 agents and 6 obstacles packed into a few metres (many overlaps,
    some exactly touching, some points far off or outside O)."""
    n = draw(st.integers(1, 40))
    agents = [
        {
            "id": i + 1,
            "role": "leader" if i == 0 else "follower",
            "start": draw(POINT),
            "goal": draw(POINT),
            "radius": draw(RADIUS),
            "k": 1.0,
            "lambda": 5.0,
            "proximity": draw(st.booleans()),
        }
        for i in range(n)
    ]
    obstacles = [
        {"center": draw(POINT), "radius": draw(RADIUS)} for _ in range(draw(st.integers(0, 6)))
    ]
    doc: Doc = {"region": {"center": [0.0, 0.0], "R0": draw(st.sampled_from([1.0, 3.0, 6.0]))}}
    if obstacles:
        doc["obstacles"] = obstacles
    doc["agents"] = agents
    return loads_scenario(dumps_toml(doc), feasible=False)


@settings(max_examples=300, deadline=None)
@given(crowded())
def test_the_grid_finds_exactly_the_problems_of_the_plain_loops(sc: Scenario) -> None:
    assert feasibility_problems(sc) == plain_feasibility_problems(sc)


def test_a_large_fleet_lists_its_few_overlaps_in_file_order() -> None:
    """2,500 agents on a lattice: the pairs that overlap, and only those, in the plain loops'
    order (by the lower index of the pair first)."""
    side = 50
    agents = [
        {
            "id": i + 1,
            "role": "leader" if i == 0 else "follower",
            "start": [float(i % side), float(i // side)],
            "goal": [float(i % side) + 0.5, float(i // side)],
            "k": 1.0,
            "lambda": 5.0,
        }
        for i in range(side * side)
    ]
    agents[2400]["start"] = [3.1, 0.0]  # onto agent 4's start
    agents[7]["goal"] = [0.5, 0.3]  # onto agent 1's goal
    agents[1300]["start"] = [10.0, 25.75]  # 0.25 from agent 1311's start, [10, 26]
    doc: Doc = {"region": {"center": [25.0, 25.0], "R0": 60.0}, "agents": agents}
    sc = loads_scenario(dumps_toml(doc), feasible=False)
    got = feasibility_problems(sc)
    assert [p for p, _ in got] == ["agents[7].goal", "agents[2400].start", "agents[1310].start"]
    assert "(agent 2401) overlaps the start [3.0, 0.0] of agents[3] (agent 4)" in got[1][1]
    assert "of agents[1300] (agent 1301): distance 0.25 <= radius sum 0.4" in got[2][1]


def test_heard_by_is_every_agent_whose_hears_names_it_in_config_order() -> None:
    def change(doc: Doc) -> None:
        doc["agents"][0]["hears"] = [3]
        doc["agents"][1]["hears"] = "all"
        doc["agents"][3]["hears"] = [2, 1]

    sc = loads_scenario(mutated(change))  # ids 1-4; 1 hears 3, 2 hears all, 3 hears 1 and 2
    for i in sc.ids:
        want = tuple(a.id for a in sc.agents if a.id != i and i in sc.hears(a.id))
        assert sc.heard_by(i) == want
    assert sc.heard_by(1) == (2, 3, 4) and sc.heard_by(3) == (1, 2)
    assert [sc.index_of(i) for i in sc.ids] == [0, 1, 2, 3]
    with pytest.raises(BadInputError, match="no agent with id 9"):
        sc.index_of(9)


# --- warnings: printed, never fatal ------------------------------------------------------


def test_remark3_warns_when_a_follower_is_not_faster_than_the_leader_it_avoids() -> None:
    sc = loads_scenario(mutated(follower_k(2, 0.5)))  # agent 3 hears 1; 1 hears nobody
    warns = warning_problems(sc)
    assert [p for p, _ in warns] == ["agents[2].k"]
    assert "Remark 3" in warns[0][1] and "0.5" in warns[0][1]
    assert scenario_warnings(sc)[0].startswith("agents[2].k: ")


def test_remark3_warns_for_a_slower_follower_that_hears_all() -> None:
    def change(doc: Doc) -> None:
        doc["agents"][1]["k"] = 0.3
        doc["agents"][1]["hears"] = "all"

    assert [p for p, _ in warning_problems(loads_scenario(mutated(change)))] == ["agents[1].k"]


@pytest.mark.parametrize(
    "change",
    [
        pytest.param(follower_k(2, 0.51), id="follower faster"),
        pytest.param(
            lambda d: (follower_k(1, 0.5)(d), d["agents"][0].update(hears=[2])),
            id="leader avoids it too",
        ),
        pytest.param(
            lambda d: (follower_k(1, 0.5)(d), d["agents"][1].update(hears=[])),
            id="follower does not hear the leader",
        ),
        pytest.param(
            lambda d: (follower_k(1, 0.5)(d), d["agents"][0].update(hears="all")),
            id="leader hears all",
        ),
    ],
)
def test_remark3_is_quiet_when_it_does_not_apply(change: Callable[[Doc], object]) -> None:
    assert warning_problems(loads_scenario(mutated(change))) == []


def test_sampling_warnings_name_the_field() -> None:
    def change(doc: Doc) -> None:
        doc["agents"][1]["lambda"] = 60.0  # lambda * dt = 0.6
        doc["agents"][2]["k"] = 25.0  # k * dt = 0.25 > radius 0.2

    warns = warning_problems(loads_scenario(mutated(change)))
    assert [p for p, _ in warns] == ["agents[1].lambda", "agents[2].k"]
    assert "0.6" in warns[0][1] and "0.25" in warns[1][1]


def test_warning_lines_use_the_field_path_convention() -> None:
    sc = loads_scenario(mutated(lambda d: d["run"].update(dt=0.5)))
    lines = scenario_warnings(sc)
    assert lines  # large dt trips both sampling warnings for every agent
    assert all(line.split(":")[0].startswith("agents[") for line in lines)
    assert not any("agents.id=" in line for line in lines)


# --- the error tree ----------------------------------------------------------------------


def test_config_errors_are_value_errors_with_exit_code_2() -> None:
    err = ConfigError([("run.dt", "bad (got 0)")], "x.toml")
    assert isinstance(err, ValueError)
    assert err.exit_code == 2
    assert str(err) == "x.toml: run.dt: bad (got 0)"
    assert issubclass(InfeasibleScenarioError, ConfigError)


def test_a_scenario_is_frozen() -> None:
    sc = load_scenario(PAPER)
    with pytest.raises(ValueError, match="frozen"):
        sc.run.dt = 0.5


def test_a_goal_outside_O_is_allowed_only_without_the_proximity_term() -> None:
    def far_goal(proximity: bool) -> Callable[[Doc], None]:
        def change(doc: Doc) -> None:
            doc["agents"][0]["goal"] = [8.0, 0.0]  # 11 from the centre, R0 = 6
            doc["agents"][0]["proximity"] = proximity

        return change

    sc = loads_scenario(mutated(far_goal(False)))
    assert sc.agents[0].goal == [8.0, 0.0]
    err = config_error(mutated(far_goal(True)))
    assert [p for p, _ in err.problems] == ["agents[0].goal"]

    # the start must still be inside O whatever the agent encodes
    def far_start(doc: Doc) -> None:
        far_goal(False)(doc)
        doc["agents"][0]["start"] = [8.0, 1.0]

    err = config_error(mutated(far_start))
    assert [p for p, _ in err.problems] == ["agents[0].start"]


def test_lambda_has_no_python_alias_in_toml() -> None:
    err = config_error(mutated(lambda doc: doc["agents"][0].update({"lam": 5.0})))
    assert [p for p, _ in err.problems] == ["agents[0].lam"]
