"""``fleet sweep``'s parts, on real files and the real engine: the sweep file's validation,
axis paths, the run plan (points, repeats, keys), one run, the results table and the
statistics. Nothing is mocked; every run is a real :func:`fleet.sim.simulate`.

Sweep files are written into the test's temporary directory, their bases are
configs/paper.toml (or a copy of it, edited as TOML) and scenarios made by fleet gen's
generator. The command line is checked too, as a subprocess: bad input exits 2 naming the
field, with no traceback and no table written.
"""

from __future__ import annotations

import copy
import csv
import math
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from statistics import NormalDist
from typing import Any

import pytest

from fleet.core.config import dumps_toml, parse_scenario
from fleet.core.errors import BadInputError, ConfigError
from fleet.gen import generate, parse_spec
from fleet.sim import simulate
from fleet.sweep import (
    TAIL_COLUMNS,
    Table,
    apply_axis,
    columns,
    load_sweep,
    plan_tasks,
    points,
    read_table,
    run_sweep,
    run_task,
    scenario_for,
    statistics,
    wilson,
)

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"
PAPER_DOC = tomllib.loads(PAPER.read_text(encoding="utf-8"))

_script = shutil.which("fleet", path=str(Path(sys.executable).parent))
FLEET = [_script] if _script else [sys.executable, "-m", "fleet.cli"]

#: the outcome columns of a run: what the engine decides (not the bookkeeping, not wall_s)
OUTCOME = (
    "safe",
    "reached",
    "min_c_agents",
    "min_c_obstacles",
    "min_c_region",
    "violations",
    "violations_agents",
    "violations_obstacles",
    "violations_region",
    "link_drops",
    "t_converge",
    "steps",
)


def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def paper_copy(path: Path, **sections: dict[str, Any]) -> Path:
    """configs/paper.toml written to ``path``, some keys of some sections replaced."""
    doc = copy.deepcopy(PAPER_DOC)
    for section, values in sections.items():
        doc.setdefault(section, {}).update(values)
    return write(path, dumps_toml(doc))


def sweep_file(
    tmp_path: Path, body: str, base: str | None = None, name: str = "sweep.toml"
) -> Path:
    """A sweep file in ``tmp_path``; ``base`` (when given) heads it as ``[sweep] base``."""
    head = f'[sweep]\nbase = "{base}"\n' if base is not None else ""
    return write(tmp_path / name, head + body)


def short_paper(tmp_path: Path, horizon: float = 2.0) -> str:
    """A copy of the paper's scenario that runs ``horizon`` s (quick), as a sweep base name."""
    paper_copy(tmp_path / "paper.toml", run={"horizon": horizon, "stop_when_done": False})
    return "paper.toml"


def outcome(row: dict[str, Any]) -> dict[str, Any]:
    return {c: row[c] for c in OUTCOME}


def fleet(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*FLEET, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=60, check=False
    )


# ---- the sweep file: every bad input names its field -----------------------------------------

#: (case id, the sweep file, with {paper} for configs/paper.toml, the field path named)
BAD_SWEEPS = [
    ("unknown key", '[sweep]\nbase = "{paper}"\nrepeat = 2\n', "sweep.repeat: unknown key"),
    (
        "base and generate",
        '[sweep]\nbase = "{paper}"\n[sweep.generate]\nagents = 3\n',
        "sweep: give either base",
    ),
    ("neither base nor generate", "[sweep]\nrepeats = 2\n", "sweep: give either base"),
    ("no [sweep]", '[axes]\n"controller.delta" = [1.0]\n', "sweep: Field required"),
    (
        "random without samples",
        '[sweep]\nbase = "{paper}"\nsampling = "random"\n',
        'sweep: sampling = "random" needs samples',
    ),
    (
        "unknown sampling",
        '[sweep]\nbase = "{paper}"\nsampling = "latin"\n',
        "sweep.sampling: ",
    ),
    ("zero repeats", '[sweep]\nbase = "{paper}"\nrepeats = 0\n', "sweep.repeats: "),
    ("missing base", '[sweep]\nbase = "absent.toml"\n', "sweep.base: no such scenario file"),
    (
        "missing base in a list",
        '[sweep]\nbase = ["{paper}", "absent.toml"]\n',
        "sweep.base[1]: no such scenario file 'absent.toml'",
    ),
    ("empty base list", "[sweep]\nbase = []\n", "sweep: base: an empty list"),
    (
        "axis not a section",
        '[sweep]\nbase = "{paper}"\n[axes]\n"controler.x" = [1]\n',
        'axes."controler.x": not a config section',
    ),
    (
        "axis not a path",
        '[sweep]\nbase = "{paper}"\n[axes]\n"controller..delta" = [1]\n',
        'axes."controller..delta": not a dotted config path',
    ),
    (
        "axis value makes a bad scenario",
        '[sweep]\nbase = "{paper}"\n[axes]\n"controller.delta" = [1.5, -1.0]\n',
        'axes."controller.delta"[1]: -1.0 makes a bad scenario: controller.delta',
    ),
    (
        "axis key unknown to the scenario",
        '[sweep]\nbase = "{paper}"\n[axes]\n"controller.deltaa" = [1.0]\n',
        'axes."controller.deltaa"[0]: 1.0 makes a bad scenario: controller.deltaa: unknown key',
    ),
    (
        "axis on an agent that is not there",
        '[sweep]\nbase = "{paper}"\n[axes]\n"agents[7].k" = [1.0]\n',
        'axes."agents[7].k"[0]: agents[7]',
    ),
    (
        "axis through a value",
        '[sweep]\nbase = "{paper}"\n[axes]\n"controller.delta.x" = [1.0]\n',
        'axes."controller.delta.x"[0]: controller.delta is not a table',
    ),
    (
        "generator axis without [sweep.generate]",
        '[sweep]\nbase = "{paper}"\n[axes]\n"generate.agents" = [3]\n',
        'axes."generate.agents": a generator option needs [sweep.generate]',
    ),
    (
        "generator option that does not exist",
        "[sweep.generate]\nagents = 3\nspeed = 2\n",
        "sweep.generate.speed: unknown key",
    ),
    (
        "generator axis that does not exist",
        '[sweep.generate]\nagents = 3\n[axes]\n"generate.speed" = [2]\n',
        'axes."generate.speed": not a generator option',
    ),
    (
        "generator value that cannot be met",
        '[sweep.generate]\nagents = 3\n[axes]\n"generate.agents" = [4, 100000]\n',
        'axes."generate.agents"[1]: generate.agents: 100000 agents do not fit',
    ),
    (
        "generator hears more than there are",
        '[sweep.generate]\nagents = 3\n[axes]\n"generate.hears" = [1, 5]\n',
        'axes."generate.hears"[1]: generate.hears: K = 5 others',
    ),
    ("not TOML", "[sweep\n", "not valid TOML"),
]


@pytest.mark.parametrize(
    ("text", "named"), [pytest.param(t, n, id=case) for case, t, n in BAD_SWEEPS]
)
def test_load_sweep_refuses_bad_input_naming_the_field(
    tmp_path: Path, text: str, named: str
) -> None:
    path = sweep_file(tmp_path, text.format(paper=PAPER))
    with pytest.raises(BadInputError) as info:
        load_sweep(path)
    assert info.value.exit_code == 2
    assert isinstance(info.value, ConfigError)
    assert f"{path}: {named}" in str(info.value)


def test_load_sweep_missing_file_is_bad_input(tmp_path: Path) -> None:
    with pytest.raises(BadInputError, match="SWEEP: no such file") as info:
        load_sweep(tmp_path / "absent.toml")
    assert info.value.exit_code == 2


def test_load_sweep_names_every_problem_at_once(tmp_path: Path) -> None:
    text = (
        f'[sweep]\nbase = "{PAPER}"\n[axes]\n'
        '"controller.delta" = [-1.0]\n"controler.x" = [1]\n"agents[9].k" = [1.0]\n'
    )
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep_file(tmp_path, text))
    named = [p for p, _ in info.value.problems]
    assert named == ['axes."controller.delta"[0]', 'axes."controler.x"', 'axes."agents[9].k"[0]']


def test_a_base_is_relative_to_the_sweep_file(tmp_path: Path) -> None:
    paper_copy(tmp_path / "scenarios" / "paper.toml")
    sweep = load_sweep(sweep_file(tmp_path / "sweeps", "", base="../scenarios/paper.toml"))
    assert [b.label for b in sweep.bases] == ["../scenarios/paper.toml"]
    assert sweep.bases[0].doc == PAPER_DOC


@pytest.mark.parametrize(
    ("text", "named"),
    [
        ("[sweep.generate]\nagents = 100000\n", "sweep.generate.agents"),
        ("[sweep.generate]\nagents = 3\nhears = 5\n", "sweep.generate.hears"),
    ],
    ids=["too many agents", "hears more than there are"],
)
def test_load_sweep_refuses_a_generator_that_cannot_be_met(
    tmp_path: Path, text: str, named: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep_file(tmp_path, text))
    assert named in [p for p, _ in info.value.problems]


def test_load_sweep_refuses_a_base_that_is_not_a_valid_scenario(tmp_path: Path) -> None:
    paper_copy(tmp_path / "bad.toml", run={"dt": 0.0})
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep_file(tmp_path, f'[sweep]\nbase = ["{PAPER}", "bad.toml"]\n'))
    assert any(p == "sweep.base[1]" and "run.dt" in m for p, m in info.value.problems)


# ---- the same, through the command line ----------------------------------------------------


@pytest.mark.parametrize(
    ("text", "named"),
    [
        pytest.param(t, n, id=case)
        for case, t, n in BAD_SWEEPS
        if case
        in (
            "unknown key",
            "base and generate",
            "neither base nor generate",
            "random without samples",
            "missing base",
            "axis not a section",
            "axis value makes a bad scenario",
            "generator axis without [sweep.generate]",
            "generator option that does not exist",
            "generator value that cannot be met",
        )
    ],
)
def test_cli_refuses_a_bad_sweep_file_with_exit_2(tmp_path: Path, text: str, named: str) -> None:
    path = sweep_file(tmp_path, text.format(paper=PAPER))
    out = tmp_path / "results.csv"
    res = fleet("sweep", path, "--out", out, "--jobs", "1", cwd=tmp_path)
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    assert "fleet sweep: error:" in res.stderr
    assert named in res.stderr, res.stderr
    assert res.stdout == ""
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--out", "results.txt"], "--out"),
        (["--out", "results.csv", "--jobs", "0"], "--jobs"),
    ],
    ids=["table not csv or parquet", "no workers"],
)
def test_cli_refuses_bad_flags_with_exit_2(tmp_path: Path, args: list[str], named: str) -> None:
    path = sweep_file(tmp_path, "", base=str(PAPER))
    res = fleet("sweep", path, *args, cwd=tmp_path)
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr
    assert named in res.stderr
    assert not list(tmp_path.glob("results*"))


def test_cli_missing_sweep_file_exit_2(tmp_path: Path) -> None:
    res = fleet("sweep", tmp_path / "absent.toml", "--out", "r.csv", cwd=tmp_path)
    assert res.returncode == 2
    assert "SWEEP: no such file" in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "r.csv").exists()


def test_cli_refuses_the_table_of_another_sweep_and_leaves_it(tmp_path: Path) -> None:
    base = short_paper(tmp_path)
    first = sweep_file(tmp_path, '[axes]\n"controller.delta" = [1.5]\n', base=base, name="a.toml")
    other = sweep_file(tmp_path, '[axes]\n"links.loss" = [0.1]\n', base=base, name="b.toml")
    out = tmp_path / "results.csv"
    assert fleet("sweep", first, "--out", out, "--jobs", "1", cwd=tmp_path).returncode == 0
    before = out.read_bytes()
    res = fleet("sweep", other, "--out", out, "--jobs", "1", cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    assert "--out" in res.stderr and "another sweep" in res.stderr
    assert "Traceback" not in res.stderr
    assert out.read_bytes() == before


# ---- axis paths ------------------------------------------------------------------------------


def test_apply_axis_every_agent_one_agent_and_a_new_section() -> None:
    doc = copy.deepcopy(PAPER_DOC)
    apply_axis(doc, "agents.k", 2.5)
    assert [a["k"] for a in doc["agents"]] == [2.5, 2.5, 2.5, 2.5]
    apply_axis(doc, "agents[2].k", 0.75)
    assert [a["k"] for a in doc["agents"]] == [2.5, 2.5, 0.75, 2.5]
    assert "links" not in doc
    apply_axis(doc, "links.loss", 0.3)
    assert doc["links"] == {"loss": 0.3}
    apply_axis(doc, "controller.delta", 3.0)
    assert doc["controller"]["delta"] == 3.0
    # the rest of the document is untouched
    rest = copy.deepcopy(PAPER_DOC)
    for a in rest["agents"]:
        a["k"] = 2.5
    rest["agents"][2]["k"] = 0.75
    rest["links"] = {"loss": 0.3}
    rest["controller"]["delta"] = 3.0
    assert doc == rest
    assert parse_scenario(doc).agents[2].k == 0.75


def test_apply_axis_copies_the_value_and_replaces_a_whole_entry() -> None:
    doc = copy.deepcopy(PAPER_DOC)
    start = [-2.5, 4.0]
    apply_axis(doc, "agents.start", start)
    start.append(9.9)  # the value is copied, not shared by the agents
    assert [a["start"] for a in doc["agents"]] == [[-2.5, 4.0]] * 4
    doc["agents"][0]["start"][0] = 1.0
    assert doc["agents"][1]["start"] == [-2.5, 4.0]
    apply_axis(doc, "obstacles[0]", {"center": [0.0, 1.0], "radius": 0.3})
    assert doc["obstacles"] == [{"center": [0.0, 1.0], "radius": 0.3}]


@pytest.mark.parametrize(
    ("path", "message"),
    [
        ("agents[4].k", "agents[4]: the scenario has no such entry"),
        ("faults[0].at", "faults is not in the scenario"),
        ("controller.delta.x", "controller.delta is not a table"),
        ("agents.k-1", "'k-1' is not a key"),
    ],
)
def test_apply_axis_names_what_is_wrong(path: str, message: str) -> None:
    doc = copy.deepcopy(PAPER_DOC)
    with pytest.raises(KeyError) as info:
        apply_axis(doc, path, 1.0)
    assert info.value.args[0] == message


# ---- the plan: points, repeats, keys ---------------------------------------------------------


def test_grid_points_are_the_product_in_axis_order(tmp_path: Path) -> None:
    text = (
        '[axes]\n"controller.delta" = [1.0, 2.0]\n"links.loss" = [0.0, 0.1, 0.3]\n'
        '"agents.k" = [1.0, 2.0]\n'
    )
    sweep = load_sweep(sweep_file(tmp_path, text, base=str(PAPER)))
    got = points(sweep)
    assert len(got) == 2 * 3 * 2
    want = [
        (("controller.delta", d), ("links.loss", loss), ("agents.k", k))
        for d in (1.0, 2.0)
        for loss in (0.0, 0.1, 0.3)
        for k in (1.0, 2.0)
    ]
    assert got == want


def test_a_sweep_without_axes_is_one_point(tmp_path: Path) -> None:
    sweep = load_sweep(sweep_file(tmp_path, "repeats = 3\n", base=str(PAPER)))
    assert points(sweep) == [()]
    assert [(t.point, t.repeat) for t in plan_tasks(sweep)] == [((), 0), ((), 1), ((), 2)]


def test_tasks_are_base_then_point_then_repeat(tmp_path: Path) -> None:
    paper_copy(tmp_path / "b.toml", controller={"delta": 2.0})
    text = (
        f'[sweep]\nbase = ["{PAPER}", "b.toml"]\nrepeats = 2\n'
        '[axes]\n"controller.delta" = [1.5, 3.0]\n"links.loss" = [0.0, 0.2]\n'
    )
    sweep = load_sweep(sweep_file(tmp_path, text))
    tasks = plan_tasks(sweep)
    assert len(tasks) == 2 * 4 * 2
    assert [t.index for t in tasks] == list(range(len(tasks)))
    want = [
        (label, (("controller.delta", d), ("links.loss", loss)), r)
        for label in (str(PAPER), "b.toml")
        for d in (1.5, 3.0)
        for loss in (0.0, 0.2)
        for r in (0, 1)
    ]
    assert [(t.label, t.point, t.repeat) for t in tasks] == want
    assert len({t.key for t in tasks}) == len(tasks)


def _random_sweep(tmp_path: Path, seed: int, name: str) -> list[tuple[tuple[str, Any], ...]]:
    text = (
        f'[sweep]\nbase = "{PAPER}"\nsampling = "random"\nsamples = 25\nseed = {seed}\n'
        '[axes]\n"controller.delta" = [1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0]\n'
        '"links.loss" = [0.0, 0.05, 0.1, 0.2, 0.3]\n"agents.k" = [0.5, 1.0, 1.5, 2.0]\n'
    )
    return points(load_sweep(sweep_file(tmp_path, text, name=name)))


def test_random_sampling_is_deterministic_in_its_seed(tmp_path: Path) -> None:
    first = _random_sweep(tmp_path, 0, "a.toml")
    again = _random_sweep(tmp_path, 0, "b.toml")
    other = _random_sweep(tmp_path, 1, "c.toml")
    assert len(first) == 25
    assert first == again
    assert first != other
    axes = dict(load_sweep(tmp_path / "a.toml").axes)
    for pt in first + other:
        assert [a for a, _ in pt] == list(axes)
        assert all(v in axes[a] for a, v in pt)
    # drawn, not the grid's first corner over and over
    assert len(set(first)) > 10


def test_random_sampling_is_the_same_in_another_process(tmp_path: Path) -> None:
    here = _random_sweep(tmp_path, 4, "a.toml")
    code = (
        "import sys, json; from fleet.sweep import load_sweep, points; "
        "print(json.dumps(points(load_sweep(sys.argv[1]))))"
    )
    res = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "a.toml")],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
        env={"PYTHONHASHSEED": "123", "PATH": ""},
    )
    import json

    there = [tuple(tuple(av) for av in pt) for pt in json.loads(res.stdout)]
    assert there == here


def test_random_sampling_gives_every_run_its_own_row(tmp_path: Path) -> None:
    # seed 0 draws 3.0, 2.0, 2.0, 2.0 from these four values
    text = f'[sweep]\nbase = "{short_paper(tmp_path)}"\nsampling = "random"\nsamples = 4\n'
    text += '[axes]\n"controller.delta" = [1.0, 1.5, 2.0, 3.0]\n'
    sweep = load_sweep(sweep_file(tmp_path, text))
    tasks = plan_tasks(sweep)
    assert len(tasks) == 4
    assert len({t.key for t in tasks}) == 4
    res = run_sweep(sweep, tmp_path / "results.csv")
    assert res.total == 4
    assert len(res.rows) == len(read_table(tmp_path / "results.csv")[1]) == 4
    assert sum(s.runs for s in res.stats) == 4


def test_repeats_change_the_seed_unless_the_seed_is_an_axis(tmp_path: Path) -> None:
    paper_copy(tmp_path / "p.toml", run={"seed": 40})
    sweep = load_sweep(sweep_file(tmp_path, "repeats = 3\n", base="p.toml"))
    seeds = [scenario_for(t).run.seed for t in plan_tasks(sweep)]
    assert seeds == [40, 41, 42]
    text = 'repeats = 3\n[axes]\n"run.seed" = [7, 9]\n'
    sweep = load_sweep(sweep_file(tmp_path, text, base="p.toml", name="seeded.toml"))
    tasks = plan_tasks(sweep)
    assert [scenario_for(t).run.seed for t in tasks] == [7, 7, 7, 9, 9, 9]
    assert len({t.key for t in tasks}) == 6  # still one row per run


def test_keys_are_stable_and_follow_what_is_run(tmp_path: Path) -> None:
    text = 'repeats = 2\n[axes]\n"controller.delta" = [1.5, 3.0]\n'
    base = tmp_path / "p.toml"
    paper_copy(base)
    path = sweep_file(tmp_path, text, base="p.toml")
    keys = [t.key for t in plan_tasks(load_sweep(path))]
    assert keys == [t.key for t in plan_tasks(load_sweep(path))]
    assert len(set(keys)) == 4
    # a comment changes nothing that is run: the same keys
    base.write_text("# a comment\n" + base.read_text(encoding="utf-8"), encoding="utf-8")
    assert [t.key for t in plan_tasks(load_sweep(path))] == keys
    # a changed value of the base: every run is another run
    paper_copy(base, run={"goal_tolerance": 0.06})
    changed = [t.key for t in plan_tasks(load_sweep(path))]
    assert not set(changed) & set(keys)
    # networked runs are other runs too
    paper_copy(base)
    assert [t.key for t in plan_tasks(load_sweep(path))] == keys
    networked = [t.key for t in plan_tasks(load_sweep(path), networked=True)]
    assert not set(networked) & set(keys)


def test_the_same_run_in_another_sweep_file_has_the_same_key(tmp_path: Path) -> None:
    paper_copy(tmp_path / "p.toml")
    wide = sweep_file(tmp_path, '[axes]\n"controller.delta" = [1.5, 3.0]\n', "p.toml", "a.toml")
    narrow = sweep_file(tmp_path, '[axes]\n"controller.delta" = [3.0]\n', "p.toml", "b.toml")
    keys = {t.point: t.key for t in plan_tasks(load_sweep(wide))}
    (only,) = plan_tasks(load_sweep(narrow))
    assert only.index == 0
    assert only.key == keys[(("controller.delta", 3.0),)]


def test_generator_bases_one_per_seed(tmp_path: Path) -> None:
    text = "[sweep.generate]\nagents = 3\nseed = 10\ncount = 3\n"
    text += '[axes]\n"generate.agents" = [3, 5]\n'
    sweep = load_sweep(sweep_file(tmp_path, text))
    tasks = plan_tasks(sweep)
    assert [(t.label, t.point) for t in tasks] == [
        (str(s), (("generate.agents", n),)) for s in (10, 11, 12) for n in (3, 5)
    ]
    for t in tasks:
        sc = scenario_for(t)
        n = dict(t.point)["generate.agents"]
        seed = int(t.label)
        spec = parse_spec({"agents": n, "seed": seed})
        assert sc == parse_scenario(generate(spec))
        assert len(sc.agents) == n
    assert len({t.key for t in tasks}) == 6


# ---- one run -------------------------------------------------------------------------------


def test_a_run_is_the_outcome_of_simulate_on_the_same_scenario(tmp_path: Path) -> None:
    base = short_paper(tmp_path, horizon=8.0)
    text = 'repeats = 2\n[axes]\n"controller.delta" = [3.0]\n"links.loss" = [0.3]\n'
    sweep = load_sweep(sweep_file(tmp_path, text, base=base))
    tasks = plan_tasks(sweep)
    rows = [run_task(t) for t in tasks]
    for task, row in zip(tasks, rows, strict=True):
        assert row["error"] is None
        # the scenario, made here from the file without the sweep's code
        doc = tomllib.loads((tmp_path / base).read_text(encoding="utf-8"))
        doc["controller"]["delta"] = 3.0
        doc["links"] = {"loss": 0.3}
        doc["run"]["seed"] = task.repeat
        sc = parse_scenario(doc)
        res = simulate(sc)
        m = res.monitor
        tol = sc.run.goal_tolerance
        assert row["seed"] == task.repeat
        assert row["controller.delta"] == 3.0 and row["links.loss"] == 0.3
        assert outcome(row) == {
            "safe": m.counts["violation"] == 0,
            "reached": all(e <= tol for e in res.final_errors),
            "min_c_agents": m.min_c_agents,
            "min_c_obstacles": m.min_c_obstacles,
            "min_c_region": m.min_c_region,
            "violations": m.counts["violation"],
            "violations_agents": m.violation_kinds["agents"],
            "violations_obstacles": m.violation_kinds["obstacles"],
            "violations_region": m.violation_kinds["region"],
            "link_drops": m.counts["link_drop"],
            "t_converge": None if m.reached_step is None else m.reached_step * sc.run.dt,
            "steps": res.steps,
        }
        assert row["steps"] == 801
        assert row["wall_s"] > 0
    # the loss is random in the run's seed: the two repeats are two different runs
    assert rows[0]["link_drops"] != rows[1]["link_drops"] or (
        rows[0]["min_c_agents"] != rows[1]["min_c_agents"]
    )
    assert rows[0]["scenario_hash"] != rows[1]["scenario_hash"]


def test_a_run_that_converges_has_its_time(tmp_path: Path) -> None:
    sweep = load_sweep(sweep_file(tmp_path, "", base=str(PAPER)))
    (task,) = plan_tasks(sweep)
    row = run_task(task)
    res = simulate(parse_scenario(copy.deepcopy(PAPER_DOC)))
    assert row["reached"] is True and row["safe"] is True
    assert res.monitor.reached_step is not None
    assert row["t_converge"] == res.monitor.reached_step * 0.01
    assert row["steps"] == res.steps == res.monitor.reached_step + 1  # stop_when_done


@pytest.mark.parametrize(
    ("axis", "value", "error"),
    [
        ('"agents[1].start"', "[[9.0, 0.0]]", "InfeasibleScenarioError"),
        ('"agents[3].start"', "[[-2.0, -2.1]]", "InfeasibleScenarioError"),
    ],
    ids=["start outside O", "starts overlap"],
)
def test_an_infeasible_point_is_a_row_with_its_error(
    tmp_path: Path, axis: str, value: str, error: str
) -> None:
    text = f'[axes]\n{axis} = {value}\n"controller.delta" = [1.5]\n'
    sweep = load_sweep(sweep_file(tmp_path, text, base=str(PAPER)))
    (task,) = plan_tasks(sweep)
    row = run_task(task)
    assert row["error"] is not None and row["error"].startswith(error), row["error"]
    assert axis.strip('"') in row["error"]
    assert "\n" not in row["error"]
    assert row.get("safe") is None and row.get("steps") is None
    assert row["index"] == 0 and row["key"] == task.key and row["controller.delta"] == 1.5


def test_a_point_one_base_cannot_take_is_a_row_with_its_error(tmp_path: Path) -> None:
    # the axes are checked on the first base; the second (3 agents) has no agents[3]
    small = parse_spec({"agents": 3, "seed": 1})
    write(tmp_path / "small.toml", dumps_toml(generate(small)))
    text = f'[sweep]\nbase = ["{PAPER}", "small.toml"]\n[axes]\n"agents[3].k" = [2.0]\n'
    sweep = load_sweep(sweep_file(tmp_path, text))
    first, second = plan_tasks(sweep)
    assert run_task(first)["error"] is None
    row = run_task(second)
    assert row["error"] == "KeyError: 'agents[3]: the scenario has no such entry'"
    assert row["scenario"] == "small.toml"


# ---- the table -------------------------------------------------------------------------------


def _small_sweep(tmp_path: Path, runs: int = 4) -> Path:
    base = short_paper(tmp_path)
    deltas = ", ".join(str(1.0 + 0.5 * n) for n in range(runs))
    return sweep_file(tmp_path, f'[axes]\n"controller.delta" = [{deltas}]\n', base=base)


def _without_wall(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_the_csv_table_reads_back_as_written(tmp_path: Path) -> None:
    path = _small_sweep(tmp_path)
    out = tmp_path / "results.csv"
    res = run_sweep(load_sweep(path), out)
    assert (res.total, res.skipped, res.ran, res.failed, res.interrupted) == (4, 0, 4, 0, False)
    header, rows = read_table(out)
    assert header == columns(["controller.delta"])
    assert rows == res.rows  # every value, floats bit for bit
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    assert all(isinstance(r["safe"], bool) and isinstance(r["steps"], int) for r in rows)
    with open(out, newline="", encoding="utf-8") as f:
        assert len(list(csv.reader(f))) == 5  # any CSV reader sees the same table


def test_odd_values_survive_the_csv(tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    cols = columns(["region.center", "run.stop_when_done", "controller.barrier"])
    row = dict.fromkeys(cols)
    row.update(
        {
            "index": 0,
            "key": "0123456789e12345",  # a key that looks like a number stays text
            "scenario": "1.5",
            "region.center": [-3.0, 0.5],
            "run.stop_when_done": False,
            "controller.barrier": "inverse",
            "safe": True,
            "reached": False,
            "min_c_agents": 0.1 + 0.2,
            "t_converge": None,
            "steps": 12,
            "error": 'RuntimeError: a "quoted", comma; message',
        }
    )
    table = Table(out, cols)
    table.open()
    table.add(row)
    table.close()
    assert read_table(out) == (cols, [row])


def test_a_torn_last_line_is_dropped_and_the_run_done_again(tmp_path: Path) -> None:
    path = _small_sweep(tmp_path)
    out = tmp_path / "results.csv"
    whole = run_sweep(load_sweep(path), out)
    text = out.read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    assert len(lines) == 5
    # a crash while the last row was being written: half of it on disk, no line end
    torn = "".join(lines[:4]) + lines[4][: len(lines[4]) // 2]
    out.write_text(torn, encoding="utf-8")
    header, rows = read_table(out)
    assert header == columns(["controller.delta"])
    assert rows == whole.rows[:3]
    assert Table(out, header).done() == {r["key"] for r in whole.rows[:3]}
    again = run_sweep(load_sweep(path), out)
    assert (again.skipped, again.ran, again.failed) == (3, 1, 0)
    header, rows = read_table(out)
    assert rows == again.rows
    assert rows[:3] == whole.rows[:3]  # the three kept rows were not run again (same wall_s)
    assert _without_wall(rows) == _without_wall(whole.rows)
    body = out.read_text(encoding="utf-8")
    assert body.endswith("\n") and len(body.splitlines()) == 5  # no half row left inside


def test_a_row_torn_between_cr_and_lf_is_run_again(tmp_path: Path) -> None:
    path = _small_sweep(tmp_path, runs=2)
    out = tmp_path / "results.csv"
    whole = run_sweep(load_sweep(path), out)
    data = out.read_bytes()
    assert data.endswith(b"\r\n")  # csv's line end
    out.write_bytes(data[:-1])
    again = run_sweep(load_sweep(path), out)
    assert (again.skipped, again.ran) == (1, 1)
    assert _without_wall(read_table(out)[1]) == _without_wall(whole.rows)


def test_a_re_run_of_a_whole_table_runs_nothing(tmp_path: Path) -> None:
    path = _small_sweep(tmp_path, runs=2)
    out = tmp_path / "results.csv"
    first = run_sweep(load_sweep(path), out)
    before = out.read_bytes()
    again = run_sweep(load_sweep(path), out)
    assert (again.total, again.skipped, again.ran) == (2, 2, 0)
    assert again.rows == first.rows
    assert out.read_bytes() == before


def test_after_the_base_changes_the_table_holds_the_new_runs_once(tmp_path: Path) -> None:
    path = _small_sweep(tmp_path, runs=2)
    out = tmp_path / "results.csv"
    run_sweep(load_sweep(path), out)
    paper_copy(tmp_path / "paper.toml", run={"horizon": 3.0, "stop_when_done": False})
    again = run_sweep(load_sweep(path), out)
    assert (again.skipped, again.ran) == (0, 2)
    _, rows = read_table(out)
    assert [r["index"] for r in rows] == [0, 1]
    assert [r["steps"] for r in rows] == [301, 301]


def test_a_table_with_other_columns_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "results.csv"
    out.write_text("index,key,scenario,scenario_hash,links.loss,repeat\n0,k,s,h,0.1,0\n")
    before = out.read_bytes()
    with pytest.raises(BadInputError, match="--out") as info:
        Table(out, columns(["controller.delta"]))
    assert info.value.exit_code == 2
    assert "another sweep" in str(info.value)
    with pytest.raises(BadInputError, match="--out"):
        run_sweep(load_sweep(_small_sweep(tmp_path, runs=1)), out)
    assert out.read_bytes() == before


@pytest.mark.parametrize("name", ["results.txt", "results", "results.csv.gz"])
def test_a_table_must_be_csv_or_parquet(tmp_path: Path, name: str) -> None:
    with pytest.raises(BadInputError, match=r"--out: .* must end in \.csv or \.parquet"):
        Table(tmp_path / name, columns([]))
    assert not (tmp_path / name).exists()


def test_parquet_round_trip_and_resume(tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    path = _small_sweep(tmp_path, runs=3)
    out = tmp_path / "results.parquet"
    res = run_sweep(load_sweep(path), out)
    header, rows = read_table(out)
    assert header == columns(["controller.delta"])
    assert rows == res.rows
    schema = pq.read_table(out).schema
    assert str(schema.field("index").type) == "int64"
    assert str(schema.field("steps").type) == "int64"
    assert str(schema.field("safe").type) == "bool"
    assert str(schema.field("min_c_agents").type) == "double"
    assert str(schema.field("controller.delta").type) == "double"
    journal = tmp_path / "results.parquet.journal.csv"
    assert read_table(journal) == (header, rows)
    again = run_sweep(load_sweep(path), out)
    assert (again.skipped, again.ran) == (3, 0)
    assert read_table(out)[1] == rows


def test_parquet_resumes_from_its_journal(tmp_path: Path) -> None:
    pytest.importorskip("pyarrow")
    path = _small_sweep(tmp_path, runs=3)
    out = tmp_path / "results.parquet"
    whole = run_sweep(load_sweep(path), out)
    # as if killed before the Parquet file was written: the journal alone, its last row torn
    out.unlink()
    journal = tmp_path / "results.parquet.journal.csv"
    lines = journal.read_text(encoding="utf-8").splitlines(keepends=True)
    journal.write_text("".join(lines[:3]) + lines[3][:10], encoding="utf-8")
    again = run_sweep(load_sweep(path), out)
    assert (again.skipped, again.ran) == (2, 1)
    assert read_table(out)[1][:2] == whole.rows[:2]
    assert _without_wall(read_table(out)[1]) == _without_wall(whole.rows)


# ---- statistics ------------------------------------------------------------------------------

Z95 = NormalDist().inv_cdf(0.975)


def wilson_closed_form(k: int, n: int) -> tuple[float, float]:
    """The Wilson score interval written as (k + z^2/2 -+ z sqrt(k(n-k)/n + z^2/4)) / (n + z^2)."""
    z2 = Z95 * Z95
    half = Z95 * math.sqrt(k * (n - k) / n + z2 / 4)
    return (k + z2 / 2 - half) / (n + z2), (k + z2 / 2 + half) / (n + z2)


@pytest.mark.parametrize(("k", "n"), [(0, 10), (10, 10), (5, 10), (1, 3), (37, 100), (0, 1)])
def test_wilson_is_the_closed_form(k: int, n: int) -> None:
    lo, hi = wilson(k, n)
    want_lo, want_hi = wilson_closed_form(k, n)
    assert lo == pytest.approx(max(0.0, want_lo), abs=1e-12)
    assert hi == pytest.approx(min(1.0, want_hi), abs=1e-12)
    assert 0.0 <= lo <= hi <= 1.0
    assert lo - 1e-12 <= k / n <= hi + 1e-12


@pytest.mark.parametrize(("k", "n"), [(10, 10), (0, 3), (25, 25)])
def test_wilson_holds_the_observed_rate(k: int, n: int) -> None:
    lo, hi = wilson(k, n)
    assert lo <= k / n <= hi


def test_wilson_known_values() -> None:
    z2 = Z95 * Z95
    assert wilson(0, 10)[0] == 0.0
    assert wilson(0, 10)[1] == pytest.approx(z2 / (10 + z2), abs=1e-12)  # 0.2775
    assert wilson(0, 10)[1] == pytest.approx(0.27753, abs=5e-5)
    assert wilson(10, 10)[0] == pytest.approx(10 / (10 + z2), abs=1e-12)  # 0.7225
    assert wilson(10, 10)[1] == pytest.approx(1.0, abs=1e-12)
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(0.23659, abs=5e-5) and hi == pytest.approx(0.76341, abs=5e-5)
    assert lo + hi == pytest.approx(1.0, abs=1e-12)  # symmetric about one half
    assert wilson(0, 0) == (0.0, 1.0)


def _row(
    delta: float, safe: bool, reached: bool, tc: float | None, error: str | None = None
) -> dict[str, Any]:
    """A row as the table holds it; a failed run has no outcome, only its error."""
    ok = error is None
    return {
        "controller.delta": delta,
        "links.loss": 0.0,
        "safe": safe if ok else None,
        "reached": reached if ok else None,
        "t_converge": tc if ok else None,
        "error": error,
    }


def test_statistics_per_axis_value_failed_apart() -> None:
    rows = [
        _row(3.0, True, True, 4.0),
        _row(1.5, True, True, 2.0),
        _row(1.5, False, False, None),
        _row(1.5, True, True, 7.0),
        _row(1.5, True, False, None),
        _row(1.5, True, True, 3.0),
        _row(3.0, False, False, None, error="InfeasibleScenarioError: x"),
        _row(3.0, True, False, None),
    ]
    stats = statistics(rows, ["controller.delta", "links.loss"])
    assert [(s.axis, s.value) for s in stats] == [
        ("controller.delta", 1.5),
        ("controller.delta", 3.0),
        ("links.loss", 0.0),
    ]
    d15, d30, loss = stats
    assert (d15.runs, d15.failed, d15.safe, d15.reached) == (5, 0, 4, 3)
    assert d15.safe_rate == 4 / 5 and d15.reached_rate == 3 / 5
    assert d15.safe_ci == wilson(4, 5) and d15.reached_ci == wilson(3, 5)
    assert d15.t_converge_median == 3.0  # of 2.0, 7.0, 3.0
    assert (d30.runs, d30.failed, d30.safe, d30.reached) == (2, 1, 2, 1)
    assert d30.t_converge_median == 4.0
    assert d30.safe_ci == wilson(2, 2)
    assert (loss.runs, loss.failed, loss.safe, loss.reached) == (7, 1, 6, 4)
    assert loss.t_converge_median == 3.5  # of 2, 3, 4, 7: the mean of the middle two


def test_statistics_without_axes_and_with_only_failures() -> None:
    rows = [_row(1.0, True, True, 1.0), _row(1.0, True, False, None)]
    (whole,) = statistics(rows, [])
    assert (whole.axis, whole.value) == ("all", "all")
    assert (whole.runs, whole.safe, whole.reached) == (2, 2, 1)
    (bad,) = statistics([_row(1.0, True, True, None, error="E: x")], ["controller.delta"])
    assert (bad.runs, bad.failed) == (0, 1)
    assert bad.safe_rate is None and bad.reached_rate is None
    assert bad.safe_ci == (0.0, 1.0) and bad.t_converge_median is None


def test_statistics_of_a_real_sweep(tmp_path: Path) -> None:
    text = '[axes]\n"controller.delta" = [1.5, 3.0]\n'
    text += '"agents[1].start" = [[-2.0, 4.0], [9.0, 0.0]]\n'
    sweep = load_sweep(sweep_file(tmp_path, text, base=short_paper(tmp_path)))
    res = run_sweep(sweep, tmp_path / "results.csv")
    assert res.failed == 2  # the start outside O, for both deltas
    by = {(s.axis, str(s.value)): s for s in res.stats}
    for d in ("1.5", "3.0"):
        assert (by[("controller.delta", d)].runs, by[("controller.delta", d)].failed) == (1, 1)
    assert by[("agents[1].start", "[9.0, 0.0]")].runs == 0
    assert by[("agents[1].start", "[9.0, 0.0]")].failed == 2
    ok = by[("agents[1].start", "[-2.0, 4.0]")]
    assert ok.runs == 2 and ok.safe == sum(bool(r["safe"]) for r in res.rows if not r["error"])


def test_tail_columns_are_the_row_keys(tmp_path: Path) -> None:
    sweep = load_sweep(sweep_file(tmp_path, '[axes]\n"controller.delta" = [2.0]\n', str(PAPER)))
    (task,) = plan_tasks(sweep)
    row = run_task(task)
    assert set(row) == set(columns(sweep.axis_names))
    assert all(c in row for c in TAIL_COLUMNS)
