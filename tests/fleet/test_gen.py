"""``fleet gen``: random scenarios, feasible by construction, deterministic in their seed."""

from __future__ import annotations

import math
import shlex
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from fleet import gen
from fleet.cli import main
from fleet.core.config import (
    Scenario,
    check_feasible,
    load_scenario,
    parse_scenario,
    scenario_warnings,
)
from fleet.core.errors import BadInputError
from fleet.core.robots import ROBOT_MODELS
from fleet.gen import GenSpec, generate, parse_spec, region_radius, render
from fleet.sim import run_sim

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"


def scenario(**options: Any) -> Scenario:
    sc = parse_scenario(generate(GenSpec(**options)))
    check_feasible(sc)
    return sc


def points(sc: Scenario) -> list[list[float]]:
    return (
        [a.start for a in sc.agents]
        + [a.goal for a in sc.agents]
        + [o.center for o in sc.obstacles]
    )


def assert_spaced(sc: Scenario) -> None:
    """Every start, goal and obstacle centre apart by SPACING, and inside O with the edge."""
    pts = points(sc)
    if len(pts) > 1:  # each point's nearest other, by a KD-tree (every pair, at N = 10,000)
        _, idx = cKDTree(np.array(pts)).query(pts, k=2)
        for n, j in enumerate(idx[:, 1].tolist()):
            assert math.dist(pts[n], pts[j]) >= gen.SPACING, (pts[n], pts[j])
    for p in pts:
        assert math.hypot(*p) <= sc.region.R0 - gen.RADIUS - gen.EDGE, p


hears_options = st.one_of(st.sampled_from(["all", "half", "ring"]), st.integers(0, 12))


@settings(max_examples=60, deadline=None)
@given(
    agents=st.integers(1, 60),
    obstacles=st.integers(0, 12),
    hears=hears_options,
    nearest=st.booleans(),
    leader=st.booleans(),
    seed=st.integers(0, 2**63 - 1),
)
def test_any_request_that_validates_gives_a_feasible_spaced_scenario(
    agents: int, obstacles: int, hears: int | str, nearest: bool, leader: bool, seed: int
) -> None:
    if isinstance(hears, int) and hears >= agents:
        hears = agents - 1
    pick = "nearest" if nearest and hears not in ("all", "ring") else "random"
    sc = scenario(
        agents=agents, obstacles=obstacles, hears=hears, pick=pick, leader=leader, seed=seed
    )
    assert len(sc.agents) == agents and len(sc.obstacles) == obstacles
    assert sc.ids == tuple(range(1, agents + 1))
    assert_spaced(sc)


@pytest.mark.parametrize("agents", [1, 2, 6, 20, 50, 100, 300])
def test_a_written_file_loads_feasible_over_many_seeds(tmp_path: Path, agents: int) -> None:
    for seed in range(5 if agents <= 100 else 1):
        spec = GenSpec(agents=agents, obstacles=agents // 10, seed=seed)
        path = tmp_path / f"n{agents}-s{seed}.toml"
        path.write_text(render(spec), encoding="utf-8")
        sc = load_scenario(path)  # validates and checks feasibility
        assert_spaced(sc)
        assert scenario_warnings(sc) == []


def test_the_cli_writes_what_fleet_check_accepts(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sub" / "g.toml"
    assert main(["gen", "--agents", "8", "--obstacles", "2", "--seed", "4", "--out", str(out)]) == 0
    assert main(["check", str(out)]) == 0
    assert "valid and feasible scenario 'gen-n8-m2-s4'" in capsys.readouterr().out


def test_the_same_options_give_byte_identical_files(tmp_path: Path) -> None:
    args = ["gen", "--agents", "12", "--obstacles", "3", "--hears", "4", "--seed", "9"]
    a, b, c = tmp_path / "a.toml", tmp_path / "b.toml", tmp_path / "c.toml"
    assert main([*args, "--out", str(a)]) == 0
    assert main([*args, "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert main([*args[:-1], "10", "--out", str(c)]) == 0
    assert a.read_bytes() != c.read_bytes()
    spec = GenSpec(agents=12, obstacles=3, hears=4, seed=9)
    assert generate(spec) == generate(spec)
    assert render(spec) == a.read_text(encoding="utf-8")


def test_hears_all() -> None:
    sc = scenario(agents=7, hears="all")
    assert sc.agents[0].hears == []
    for a in sc.agents[1:]:
        assert a.hears == "all"
        assert sc.hears(a.id) == tuple(j for j in sc.ids if j != a.id)


@pytest.mark.parametrize("k", [0, 1, 3, 9])
def test_hears_k_random_others(k: int) -> None:
    sc = scenario(agents=10, hears=k, seed=2)
    for a in sc.agents[1:]:
        heard = sc.hears(a.id)
        assert len(heard) == len(set(heard)) == k
        assert a.id not in heard and set(heard) <= set(sc.ids)
    if k not in (0, 9):  # random: not every follower hears the same ones
        assert len({sc.hears(a.id) for a in sc.agents[1:]}) > 1


def old_random_hearing(spec: GenSpec) -> list[list[int] | str]:
    """The random pick as it was first written (a choice from the array of every other id, a
    list of N a follower): the O(N K) pick must make these same draws, so old files stay."""
    rng = np.random.default_rng(spec.seed)
    n = spec.agents
    gen._points(rng, 2 * n + spec.obstacles, region_radius(n, spec.obstacles))
    out: list[list[int] | str] = []
    for i in range(1, n + 1):
        if spec.leader and i == 1:
            out.append([])
            continue
        others = np.array([j for j in range(1, n + 1) if j != i])
        size = (n - 1) // 2 if spec.hears == "half" else spec.hears
        assert isinstance(size, int)
        out.append(sorted(int(j) for j in rng.choice(others, size=size, replace=False)))
    return out


@pytest.mark.parametrize(
    "spec",
    [
        GenSpec(agents=10, hears=3, seed=2),
        GenSpec(agents=30, obstacles=4, hears="half", seed=4),
        GenSpec(agents=200, hears=8, leader=False, seed=11),
    ],
    ids=str,
)
def test_the_random_pick_makes_the_draws_it_always_made(spec: GenSpec) -> None:
    assert [a["hears"] for a in generate(spec)["agents"]] == old_random_hearing(spec)


@pytest.mark.parametrize(("n", "k"), [(2, 1), (12, 3), (60, 8), (60, "half")])
def test_pick_nearest_hears_the_k_nearest_starts(n: int, k: int | str) -> None:
    sc = scenario(agents=n, obstacles=2, hears=k, pick="nearest", seed=3)
    size = (n - 1) // 2 if k == "half" else k
    assert isinstance(size, int)
    for a in sc.agents[1:]:
        by_distance = sorted((math.dist(a.start, b.start), b.id) for b in sc.agents if b is not a)
        assert sorted(sc.hears(a.id)) == sorted(j for _, j in by_distance[:size])
        if size < n - 1:  # no tie at the K-th: the pick is well defined
            assert by_distance[size - 1][0] < by_distance[size][0]
    assert sc.agents[0].hears == []  # the leader still hears nobody


@pytest.mark.parametrize("n", [1, 2, 3, 8])
def test_hears_ring_neighbours(n: int) -> None:
    sc = scenario(agents=n, hears="ring", leader=False)
    for a in sc.agents:
        want = {(a.id - 2) % n + 1, a.id % n + 1} - {a.id}
        assert set(sc.hears(a.id)) == want


def test_the_leader_is_agent_1_hears_nobody_and_is_slower() -> None:
    sc = scenario(agents=6, hears="ring", seed=1)
    lead = sc.agents[0]
    assert (lead.id, lead.role, lead.hears, lead.k) == (1, "leader", [], gen.K_LEADER)
    for a in sc.agents[1:]:
        assert a.role == "follower" and a.k == gen.K_FOLLOWER > lead.k
    assert 1 in sc.hears(2) and 1 in sc.hears(6)


def test_no_leader_makes_agent_1_a_follower_in_all_but_the_label() -> None:
    sc = scenario(agents=6, hears="ring", leader=False, seed=1)
    # the schema wants exactly one role = "leader": agent 1 keeps the label only
    assert [a.role for a in sc.agents] == ["leader"] + ["follower"] * 5
    assert {a.k for a in sc.agents} == {gen.K_FOLLOWER}
    assert set(sc.hears(1)) == {2, 6}
    assert scenario(agents=6, hears="all", leader=False).agents[0].hears == "all"


def test_every_agent_starts_facing_its_goal() -> None:
    sc = scenario(agents=30, obstacles=4, seed=5)
    for a in sc.agents:
        bearing = math.atan2(a.goal[1] - a.start[1], a.goal[0] - a.start[0])
        assert a.heading is None and a.start_heading() == bearing


def test_the_paper_gains_and_sizes() -> None:
    paper = load_scenario(CONFIGS / "paper.toml")
    sc = scenario(agents=5, obstacles=1)
    assert sc.controller == paper.controller
    assert (sc.run.dt, sc.run.goal_tolerance) == (paper.run.dt, paper.run.goal_tolerance)
    assert sc.obstacles[0].radius == paper.obstacles[0].radius
    for mine, theirs in ((sc.agents[0], paper.agents[0]), (sc.agents[1], paper.agents[1])):
        assert mine.role == theirs.role
        assert (mine.k, mine.lam, mine.radius) == (theirs.k, theirs.lam, theirs.radius)


def test_r0_grows_with_the_fleet() -> None:
    radii = [region_radius(n, 0) for n in range(1, 400)]
    assert radii == sorted(radii) and radii[0] == gen.MIN_R0 == 6.0
    assert region_radius(25, 0) < region_radius(50, 0) < region_radius(100, 0)
    assert region_radius(50, 0) < region_radius(50, 20)
    # area rule: the disc holds 2N points at the lattice's density, R0 ~ sqrt(N)
    for n in (50, 100, 400):
        sites = math.pi * (region_radius(n, 0) - gen.RADIUS - gen.EDGE) ** 2 / gen.CELL_AREA
        assert sites * gen.FILL >= 2 * n
    assert scenario(agents=100).region.R0 == region_radius(100, 0) == 12.5


def test_the_horizon_covers_the_straight_line_time_and_the_fleet_converges() -> None:
    for seed in range(3):
        sc = scenario(agents=6, seed=seed)
        slowest = max(
            gen.convergence_time(math.dist(a.start, a.goal), a.k, sc.run.goal_tolerance)
            for a in sc.agents
        )
        assert sc.run.horizon >= max(60.0, 3 * slowest)
        res = run_sim(sc)
        assert res.reason == "all_reached" and res.ok
        assert res.steps * sc.run.dt <= sc.run.horizon / 2


def test_the_convergence_time_is_the_closed_form_of_u_equals_k_tanh_e() -> None:
    # integrate de/dt = -k tanh(e) and compare
    e, t, k, dt = 4.0, 0.0, 0.5, 1e-4
    while e > 0.05:
        e -= k * math.tanh(e) * dt
        t += dt
    assert gen.convergence_time(4.0, k) == pytest.approx(t, rel=1e-3)
    assert math.isfinite(gen.convergence_time(200.0, 1.0))


@pytest.mark.parametrize(
    ("options", "name"),
    [
        ({"agents": 50}, "gen-n50-s0"),
        ({"agents": 6, "obstacles": 2, "hears": "ring", "seed": 3}, "gen-n6-m2-ring-s3"),
        ({"agents": 6, "hears": 2, "leader": False, "seed": 1}, "gen-n6-k2-noleader-s1"),
        ({"agents": 9, "hears": 2, "pick": "nearest", "seed": 1}, "gen-n9-k2-nearest-s1"),
    ],
)
def test_the_run_name_follows_the_options(options: dict[str, Any], name: str) -> None:
    assert scenario(**options).run.name == name


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--agents", "70000"], "--agents: 70000 agents do not fit: ids run 1..N"),
        (["--agents", "-3"], "--agents: expected at least 1 agent (got -3)"),
        (["--agents", "0"], "--agents: expected at least 1"),
        (["--agents", "5", "--obstacles", "-1"], "--obstacles: expected a count of 0 or more"),
        (
            ["--agents", "1000", "--obstacles", "300000"],
            "--obstacles: 300000 obstacles do not fit",
        ),
        (
            ["--agents", "5", "--hears", "ring", "--pick", "nearest"],
            "--pick: nearest picks K others (--hears K or half); --hears ring picks no one",
        ),
        (["--agents", "5", "--hears", "5"], "--hears: K = 5 others, but with 5 agents"),
        (["--agents", "5", "--hears", "-1"], "--hears: expected a count K of 0 or more"),
        (
            ["--agents", "5", "--hears", "some"],
            '--hears: expected "all", "half", "ring" or a count K',
        ),
        (["--agents", "5", "--seed", "-1"], "--seed: expected a seed in 0..2**63-1"),
    ],
)
def test_a_request_that_cannot_be_met_exits_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], fragment: str
) -> None:
    out = tmp_path / "bad.toml"
    assert main(["gen", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fleet gen: error: ") and fragment in err, err
    assert "Traceback" not in err
    assert not out.exists()


def test_the_spec_forbids_unknown_options_and_names_fields_for_other_callers() -> None:
    with pytest.raises(BadInputError, match=r"sweep\.generate\.agent: Extra inputs"):
        parse_spec({"agent": 3}, name=lambda f: f"sweep.generate.{f}")
    with pytest.raises(BadInputError, match=r"--agents: Input should be a valid integer"):
        parse_spec({"agents": "5"})
    with pytest.raises(BadInputError, match="--hears"):
        parse_spec({"agents": 5, "hears": True})
    assert parse_spec({"agents": 5, "hears": 2}) == GenSpec(agents=5, hears=2)


@pytest.mark.parametrize(
    ("name", "agents", "hears", "run"),
    [
        ("fleet50.toml", 50, "all", "gen-n50-s0"),
        ("fleet100.toml", 100, "all", "gen-n100-s0"),
        ("fleet10k.toml", 10_000, "8", "gen-n10000-m3-k8-nearest-s0"),
    ],
)
def test_the_big_configs_are_a_regeneration_of_their_header(
    tmp_path: Path, name: str, agents: int, hears: str, run: str
) -> None:
    path = CONFIGS / name
    text = path.read_text(encoding="utf-8")
    command = shlex.split(text.splitlines()[0].removeprefix("#"))
    assert command[:2] == ["fleet", "gen"] and "--out" not in command
    assert command[command.index("--agents") + 1] == str(agents)
    assert command[command.index("--hears") + 1] == hears
    out = tmp_path / name
    assert main([*command[1:], "--out", str(out)]) == 0
    assert out.read_bytes() == path.read_bytes()
    sc = load_scenario(path)  # valid and feasible, by the checks on a grid
    assert len(sc.agents) == agents and sc.run.name == run
    assert_spaced(sc)
    if hears != "all":  # each follower hears its K nearest starts
        followers = sc.agents[1:]
        assert {len(a.hears) for a in followers} == {int(hears)}
    net = tomllib.loads(text)["network"]
    assert net["clock"] == "lockstep"
    assert net["ready_timeout"] >= 60.0 and net["command_timeout"] >= 5.0


@pytest.mark.parametrize("n", [2, 7, 30])
def test_hears_half_picks_a_random_half_of_the_others(n: int) -> None:
    sc = scenario(agents=n, hears="half", seed=4)
    followers = [a for a in sc.agents if a.role == "follower"]
    assert all(len(a.hears) == (n - 1) // 2 and a.id not in a.hears for a in followers)
    if n > 7:  # random picks, not the same half for everyone
        assert len({tuple(a.hears) for a in followers}) > 1


def test_models_are_drawn_per_agent_on_a_stream_of_their_own() -> None:
    """--models: each agent's robot from the list (all of them turn up in 30 agents); the
    rest of the scenario is the one-model scenario's; one model goes in [robot]; the default
    writes no model at all, as before."""
    from fleet.core.config import parse_scenario
    from fleet.gen import generate, parse_spec

    base = generate(parse_spec({"agents": 30, "seed": 4}))
    mixed = generate(parse_spec({"agents": 30, "seed": 4, "models": "unicycle,diff_drive,bicycle"}))
    assert "robot" not in base and all("model" not in a for a in base["agents"])
    assert parse_scenario(mixed).run.name == "gen-n30-uni_dd_car-s4"  # a valid run name
    every = parse_spec({"agents": 4, "models": ",".join(ROBOT_MODELS)})
    assert parse_scenario(generate(every)).run.name == "gen-n4-uni_dd_car_di-s0"
    models = [a.pop("model") for a in mixed["agents"]]
    assert set(models) == {"unicycle", "diff_drive", "bicycle"}
    assert mixed["agents"] == base["agents"]
    sc = parse_scenario(generate(parse_spec({"agents": 30, "seed": 4, "models": "bicycle"})))
    assert {sc.robot_of(i).model for i in sc.ids} == {"bicycle"}
    with pytest.raises(BadInputError, match="--models: unknown robot model 'tank'"):
        parse_spec({"agents": 3, "models": "unicycle,tank"})
