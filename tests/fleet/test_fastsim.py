"""The fast engine (fleet.fast) against the scalar reference (fleet.sim.run_sim).

Every step's commands (u, omega, V, phi), poses and constraint values (each agent's least c,
the near pairs' c) must agree to 1e-9 and the status flags, the near pairs, the heard lists (the
neighbours each agent used: what the engines hand the record, captured by a sink, and what it
keeps of them, their count and the oldest one's age) and their ages, links and stopped agents
must be the same, over whole runs, with the same outcome (steps, reason, events, goals reached,
per-link statistics). Where the agents' neighbour memory holds a position out of range
(agent/memory.py), the records must be the same bit for bit. Both backends: numpy always,
numba when it is installed.
"""

from __future__ import annotations

import importlib.util
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from fleet.cli import main
from fleet.core.config import Scenario, load_scenario, loads_scenario, parse_scenario
from fleet.core.errors import BadInputError
from fleet.core.wire import Event, Step
from fleet.fast.engine import run_fast
from fleet.record import viewer_sinks
from fleet.record.reader import read_record
from fleet.record.writer import Recorder
from fleet.sim import SimResult, choose_engine, run_sim, simulate

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
TOL = 1e-9

HAVE_NUMBA = importlib.util.find_spec("numba") is not None
#: numba's reason to skip (on CI, tests/conftest.py makes a skip a failure): its test ids are
#: there whether it is installed or not, so the compiled kernel never goes untested unseen
NO_NUMBA = "numba is not installed (pip install -e '.[test]' brings it)"
needs_numba = pytest.mark.skipif(not HAVE_NUMBA, reason=NO_NUMBA)
#: both backends, always: the numba one skipped (with its reason) where it cannot import
BACKENDS = ["numpy", pytest.param("numba", marks=needs_numba, id="numba")]
#: the backends that can run here, for loops inside a test
RUNNABLE = ["numpy", "numba"] if HAVE_NUMBA else ["numpy"]


def crowd(
    n: int,
    *,
    horizon: float = 30.0,
    controller: dict[str, Any] | None = None,
    stop_when_done: bool = True,
    sensing: dict[str, Any] | None = None,
    near_c: float | None = None,
) -> Scenario:
    """``n`` agents on a circle, each bound for a point across it (turned a little, so that
    they do not all meet at the centre), an obstacle in the middle; agent 1 leads and hears
    nobody, every other agent hears everyone."""
    ring = max(3.0, 0.9 * n / (2.0 * math.pi))
    agents = []
    for i in range(n):
        a = 2.0 * math.pi * i / n
        g = a + math.pi + 0.35
        agents.append(
            {
                "id": i + 1,
                "role": "leader" if i == 0 else "follower",
                "start": [ring * math.cos(a), ring * math.sin(a)],
                "goal": [0.85 * ring * math.cos(g), 0.85 * ring * math.sin(g)],
                "radius": 0.2,
                "k": 0.5 if i == 0 else 1.0,
                "lambda": 5.0,
                "hears": [] if i == 0 else "all",
            }
        )
    doc: dict[str, Any] = {
        "run": {
            "name": f"crowd{n}",
            "horizon": horizon,
            "dt": 0.01,
            "stop_when_done": stop_when_done,
        },
        "controller": controller or {},
        "region": {"center": [0.0, 0.0], "R0": ring + 2.0},
        "obstacles": [{"center": [0.1, -0.1], "radius": 0.3}],
        "agents": agents,
    }
    if sensing:
        doc["sensing"] = sensing
    if near_c is not None:
        doc["record"] = {"near_c": near_c}
    return parse_scenario(doc)


def flicker(
    n: int,
    *,
    R0: float = 1.6,
    ring: float = 3.0,
    timeout: float = 0.5,
    controller: dict[str, Any] | None = None,
    sensing: dict[str, Any] | None = None,
    horizon: float = 8.0,
) -> Scenario:
    """``n`` agents on a ring crossing it, none kept inside O, whose range 2 R0 is less than
    the ring's radius: links drop and come back all run long, and the neighbour memory holds
    the last position of each neighbour out of range for ``timeout`` s ([network]
    neighbour_timeout). Agent 1 leads and hears nobody, every other agent hears everyone."""
    agents = []
    for i in range(n):
        a = 2.0 * math.pi * i / n
        g = a + math.pi + 0.5
        agents.append(
            {
                "id": i + 1,
                "role": "leader" if i == 0 else "follower",
                "start": [ring * math.cos(a), ring * math.sin(a)],
                "goal": [0.9 * ring * math.cos(g), 0.9 * ring * math.sin(g)],
                "radius": 0.2,
                "k": 1.0,
                "lambda": 5.0,
                "proximity": False,
                "hears": [] if i == 0 else "all",
            }
        )
    doc: dict[str, Any] = {
        "run": {"name": f"flicker{n}", "horizon": horizon, "dt": 0.01},
        "controller": controller or {},
        "region": {"center": [0.0, 0.0], "R0": R0},
        "agents": agents,
        "network": {"neighbour_timeout": timeout},
    }
    if sensing:
        doc["sensing"] = sensing
    return parse_scenario(doc)


@dataclass
class Frames:
    """What an engine handed its record at every step that the record does not keep whole:
    each agent's heard list and ages, the links up, the agents stopped (a sink's view)."""

    channels: tuple[()] = ()
    k: list[int] = field(default_factory=list)
    heard: list[list[list[int]]] = field(default_factory=list)
    age_steps: list[list[list[int]]] = field(default_factory=list)
    links: list[list[bool]] = field(default_factory=list)
    stopped: list[list[int]] = field(default_factory=list)

    def step(self, step: Step, t_ns: int) -> list[Any]:
        self.k.append(step.k)
        self.heard.append(step.heard)
        self.age_steps.append(step.age_steps)
        self.links.append(step.links)
        self.stopped.append(step.stopped)
        return []

    def event(self, ev: Event, t_ns: int) -> list[Any]:
        return []

    def wants(self, k: int) -> bool:
        return True

    def last(self) -> list[Any]:
        return []


def held_ages(frames: Frames) -> int:
    """How many positions the agents used out of range over a run (age > 0)."""
    return sum(1 for step in frames.age_steps for ages in step for age in ages if age > 0)


def _run(sc: Scenario, path: Path, backend: str | None) -> tuple[SimResult, Any, Frames]:
    frames = Frames()
    with Recorder(path, sc, sinks=[*viewer_sinks(sc), frames]) as rec:
        res = run_sim(sc, rec) if backend is None else run_fast(sc, rec, backend=backend)
        rec.finish(reason=res.reason)
    return res, read_record(path), frames


def assert_agree(sc: Scenario, tmp_path: Path, backend: str) -> SimResult:
    """Run ``sc`` with both engines, recording, and compare step by step."""
    ref, a, fa = _run(sc, tmp_path / "scalar.mcap", None)
    res, b, fb = _run(sc, tmp_path / f"{backend}.mcap", backend)
    assert (res.steps, res.reason) == (ref.steps, ref.reason)
    assert res.monitor.counts == ref.monitor.counts
    assert res.ok == ref.ok
    assert [e <= sc.run.goal_tolerance for e in res.final_errors] == [
        e <= sc.run.goal_tolerance for e in ref.final_errors
    ]
    assert res.final_errors == pytest.approx(ref.final_errors, abs=TOL)
    assert len(a.steps) == len(b.steps) == ref.steps
    assert fa.k == fb.k == a.steps.k.tolist()
    for n, k in enumerate(fa.k):
        assert fa.heard[n] == fb.heard[n] and fa.links[n] == fb.links[n], f"links at step {k}"
        assert fa.age_steps[n] == fb.age_steps[n], f"ages at step {k}"
        assert fa.stopped[n] == fb.stopped[n], f"stopped at step {k}"
    # every column but the floats exactly (status, heard, oldest, stopped, the near pairs);
    # the floats (poses, commands, least c and the near pairs' c) within TOL
    assert a.steps.differences(b.steps, tol=TOL) == []
    worst = 0.0
    for name in ("x", "y", "u", "omega", "V", "phi", "min_c_agents", "near_c"):
        u, v = getattr(a.steps, name), getattr(b.steps, name)
        fin = np.isfinite(u) & np.isfinite(v)
        assert (np.isfinite(u) == np.isfinite(v)).all(), name
        worst = max(worst, float(np.abs(u[fin] - v[fin]).max(initial=0.0)))
    assert worst <= TOL, f"largest difference {worst:g}"
    key = [(e.step, e.kind, e.agents, e.obstacle, e.cause, e.data) for e in a.events]
    assert key == [(e.step, e.kind, e.agents, e.obstacle, e.cause, e.data) for e in b.events]
    assert [e.hearing for e in a.events] == [e.hearing for e in b.events]
    assert a.summary is not None and b.summary is not None
    assert (a.summary.steps, a.summary.reason) == (b.summary.steps, b.summary.reason)
    assert res.link_stats == ref.link_stats
    # the links that were in range at some step: every allowed one, in these scenarios
    assert [st.link for st in res.link_stats] == list(sc.hearing_pairs())
    return res


def assert_same(sc: Scenario, tmp_path: Path, backend: str) -> tuple[Any, Frames]:
    """Both engines' records, what they handed them and per-link statistics, the same bit
    for bit (and the fast engine's outcome without a recorder); the scalar engine's record
    and frames."""
    ref, a, fa = _run(sc, tmp_path / "scalar.mcap", None)
    res, b, fb = _run(sc, tmp_path / f"{backend}.mcap", backend)
    assert len(a.steps) == len(b.steps)
    assert a.steps.differences(b.steps) == []
    assert fa == fb
    assert a.events == b.events
    assert res.link_stats == ref.link_stats
    bare = run_fast(sc, backend=backend)
    assert (bare.steps, bare.reason, bare.monitor.counts) == (
        ref.steps,
        ref.reason,
        ref.monitor.counts,
    )
    assert bare.final_errors == ref.final_errors
    assert bare.link_stats == ref.link_stats
    return a, fa


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", ["paper", "collision", "out_of_range"])
def test_the_configs_agree(name: str, backend: str, tmp_path: Path) -> None:
    sc = load_scenario(CONFIGS / f"{name}.toml")
    res = assert_agree(sc, tmp_path, backend)
    if name == "collision":
        assert res.monitor.counts["violation"] >= 1
    if name == "out_of_range":
        assert res.monitor.counts["link_drop"] >= 1
        # the follower keeps using the leader's last position for neighbour_timeout = 0.5 s
        (stat,) = res.link_stats
        assert stat.link == (2, 1) and stat.lost == stat.blocked == 0
        assert stat.max_age == pytest.approx(0.5) and stat.sent == stat.delivered > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_neighbour_out_of_range_is_held_the_same(backend: str, tmp_path: Path) -> None:
    """configs/out_of_range.toml: after the link drops, the follower avoids the leader's last
    position for neighbour_timeout (and moves differently for it), then forgets it."""
    sc = load_scenario(CONFIGS / "out_of_range.toml")
    a, frames = assert_same(sc, tmp_path, backend)
    drop = next(e.step for e in a.events if e.kind == "link_drop")
    hold = round(sc.network.neighbour_timeout / sc.run.dt)
    heard = [h[1] for h in frames.heard]
    assert heard[: drop + hold] == [[1]] * (drop + hold)
    assert heard[drop + hold :] == [[]] * (len(heard) - drop - hold)
    assert frames.links[drop] == [False] and frames.age_steps[drop][1] == [1]
    assert held_ages(frames) == hold
    # what the record keeps of it: the follower used one position, then none; its age
    counts = a.steps.heard[:, 1].tolist()
    assert counts == [1] * (drop + hold) + [0] * (len(heard) - drop - hold)
    assert a.steps.oldest[drop, 1] == 1 and a.steps.oldest[drop + hold, 1] == -1


FLICKER = [
    {},
    {"timeout": 0.05},
    {"timeout": 0.013},  # one step old is used, two are not
    {"R0": 1.4, "controller": {"barrier": "inverse", "delta": 3.0}},
    {"sensing": {"position_noise": 0.02}},
    {"R0": 0.19, "ring": 1.5, "timeout": 2.0},  # a range shorter than a collision
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("kw", FLICKER, ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()))
def test_links_that_come_and_go_are_held_the_same(
    kw: dict[str, Any], backend: str, tmp_path: Path
) -> None:
    sc = flicker(10, **kw)
    a, frames = assert_same(sc, tmp_path, backend)
    kinds = {e.kind for e in a.events}
    assert {"link_drop", "link_restored"} <= kinds
    assert held_ages(frames) > 0
    assert int(a.steps.oldest.max()) > 0  # and the record says so
    if sc.region.R0 < 0.2:
        assert "violation" in kinds
        assert bool((a.steps.status & 4).any())  # OVERSHOOT


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_crowd_agrees_over_a_whole_run(backend: str, tmp_path: Path) -> None:
    sc = crowd(24, horizon=20.0)
    res = assert_agree(sc, tmp_path, backend)
    assert res.steps > 500


OPTIONS = [
    {"delta": 1.0},
    {"delta": 4.0, "barrier": "inverse"},
    {"phi_dot": "zero"},
    {"hold_gradient": 1e-3},
]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("controller", OPTIONS, ids=lambda c: ",".join(map(str, c.values())))
def test_controller_options_agree(controller: dict[str, Any], backend: str, tmp_path: Path) -> None:
    assert_agree(crowd(12, horizon=4.0, controller=controller), tmp_path, backend)


@pytest.mark.parametrize("backend", BACKENDS)
def test_traps_agree(backend: str, tmp_path: Path) -> None:
    """Overlapping starts (OVERSHOOT from step 0), a goal under a neighbour's start and a
    goal blocked by the obstacle (BLOCKED_GOAL), an agent with no constraint at all."""
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8")
    text = text.replace("horizon = 60.0", "horizon = 6.0")
    text = text.replace("start = [-2.0, -2.0]", "start = [-2.1, 3.9]")  # agent 3 on agent 2
    text = text.replace("goal = [-4.0, 3.0]", "goal = [-2.0, -2.0]")  # agent 4's goal ...
    text = text.replace("start = [-5.0, -1.0]", "start = [-2.0, -2.1]")  # ... under agent 1
    text = text.replace("goal = [-4.0, -3.0]", "goal = [-3.0, -1.1]")  # on the obstacle
    sc = loads_scenario(text, feasible=False)
    res = assert_agree(sc, tmp_path, backend)
    statuses = read_record(tmp_path / "scalar.mcap").steps.status
    assert bool((statuses & 4).any()) and bool((statuses & 2).any())
    assert res.monitor.counts["violation"] >= 1


@pytest.mark.parametrize("backend", BACKENDS)
def test_position_noise_agrees(backend: str, tmp_path: Path) -> None:
    """The same draws from the same seeded stream, in the world's order."""
    sc = crowd(10, horizon=3.0, sensing={"position_noise": 0.02})
    assert_agree(sc, tmp_path, backend)
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8").replace("seed = 0", "seed = 5")
    assert_agree(loads_scenario(text + "\n[sensing]\nposition_noise = 0.01\n"), tmp_path, backend)


@needs_numba
def test_the_threaded_commands_agree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from fleet.fast import engine

    monkeypatch.setattr(engine, "PARALLEL_AGENTS", 2)
    assert_agree(crowd(12, horizon=3.0), tmp_path, "numba")
    assert held_ages(assert_same(flicker(10, horizon=4.0), tmp_path, "numba")[1]) > 0


@needs_numba
def test_the_threaded_loop_with_everything_agrees(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The loop with everything but the air across threads (kernel.run_all_par: the link
    model, a fault, safe; a test of its own: it compiles apart)."""
    from fleet.fast import engine

    monkeypatch.setattr(engine, "PARALLEL_AGENTS", 2)
    sc = with_faults(
        with_law(crowd(9, horizon=3.0), "safe"),
        [{"kind": "freeze", "at": 1.0, "agent": 4, "duration": 0.5}],
        {"loss": 0.1, "latency": 0.02},
    )
    assert_agree(sc, tmp_path, "numba")


def test_fleet_sim_reports_what_it_wrote(tmp_path: Path) -> None:
    """``fleet sim`` prints the report of the messages it kept: the same as reading them."""
    from fleet.record.keeping import KeepingRecorder
    from fleet.report import summarize

    for name in ("collision", "out_of_range"):
        sc = load_scenario(CONFIGS / f"{name}.toml")
        for engine in ("scalar", "fast"):
            path = tmp_path / f"{name}-{engine}.mcap"
            rec = KeepingRecorder(path, sc, mode="sim", toml_text="x", sinks=viewer_sinks(sc))
            with rec:
                res = simulate(sc, rec, engine=engine)
                rec.finish(reason=res.reason)
            data = rec.record_data()
            assert data is not None
            assert summarize(data) == summarize(read_record(path))


@needs_numba
def test_the_analytic_phi_dot_agrees(tmp_path: Path) -> None:
    """lbf_eval on dual numbers, neighbours' velocities from successive heard positions."""
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8")
    text = text.replace('"finite_difference"', '"analytic"').replace("60.0", "8.0")
    assert_agree(loads_scenario(text), tmp_path, "numba")
    controller = {"phi_dot": "analytic", "barrier": "inverse", "delta": 3.0}
    sensing = {"position_noise": 0.02}
    assert_agree(crowd(10, horizon=3.0, controller=controller, sensing=sensing), tmp_path, "numba")
    # a held neighbour stands still: velocity 0 from its successive (equal) positions
    _, frames = assert_same(flicker(10, controller={"phi_dot": "analytic"}), tmp_path, "numba")
    assert held_ages(frames) > 0


def test_auto_falls_back_and_fast_refuses_what_it_cannot_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    analytic = crowd(30, controller={"phi_dot": "analytic"})
    assert choose_engine(crowd(30), "auto") == "fast"
    assert choose_engine(crowd(30), "scalar") == "scalar"
    assert choose_engine(crowd(2, horizon=1.0), "auto") == "scalar"  # too little work
    with pytest.raises(BadInputError, match="--engine"):
        choose_engine(crowd(4), "fastest")
    # without numba the analytic phi-dot is the scalar engine's alone
    real_find_spec = importlib.util.find_spec

    def no_numba(name: str, *args: Any) -> Any:
        return None if name == "numba" else real_find_spec(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", no_numba)
    assert choose_engine(crowd(30), "auto") == "fast"
    assert choose_engine(analytic, "auto") == "scalar"
    with pytest.raises(BadInputError, match=r'phi_dot = "analytic"'):
        choose_engine(analytic, "fast")
    # on the command line: exit 2, naming the option, and no record written
    cfg = tmp_path / "analytic.toml"
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8")
    cfg.write_text(text.replace('"finite_difference"', '"analytic"'), encoding="utf-8")
    out = tmp_path / "a.mcap"
    assert main(["sim", str(cfg), "--engine", "fast", "--out", str(out), "--quiet"]) == 2
    assert not out.exists()
    with pytest.raises(BadInputError, match="analytic"):
        run_fast(analytic, backend="numpy")


LOSSY = "\n[links]\nloss = 0.1\n"
FAULTY = '\n[[faults]]\nkind = "freeze"\nat = 1.0\nagent = 2\nduration = 0.5\n'


@pytest.mark.parametrize(("extra", "option"), [(LOSSY, "[links]"), (FAULTY, "[[faults]]")])
def test_the_link_model_and_faults_need_numba(
    extra: str, option: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``[links]`` and ``[[faults]]`` run on the fast engine with numba; without it auto runs
    the scalar engine, and ``--engine fast`` is bad input naming the option (exit 2, no
    record)."""
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8") + extra
    sc = loads_scenario(text)
    big = crowd(30)
    big = big.model_copy(update={"links": sc.links, "faults": sc.faults})
    if HAVE_NUMBA:
        assert choose_engine(big, "auto") == "fast"
    with pytest.raises(BadInputError, match=re.escape(option)):
        run_fast(sc, backend="numpy")
    real_find_spec = importlib.util.find_spec

    def no_numba(name: str, *args: Any) -> Any:
        return None if name == "numba" else real_find_spec(name, *args)

    monkeypatch.setattr(importlib.util, "find_spec", no_numba)
    assert choose_engine(big, "auto") == "scalar"
    assert choose_engine(big, "scalar") == "scalar"
    with pytest.raises(BadInputError, match=re.escape(option)):
        choose_engine(sc, "fast")
    cfg = tmp_path / "paper.toml"
    cfg.write_text(text, encoding="utf-8")
    out = tmp_path / "a.mcap"
    assert main(["sim", str(cfg), "--engine", "fast", "--out", str(out), "--quiet"]) == 2
    assert not out.exists()


@needs_numba
@pytest.mark.parametrize(("seed", "i", "j"), [(0, 1, 2), (7, 12, 3), (2**40 + 3, 5, 1)])
def test_a_link_stream_in_the_kernel_is_pythons_random(seed: int, i: int, j: int) -> None:
    """kernel.mt_random from a link's state draws what random.Random.random draws, across
    several of MT19937's twists, from the start and from the middle of the stream."""
    from fleet.fast import kernel
    from world.radio import link_stream

    py = link_stream(seed, i, j)
    for _ in range(2):
        state = np.array([py.getstate()[1]], dtype=np.int64)
        mt, mti = np.ascontiguousarray(state[:, :624]), state[:, 624].copy()
        out = np.zeros(1500)
        kernel.mt_draws(mt, mti, 0, out)
        assert out.tolist() == [py.random() for _ in range(1500)]
        py.random()  # the next start is mid-twist


#: every option of the link model, alone and together ([links] in TOML; a link override)
LINK_OPTIONS: list[dict[str, Any]] = [
    {"loss": 0.3},
    {"burst_loss": 0.2, "burst_length": 4.0},
    {"edge_loss": 0.8, "edge_start": 0.3},
    {"latency": 0.03},
    {"latency": 0.01, "jitter": 0.04},
    {"loss": 0.1, "latency": 0.02, "jitter": 0.01, "burst_loss": 0.05, "edge_loss": 0.5},
    {"overrides": [{"link": [3, 1], "loss": 0.9}, {"link": [2, 5], "latency": 0.05}]},
]


def with_links(sc: Scenario, links: dict[str, Any]) -> Scenario:
    doc = sc.model_dump(mode="json", by_alias=True, exclude_unset=True)
    doc["links"] = links
    return parse_scenario(doc)


@needs_numba
@pytest.mark.parametrize("links", LINK_OPTIONS, ids=lambda d: ",".join(d))
def test_the_link_model_agrees(links: dict[str, Any], tmp_path: Path) -> None:
    """The fast engine's radio loses, delays and reorders the same messages as
    world/radio.py: every step's commands and heard lists, the events, the per-link counts."""
    res = assert_agree(with_links(crowd(8, horizon=6.0), links), tmp_path, "numba")
    lost = sum(st.lost for st in res.link_stats)
    assert lost > 0 or "latency" in links
    _a, frames = assert_same(with_links(flicker(8, horizon=5.0), links), tmp_path, "numba")
    assert held_ages(frames) > 0


@needs_numba
def test_the_link_model_with_noise_and_many_messages_in_flight_agrees(tmp_path: Path) -> None:
    """Noise drawn per message sent, and more messages in flight than the engine makes room
    for at first (it makes more): still the scalar engine's run."""
    from fleet.fast.arrays import IN_FLIGHT_PER_LINK

    sc = with_links(
        crowd(6, horizon=3.0, sensing={"position_noise": 0.01}),
        {"latency": 0.2, "jitter": 0.05, "loss": 0.1},
    )
    res = assert_agree(sc, tmp_path, "numba")
    flying = sum(st.sent - st.delivered - st.lost for st in res.link_stats)
    assert flying > IN_FLIGHT_PER_LINK * len(res.link_stats) + 64


#: the medium (world/medium.py), each option alone and with the link model: duplicates,
#: line of sight past the crowd's obstacle (blocked, or costing dB off the SNR), path loss
#: with and without shadowing; the SNR threshold puts the path loss's own range (4.8 m)
#: inside the crowd's distances (up to 6 m)
MEDIUM_OPTIONS: list[dict[str, Any]] = [
    {"duplicate": 0.3},
    {"duplicate": 0.2, "latency": 0.02, "jitter": 0.03},
    {"line_of_sight": "block"},
    {
        "line_of_sight": "attenuate", "obstacle_loss_db": 15.0, "pathloss": "log_distance",
        "snr_min_db": 60.0,
    },
    {
        "pathloss": "log_distance", "shadowing_db": 8.0, "shadowing_distance": 2.0,
        "snr_min_db": 60.0,
    },
    {
        "loss": 0.1, "latency": 0.02, "jitter": 0.01, "burst_loss": 0.05, "duplicate": 0.2,
        "line_of_sight": "attenuate", "pathloss": "log_distance", "shadowing_db": 6.0,
        "snr_min_db": 60.0, "overrides": [{"link": [3, 1], "latency": 0.05}],
    },
]  # fmt: skip


@needs_numba
@pytest.mark.parametrize("links", MEDIUM_OPTIONS, ids=lambda d: ",".join(d))
def test_the_medium_agrees(links: dict[str, Any], tmp_path: Path) -> None:
    """The fast engine's medium blocks, weakens, shadows and copies the same messages as
    world/medium.py and world/radio.py: every step's commands and heard lists, the events,
    the per-link counts (blocked_los, duplicated, the mean SNR and delay among them)."""
    res = assert_agree(with_links(crowd(8, horizon=6.0), links), tmp_path, "numba")
    stats = res.link_stats
    assert all(st.mean_delay is not None for st in stats if st.delivered)
    if "duplicate" in links:
        assert sum(st.duplicated for st in stats) > 0
    if links.get("line_of_sight") == "block":
        assert sum(st.blocked_los for st in stats) > 0
    if "pathloss" in links:
        assert all(st.mean_snr_db is not None for st in stats if st.sent)
        assert sum(st.lost for st in stats) > 0
    else:
        assert all(st.mean_snr_db is None for st in stats)
    _a, frames = assert_same(with_links(flicker(8, horizon=5.0), links), tmp_path, "numba")
    assert held_ages(frames) > 0


@needs_numba
def test_duplicates_with_many_messages_in_flight_agree(tmp_path: Path) -> None:
    """Copies in flight beside their originals, more than the engine makes room for at first:
    still the scalar engine's run."""
    from fleet.fast.arrays import IN_FLIGHT_PER_LINK

    sc = with_links(
        crowd(6, horizon=3.0), {"latency": 0.2, "jitter": 0.05, "duplicate": 0.8, "loss": 0.1}
    )
    res = assert_agree(sc, tmp_path, "numba")
    flying = sum(st.sent - st.delivered - st.lost for st in res.link_stats)
    assert flying > IN_FLIGHT_PER_LINK * len(res.link_stats) + 64
    assert sum(st.duplicated for st in res.link_stats) > flying


#: the air (world/air.py) on the fast engine: bit errors alone; a radio too slow for a
#: broadcast a step (30 kbit/s: ~16 ms of air a broadcast, dt = 10 ms), whose queue fills and
#: drops, with more broadcasts waiting than the engine makes room for at first; unslotted
#: ALOHA; CSMA with its back-offs; and everything together
AIR_OPTIONS: list[dict[str, Any]] = [
    {"ber": 1e-3},
    {"bitrate": 30e3, "mac": "none", "queue": 3},
    {"bitrate": 30e3, "mac": "none", "queue": 40, "latency": 0.01},
    {"bitrate": 250e3, "mac": "aloha"},
    {"bitrate": 250e3, "mac": "csma", "header_bytes": 100},
    {
        "bitrate": 100e3, "mac": "csma", "queue": 4, "ber": 1e-4, "latency": 0.01,
        "jitter": 0.01, "duplicate": 0.2, "line_of_sight": "block", "pathloss": "log_distance",
        "shadowing_db": 6.0, "snr_min_db": 60.0, "loss": 0.05,
    },
]  # fmt: skip


@needs_numba
@pytest.mark.parametrize(
    "links", AIR_OPTIONS, ids=lambda d: ",".join(f"{k}={v}" for k, v in d.items())
)
def test_the_air_agrees(links: dict[str, Any], tmp_path: Path) -> None:
    """The fast engine's air queues, times, collides and corrupts the same broadcasts as
    world/air.py and world/radio.py, on the same streams: every step's commands and heard
    lists, the events (the silent links' causes, from the air's fates, among them), the
    per-link counts (collided, corrupted, queued_drop, the mean delay)."""
    res = assert_agree(with_links(crowd(8, horizon=4.0), links), tmp_path, "numba")
    stats = res.link_stats
    if "ber" in links:
        assert sum(st.corrupted for st in stats) > 0
    if links.get("mac") in ("aloha", "csma"):
        assert sum(st.collided for st in stats) > 0
    if links.get("bitrate", 1e9) < 50e3:
        assert sum(st.queued_drop for st in stats) > 0
        # waiting in the queue: at least a step on average
        assert min(st.mean_delay or 0.0 for st in stats if st.delivered) > 0.01
    assert_same(with_links(flicker(8, horizon=4.0), links), tmp_path, "numba")


@needs_numba
def test_the_air_with_faults_agrees(tmp_path: Path) -> None:
    """Radios that go off (frozen, killed, blacked out) with broadcasts queued and on the air,
    csma's tries pending, and position noise drawn per message in the order the broadcasts
    end: the same runs."""
    links = {"bitrate": 60e3, "mac": "csma", "queue": 5, "latency": 0.02, "ber": 1e-4}
    noisy = crowd(8, horizon=4.0, sensing={"position_noise": 0.01})
    res = assert_agree(with_faults(noisy, FAULTS["all"], links), tmp_path, "numba")
    assert sum(st.blocked for st in res.link_stats) > 0
    assert sum(st.collided for st in res.link_stats) > 0


#: [links] trace rows over the crowd's links (i hears j): a link that goes bad and comes
#: back, one that gets slow, rows at one time (the last wins), a row at t = 0, a row
#: between two steps (it holds from the next one), and one over a link with an override
TRACE: list[dict[str, Any]] = [
    {"t": 0.0, "link": [2, 1], "latency": 0.04},
    {"t": 0.5, "link": [3, 1], "loss": 0.9},
    {"t": 0.5, "link": [3, 1], "loss": 1.0},
    {"t": 1.5, "link": [3, 1], "loss": 0.0},
    {"t": 0.7, "link": [4, 2], "latency": 0.1, "jitter": 0.05},
    {"t": 1.2345, "link": [5, 6], "loss": 0.5},
    {"t": 2.0, "link": [2, 1], "latency": 0.0},
    {"t": 1.0, "link": [6, 3], "jitter": 0.02},
]


@needs_numba
@pytest.mark.parametrize("model", [{}, {"loss": 0.1, "burst_loss": 0.05, "duplicate": 0.2}])
def test_a_replayed_trace_agrees(model: dict[str, Any], tmp_path: Path) -> None:
    """[links] trace on the fast engine: each traced link takes its rows' values at the step
    world/radio.py does (the same messages lost and delayed), over the perfect radio's
    values and the link model's; the replay makes its mark on the counts."""
    links = {**model, "trace": TRACE, "overrides": [{"link": [6, 3], "latency": 0.03}]}
    sc = with_links(crowd(8, horizon=3.0), links)
    res = assert_agree(sc, tmp_path, "numba")
    by = {st.link: st for st in res.link_stats}
    assert by[(3, 1)].lost > 0.3 * by[(3, 1)].sent  # all lost for 1 s of 3
    assert by[(4, 2)].delivered < by[(4, 2)].sent  # still in flight at the end
    assert_same(with_links(flicker(8, horizon=3.0), links), tmp_path, "numba")


def with_clocks(sc: Scenario, clocks: dict[int, tuple[float, float]]) -> Scenario:
    """``sc`` with these agents' clocks skewed: id -> (clock_offset s, clock_drift_ppm)."""
    doc = sc.model_dump(mode="json", by_alias=True, exclude_unset=True)
    for a in doc["agents"]:
        if a["id"] in clocks:
            a["clock_offset"], a["clock_drift_ppm"] = clocks[a["id"]]
    return parse_scenario(doc)


#: clocks ahead and behind by more than the neighbour timeout's share, and drifting: some
#: positions look older than they are (dropped early), some newer (stamped in the hearer's
#: future: age 0)
CLOCKS = {2: (0.05, 0.0), 3: (-0.08, 200.0), 5: (0.0, -3000.0), 6: (0.3, 50.0)}


@needs_numba
@pytest.mark.parametrize(
    ("links", "law"),
    [
        ({}, "paper"),
        ({"loss": 0.1, "latency": 0.03, "jitter": 0.02}, "paper"),
        ({}, "safe"),
        ({"latency": 0.02}, "cbf_qp"),
    ],
    ids=["perfect", "link model", "safe", "cbf_qp"],
)
def test_skewed_clocks_agree(links: dict[str, Any], law: str, tmp_path: Path) -> None:
    """Skewed clocks on the fast engine: each position stamped by its sender's clock and aged
    by its hearer's, as agent/memory.py does: the same ages (the record's, the monitor's and
    the safe law's), the same positions held and dropped."""
    base = with_law(crowd(8, horizon=4.0), law) if law != "paper" else crowd(8, horizon=4.0)
    sc = with_clocks(with_links(base, links), CLOCKS)
    _ref, a, _fa = _run(sc, tmp_path / "ref.mcap", None)
    assert_agree(sc, tmp_path, "numba")
    plain = with_links(base, links)
    _ref2, b, _fb = _run(plain, tmp_path / "plain.mcap", None)
    assert a.steps.differences(b.steps) != []  # the clocks change the run
    short = {"network": {"neighbour_timeout": 0.1}}
    doc = flicker(8, horizon=4.0).model_dump(mode="json", by_alias=True, exclude_unset=True)
    assert_same(
        with_clocks(with_links(parse_scenario({**doc, **short}), links), CLOCKS), tmp_path, "numba"
    )


def with_law(sc: Scenario, law: str, safe: dict[str, Any] | None = None, **doc: Any) -> Scenario:
    d = sc.model_dump(mode="json", by_alias=True, exclude_unset=True)
    d.setdefault("controller", {})["law"] = law
    if safe is not None:
        d["controller"]["safe"] = safe
    d.update(doc)
    return parse_scenario(d)


SAFE_OPTIONS: list[dict[str, Any]] = [
    {},
    {"clamp": False},
    {"escape": False, "gamma": 0.3, "margin": 0.05},
    {"stall": False, "escape_hold": 0.0, "closing_speed": 0.0},
    {"stall_time": 0.5, "stall_progress": 0.2, "circulate_time": 0.7, "one_way_margin": 0.3},
]


@needs_numba
@pytest.mark.parametrize("safe", SAFE_OPTIONS, ids=lambda d: ",".join(d) or "defaults")
def test_the_safe_law_agrees(safe: dict[str, Any], tmp_path: Path) -> None:
    """``law = "safe"`` on the fast engine: the escape (followers flee the leader, which does
    not hear them), the stall recovery, the clamp and backing out make the commands
    agent.safe.SafeLaw makes, step by step, with every part switched off in turn."""
    seen = 0
    backing = False
    for n, sc in enumerate([crowd(12, horizon=8.0), flicker(8, horizon=5.0, R0=2.2)]):
        d = tmp_path / str(n)
        d.mkdir()
        ref = assert_agree(with_law(sc, "safe", safe), d, "numba")
        steps = read_record(d / "scalar.mcap").steps
        for bit in (512, 1024, 2048):  # CLAMPED, ESCAPING, CIRCULATING
            seen |= bit if bool((steps.status & bit).any()) else 0
        backing = backing or bool((((steps.status & 1024) > 0) & (steps.u < 0.0)).any())
        assert ref.steps > 100
    want = (512 if safe.get("clamp", True) else 0) | (1024 if safe.get("escape", True) else 0)
    want |= 2048 if "stall_time" in safe else 0  # a stall soon enough to circulate
    assert seen & want == want
    assert backing == bool(safe.get("escape", True))


@needs_numba
def test_the_cbf_qp_law_agrees(tmp_path: Path) -> None:
    """``law = "cbf_qp"`` on the fast engine: the nominal, the closed-form QP (constraints
    active), its infeasible stop and the deaf leader's estimated velocity make the commands
    agent.cbf_qp.CbfQpLaw makes, step by step."""
    seen = 0
    for n, sc in enumerate([crowd(12, horizon=6.0), flicker(8, horizon=4.0, R0=2.2)]):
        d = tmp_path / str(n)
        d.mkdir()
        assert_agree(with_law(sc, "cbf_qp"), d, "numba")
        status = read_record(d / "scalar.mcap").steps.status
        for bit in (128, 256):  # CBF_ACTIVE, CBF_INFEASIBLE
            seen |= bit if bool((status & bit).any()) else 0
    assert seen & 128


@needs_numba
@settings(max_examples=200, derandomize=True, deadline=None, database=None)
@given(
    rows=st.lists(
        st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0), st.floats(-2.0, 4.0)),
        min_size=1,
        max_size=12,
    ),
    nx=st.floats(-4.0, 4.0),
    ny=st.floats(-4.0, 4.0),
)
def test_the_kernels_qp_is_the_laws_bit_for_bit(
    rows: list[tuple[float, float, float]], nx: float, ny: float
) -> None:
    from agent.cbf_qp import project
    from fleet.fast import kernel

    ax, ay, b = (np.array([r[q] for r in rows]) for q in range(3))
    ok, x, y = kernel.cq_project_call(ax, ay, b, nx, ny)
    got = project(ax.tolist(), ay.tolist(), b.tolist(), nx, ny)
    assert (got is not None) == ok
    if got is not None:
        assert (x, y) == got


@needs_numba
def test_mixed_laws_with_the_link_model_and_faults_agree(tmp_path: Path) -> None:
    """A third of the agents on each built-in law, over a lossy, late radio with a freeze and
    a partition: still the scalar engine's run."""
    sc = with_faults(
        crowd(10, horizon=5.0),
        [
            {"kind": "freeze", "at": 1.0, "agent": 3, "duration": 0.8},
            {"kind": "partition", "at": 2.0, "duration": 1.0, "groups": [[1, 2, 3], [4, 5, 6]]},
        ],
        {"loss": 0.2, "latency": 0.02, "jitter": 0.01},
    )
    doc = sc.model_dump(mode="json", by_alias=True, exclude_unset=True)
    for a in doc["agents"][::3]:
        a["law"] = "safe"
    for a in doc["agents"][1::3]:
        a["law"] = "cbf_qp"
    res = assert_agree(parse_scenario(doc), tmp_path, "numba")
    assert res.monitor.counts["fault"] == 2


#: every fault kind, as [[faults]] tables for crowd(8) (agent 1 leads)
FAULTS: dict[str, list[dict[str, Any]]] = {
    "kill": [{"kind": "kill", "at": 1.5, "agent": 3}],
    "freeze": [{"kind": "freeze", "at": 1.0, "agent": 2, "duration": 1.2}],
    "blackout": [{"kind": "blackout", "at": 0.5, "agent": 1, "duration": 1.0}],
    "partition": [{"kind": "partition", "at": 0.8, "duration": 1.5, "groups": [[1, 2, 3], [4, 5]]}],
    "all": [
        {"kind": "freeze", "at": 0.0, "agent": 6, "duration": 0.3},
        {"kind": "partition", "at": 0.5, "duration": 1.0, "groups": [[1, 2], [3, 4, 5, 6]]},
        {"kind": "blackout", "at": 1.0, "agent": 4, "duration": 0.7},
        {"kind": "freeze", "at": 1.2, "agent": 2, "duration": 2.0},
        {"kind": "kill", "at": 2.5, "agent": 5},
    ],
}


def with_faults(sc: Scenario, faults: list[dict[str, Any]], links: dict[str, Any]) -> Scenario:
    doc = sc.model_dump(mode="json", by_alias=True, exclude_unset=True)
    doc["faults"] = faults
    doc["links"] = links
    return parse_scenario(doc)


#: the medium with the link model, as the faults' tests run it: copies in flight to a
#: hearer that stops
MEDIUM_AND_FAULTS = {
    "loss": 0.1, "latency": 0.03, "jitter": 0.02, "duplicate": 0.4, "line_of_sight": "block",
    "pathloss": "log_distance", "shadowing_db": 6.0, "snr_min_db": 60.0,
}  # fmt: skip


@needs_numba
@pytest.mark.parametrize(
    "links",
    [{}, {"loss": 0.2, "latency": 0.02, "jitter": 0.02}, MEDIUM_AND_FAULTS],
    ids=["perfect", "link model", "medium"],
)
@pytest.mark.parametrize("kind", list(FAULTS))
def test_every_fault_kind_agrees(kind: str, links: dict[str, Any], tmp_path: Path) -> None:
    """The fast engine stops, blocks and cuts what run_sim and world/radio.py do, at the same
    steps: the same commands, heard lists, stopped agents, events and per-link counts (the
    messages blocked among them), over the perfect radio and the link model."""
    sc = with_faults(crowd(8, horizon=4.0), FAULTS[kind], links)
    _ref, a, fa = _run(sc, tmp_path / "ref.mcap", None)
    res = assert_agree(sc, tmp_path, "numba")
    assert sum(st.blocked for st in res.link_stats) > 0
    assert res.monitor.counts["fault"] == len(FAULTS[kind])
    if kind in ("kill", "freeze", "all"):
        counts = res.monitor.counts
        assert any(fa.stopped) and counts["command_missing"] + counts["agent_lost"] >= 1
        assert bool(a.steps.stopped.any())  # the record's column says so
    _b, frames = assert_same(
        with_faults(flicker(8, horizon=4.0), FAULTS[kind], links), tmp_path, "numba"
    )
    assert held_ages(frames) > 0


def test_the_cli_engines_write_the_same_record(tmp_path: Path) -> None:
    # a collision (a violation: exit 1), and a link that drops (exit 0: the leader leaves O,
    # but it has proximity = false, so that is no violation)
    for name, code in (("collision", 1), ("out_of_range", 0)):
        cfg = str(CONFIGS / f"{name}.toml")
        for engine in ("scalar", "fast"):
            out = str(tmp_path / f"{name}-{engine}.mcap")
            assert main(["sim", cfg, "--engine", engine, "--out", out]) == code
        a = read_record(tmp_path / f"{name}-scalar.mcap")
        b = read_record(tmp_path / f"{name}-fast.mcap")
        assert a.steps.differences(b.steps) == [] and a.events == b.events
        assert a.summary is not None and a.summary.link_stats is not None
        assert a.summary == b.summary  # the link statistics too
        assert len(a.summary.link_stats) == len(a.scenario.hearing_pairs())
        # and the mcap library alone reads the fast engine's record
        with open(tmp_path / f"{name}-fast.mcap", "rb") as f:
            topics = [ch.topic for _, ch, _ in make_reader(f).iter_messages()]
        assert topics.count("/fleet/steps") >= 1 and "/fleet/step" not in topics
        assert main(["sim", cfg, "--engine", "fast", "--no-record", "--quiet"]) == code


def test_simulate_without_a_recorder_gives_the_same_outcome() -> None:
    """Violations that persist, recover and come back: the kernels run the steps that keep
    the same constraints violated, the monitor the ones that change them."""
    sc = crowd(20, horizon=10.0, stop_when_done=False)
    ref = run_sim(sc)
    assert ref.monitor.counts["violation"] >= 3 and ref.monitor.min_c_agents < 0.0
    for backend in RUNNABLE:
        res = run_fast(sc, backend=backend)
        assert (res.steps, res.reason, res.monitor.counts) == (
            ref.steps,
            ref.reason,
            ref.monitor.counts,
        )
        assert res.final_errors == pytest.approx(ref.final_errors, abs=TOL)
        for key in ("min_c_agents", "min_c_obstacles", "min_c_region"):
            assert getattr(res.monitor, key) == pytest.approx(getattr(ref.monitor, key), abs=TOL)
        assert res.monitor.all_reached() == ref.monitor.all_reached()
        assert res.link_stats == ref.link_stats
    assert simulate(sc, engine="fast").steps == ref.steps


def crossing(pairs: int, near_c: float, horizon: float = 5.0) -> Scenario:
    """``pairs`` pairs of agents that hear nobody (so they do not turn away): in one of each
    two, the agents come head-on along x, ``dy`` apart across y (0 to 1.3: they overlap, touch,
    pass within near_c or well clear), in the other they cross at right angles, ``dy`` off the
    meeting point; the pairs' meeting points spread over every fraction of a cell side, and
    their radii from 0.1 to 0.35. One more agent (the leader), far from all, sits at its
    goal."""
    agents: list[dict[str, Any]] = []
    for p in range(pairs):
        cx = 9.0 * p + 0.618 * p * p % 1.7
        cy = 0.37 * p
        dy = 1.3 * p / max(pairs - 1, 1)
        ra = 0.1 + 0.25 * (p % 3) / 2.0
        if p % 2 == 0:
            legs = [((cx - 2.5, cy), (cx + 2.5, cy)), ((cx + 2.5, cy + dy), (cx - 2.5, cy + dy))]
        else:
            legs = [((cx - 2.5, cy), (cx + 2.5, cy)), ((cx + dy, cy - 2.5), (cx + dy, cy + 2.5))]
        for start, goal in legs:
            agents.append(
                {
                    "id": len(agents) + 1,
                    "start": list(start),
                    "goal": list(goal),
                    "radius": ra,
                    "k": 1.0,
                    "lambda": 5.0,
                    "proximity": False,
                    "hears": [],
                }
            )
    agents.append(
        {
            "id": len(agents) + 1,
            "start": [-40.0, 30.0],
            "goal": [-40.0, 30.0],
            "radius": 0.2,
            "role": "leader",
            "k": 1.0,
            "lambda": 5.0,
            "hears": [],
        }
    )
    doc: dict[str, Any] = {
        "run": {"name": "crossing", "horizon": horizon, "dt": 0.01, "stop_when_done": False},
        "region": {"center": [0.0, 0.0], "R0": 200.0},
        "record": {"near_c": near_c},
        "agents": agents,
    }
    return parse_scenario(doc)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("near_c", [0.0, 1.0, 6.0])
def test_violations_and_near_pairs_across_cells_agree(
    near_c: float, backend: str, tmp_path: Path
) -> None:
    """Agents meeting across the cells' edges and corners, at every place in a cell: every
    violation (its step, its agents) and every near pair of every step, and each agent's
    least c (the far one's too) as the scalar engine's (whose monitor looks at every pair
    of a fleet this small)."""
    sc = crossing(14, near_c)
    res = assert_agree(sc, tmp_path, backend)
    a = read_record(tmp_path / "scalar.mcap")
    hit = {tuple(e.agents) for e in a.events if e.kind == "violation"}
    assert len(hit) >= 4 and res.monitor.counts["violation"] == len(a.events) - 1
    pairs = set(zip(a.steps.near_a.tolist(), a.steps.near_b.tolist(), strict=True))
    assert len(pairs) >= (4 if near_c == 0.0 else 8)


def _brute_pairs(
    x: list[float], y: list[float], r: list[float], near_c: float
) -> tuple[list[float], list[tuple[int, int, float]]]:
    """Every pair, as the monitor's plain loop: each agent's least c (a NaN stays) and the
    near pairs (c < near_c or NaN), sorted."""
    n = len(x)
    least = [math.inf] * n
    near = []
    for a in range(n):
        for b in range(a + 1, n):
            dx = x[a] - x[b]
            dy = y[a] - y[b]
            d = r[a] + r[b]
            c = dx * dx + dy * dy - d * d
            for i in (a, b):
                if c < least[i] or c != c:
                    least[i] = c
            if not c >= near_c:
                near.append((a, b, c))
    return least, near


def _edge_positions(h: float, rng: np.random.Generator) -> tuple[list[float], list[float]]:
    """Pairs astride the edges and corners of cells of side ``h`` (on a multiple of h, or a
    rounding off it), just within and just beyond distances that matter (h, 2 r, ...), two
    agents on one point, a dense cluster, and agents far from every other."""
    xs: list[float] = []
    ys: list[float] = []
    for k, dist in enumerate([h, h * (1 - 1e-15), h * (1 + 1e-15), 0.4, 0.39999999, 1.0, 0.0]):
        e = k * h
        for ax, ay, ux, uy in ((e, 0.3, 1.0, 0.0), (e, e, 0.7071067811865476, 0.7071067811865476)):
            xs += [ax - 1e-13, ax - 1e-13 + dist * ux]
            ys += [ay + 20.0, ay + 20.0 + dist * uy]
    xs += rng.uniform(-2.0, 2.0, 30).tolist()
    ys += rng.uniform(-2.0, 2.0, 30).tolist()
    xs += [150.0, -75.0, 3.0 * h, 3.0 * h]
    ys += [-150.0, 40.0, -60.0, -60.0 - 3.5 * h]
    return xs, ys


@pytest.mark.parametrize("backend", RUNNABLE)
@pytest.mark.parametrize("near_c", [0.0, 1.0, 6.0])
def test_the_pairs_at_cells_edges_are_every_pairs(near_c: float, backend: str) -> None:
    """The fast engine's agent pairs (kernel.pairs, vector.pairs) at positions astride the
    cells' edges: each agent's least c, the near pairs, the violated set and the least c
    that could lower the run's least, as looking at every pair; agents whose position is not
    finite too."""
    from fleet.fast import kernel, vector
    from fleet.fast.arrays import new_rows, new_state, scenario_arrays

    rng = np.random.default_rng(3)
    h = math.sqrt(4.0 * 0.3 * 0.3 + near_c)
    x, y = _edge_positions(h, rng)
    n = len(x)
    r = [0.1 + 0.2 * (i % 3) / 2.0 for i in range(n)]
    agents = [
        {
            "id": i + 1,
            "role": "leader" if i == 0 else "follower",
            "start": [10.0 * i, 0.0],
            "goal": [10.0 * i, 5.0],
            "radius": r[i],
            "k": 1.0,
            "lambda": 5.0,
            "hears": [],
        }
        for i in range(n)
    ]
    doc = {"run": {"name": "edges", "horizon": 1.0, "dt": 0.01}, "record": {"near_c": near_c}}
    doc |= {"region": {"center": [0.0, 0.0], "R0": 2000.0}, "agents": agents}
    arrays = scenario_arrays(parse_scenario(doc))
    pairs = kernel.pairs if backend == "numba" else vector.pairs
    for bad in ([], [(3, math.nan)], [(3, math.inf), (40, -math.inf)]):
        xb = list(x)
        for i, v in bad:
            xb[i] = v
        least, near = _brute_pairs(xb, y, r, near_c)
        bmin = min((c for c in least if c == c), default=math.inf)
        violated = [a * n + b for a, b, c in near if not c >= 0.0]
        for m0 in (math.inf, 0.5 * near_c, near_c + 2.0, -1.0):
            for rec in (True, False):
                s = new_state(arrays, parallel=False)
                rows = new_rows(arrays, 1, rec=True, near=n * n)
                s.px[:] = xb
                s.py[:] = y
                s.mins[0] = m0
                quiet, lo = pairs(arrays.monitor, s, rec, rows, 0)
                assert quiet == (not violated and all(c == c for c in least))
                assert s.viol_key[: s.viol_n[0]].tolist() == violated
                if any(c != c for c in least):
                    pass  # (a NaN: not quiet, no least kept)
                elif bmin < m0:
                    assert lo == bmin
                else:
                    assert lo >= m0
                if rec:
                    got = rows.least[0].tolist()
                    assert [str(v) for v in got] == [str(v) for v in least]
                    hi = int(rows.near_off[1])
                    assert hi == len(near)
                    cols = (rows.near_a[:hi], rows.near_b[:hi], rows.near_v[:hi])
                    assert [str(t) for t in zip(*(c.tolist() for c in cols), strict=True)] == [
                        str(t) for t in near
                    ]
    assert len(violated) > 5 and len(near) > (len(violated) if near_c > 0.0 else 5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_more_near_pairs_than_the_buffers_hold_agree(backend: str, tmp_path: Path) -> None:
    """Every pair of a crowd near (near_c = 400): the row buffers' room for near pairs (2 per
    agent and row to start with) is too small; the step that finds it so goes to the monitor
    and the buffers grow."""
    sc = crowd(12, horizon=2.0, near_c=400.0)
    assert_agree(sc, tmp_path, backend)
    a = read_record(tmp_path / "scalar.mcap")
    assert a.steps.near_a.shape[0] == len(a.steps) * 66


def test_the_plan_is_linear_in_the_agents_and_links() -> None:
    """2,000 agents, each follower hearing 8: no array of the fast engine's plan, state or
    record row is larger than a few times N x 8 (the agent pairs are N^2 = 4,000,000)."""
    from fleet.fast.arrays import new_radio_state, new_rows, new_state, scenario_arrays

    n, k = 2000, 8
    rng = np.random.default_rng(1)
    side = math.ceil(math.sqrt(n))
    agents = []
    for i in range(n):
        heard = rng.choice(n - 1, k, replace=False)
        heard = [int(j) + 2 if j >= i else int(j) + 1 for j in heard]
        p = [1.6 * (i % side), 1.6 * (i // side)]
        agents.append(
            {
                "id": i + 1,
                "role": "leader" if i == 0 else "follower",
                "start": p,
                "goal": [p[0] + 0.7, p[1] + 0.5],
                "radius": 0.2,
                "k": 1.0,
                "lambda": 5.0,
                "hears": [] if i == 0 else sorted(heard),
            }
        )
    doc = {"run": {"name": "sparse", "horizon": 1.0, "dt": 0.01}, "agents": agents}
    doc |= {"region": {"center": [30.0, 30.0], "R0": 60.0}}
    doc |= {"obstacles": [{"center": [0.8, 0.8], "radius": 0.05}]}
    arrays = scenario_arrays(parse_scenario(doc))

    def sizes(t: Any) -> list[int]:
        out = []
        for v in t:
            if isinstance(v, np.ndarray):
                out.append(v.size)
            elif isinstance(v, tuple):
                out += sizes(v)
        return out

    parts = [
        arrays,
        new_state(arrays, parallel=False),
        new_radio_state(arrays),
        new_rows(arrays, 1, rec=True),
    ]
    largest = max(size for part in parts for size in sizes(part))
    assert k * (n - 1) <= largest <= 4 * n * k
