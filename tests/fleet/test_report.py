"""``fleet report``: its numbers against an independent recomputation from the raw record.

The reference values are computed here from the step batches as the ``mcap`` library gives
them (make_reader + msgpack + numpy), from positions and radii alone: not from the recorded
constraint values, not from the summary, and not through :func:`fleet.report.summarize`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from fleet.cli import main as cli_main
from fleet.core.config import load_scenario
from fleet.core.control import Command
from fleet.core.wire import Event, Step, Summary
from fleet.record import open_recorder
from fleet.record.reader import read_record
from fleet.report import render, summarize
from fleet.sim import run_sim

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "paper.toml"
REQUIRED = {
    "agents",
    "min_c_agents",
    "min_c_obstacles",
    "min_c_region",
    "violations",
    "link_drops",
    "steps",
}

# Two agents on crossing straight paths that never hear each other, in a disc far too large to
# matter: they meet in the middle at the same time.
COLLIDE = """
[run]
name = "collide"
dt = 0.01
horizon = 20.0

[region]
center = [0.0, 0.0]
R0 = 20.0

[[agents]]
id = 1
role = "leader"
start = [-2.0, 0.0]
goal = [2.0, 0.0]
k = 1.0
lambda = 5.0
hears = []

[[agents]]
id = 2
start = [0.0, -2.0]
goal = [0.0, 2.0]
k = 1.0
lambda = 5.0
hears = []
"""


def _fleet(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("fleet")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "fleet.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False, cwd=cwd)


def _recompute(path: Path) -> dict[str, Any]:
    """The report's numbers, from positions and the scenario only."""
    config: dict[str, Any] = {}
    steps: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages():
            if ch.topic == "/fleet/config":
                config = json.loads(msg.data)
            elif ch.topic == "/fleet/steps":
                b = msgpack.unpackb(msg.data)
                shape = (b["n"], b["agents"])
                xs = np.frombuffer(b["x"], "<f8").reshape(shape).tolist()
                ys = np.frombuffer(b["y"], "<f8").reshape(shape).tolist()
                for k, x, y in zip(np.frombuffer(b["k"], "<i8").tolist(), xs, ys, strict=True):
                    steps.append({"k": k, "x": x, "y": y})
            elif ch.topic == "/fleet/events":
                events.append(json.loads(msg.data))
    steps.sort(key=lambda s: s["k"])
    sc = config["scenario"]
    agents = sc["agents"]
    n = len(agents)
    rad = [a["radius"] for a in agents]
    cx, cy = sc["region"]["center"]
    r0 = sc["region"]["R0"]
    hears = {
        a["id"]: (
            a["hears"] if a["hears"] != "all" else [b["id"] for b in agents if b["id"] != a["id"]]
        )
        for a in agents
    }
    index = {a["id"]: k for k, a in enumerate(agents)}
    links = [(index[a["id"]], index[j]) for a in agents for j in hears[a["id"]]]

    def constraint_values(s: dict[str, Any]) -> dict[tuple[Any, ...], float]:
        p = list(zip(s["x"], s["y"], strict=True))
        out: dict[tuple[Any, ...], float] = {}
        for a in range(n):
            for b in range(a + 1, n):
                d2 = (p[a][0] - p[b][0]) ** 2 + (p[a][1] - p[b][1]) ** 2
                out[("a", a, b)] = d2 - (rad[a] + rad[b]) ** 2
            for m, ob in enumerate(sc["obstacles"]):
                d2 = (p[a][0] - ob["center"][0]) ** 2 + (p[a][1] - ob["center"][1]) ** 2
                out[("o", a, m)] = d2 - (rad[a] + ob["radius"]) ** 2
            out[("r", a)] = (r0 - rad[a]) ** 2 - ((p[a][0] - cx) ** 2 + (p[a][1] - cy) ** 2)
        return out

    mins: dict[str, float] = {"a": math.inf, "o": math.inf, "r": math.inf}
    violated: set[tuple[Any, ...]] = set()
    onsets = 0
    up_prev = [True] * len(links)
    drops = 0
    for s in steps:
        for key, c in constraint_values(s).items():
            mins[key[0]] = min(mins[key[0]], c)
            if c < 0 and key not in violated:
                violated.add(key)
                onsets += 1
            elif c >= 0:
                violated.discard(key)
        for k, (i, j) in enumerate(links):
            up = math.hypot(s["x"][i] - s["x"][j], s["y"][i] - s["y"][j]) < 2 * r0
            drops += up_prev[k] and not up
            up_prev[k] = up
    last = steps[-1]
    tol = sc["run"]["goal_tolerance"]
    final = []
    for k, a in enumerate(agents):
        err = math.hypot(last["x"][k] - a["goal"][0], last["y"][k] - a["goal"][1])
        final.append({"id": a["id"], "final_error": err, "reached": err <= tol})
    return {
        "agents": final,
        "min_c_agents": mins["a"] if n > 1 else None,
        "min_c_obstacles": mins["o"] if sc["obstacles"] else None,
        "min_c_region": mins["r"],
        "violations": onsets,
        "link_drops": drops,
        "steps": len(steps),
        "violation_events": sum(e["kind"] == "violation" for e in events),
    }


def _matches(rep: dict[str, Any], ref: dict[str, Any]) -> None:
    assert [a["id"] for a in rep["agents"]] == [a["id"] for a in ref["agents"]]
    for got, want in zip(rep["agents"], ref["agents"], strict=True):
        assert got["final_error"] == pytest.approx(want["final_error"], rel=1e-12, abs=1e-15)
        assert got["reached"] is want["reached"]
    for key in ("min_c_agents", "min_c_obstacles", "min_c_region"):
        if ref[key] is None:
            assert rep[key] is None
        else:
            assert rep[key] == pytest.approx(ref[key], rel=1e-9, abs=1e-12), key
    assert rep["violations"] == ref["violations"] == ref["violation_events"]
    assert rep["link_drops"] == ref["link_drops"]
    assert rep["steps"] == ref["steps"]


@pytest.fixture(scope="module")
def paper_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    sc = load_scenario(PAPER)
    out = tmp_path_factory.mktemp("paper") / "paper.mcap"
    with open_recorder(out, sc, mode="sim", toml_text=PAPER.read_text()) as rec:
        res = run_sim(sc, rec)
        rec.finish(reason=res.reason)
    return out


def test_report_json_is_one_object_matching_the_recomputation(paper_record: Path) -> None:
    res = _fleet("report", str(paper_record), "--json")
    assert res.returncode == 0, res.stderr
    assert res.stdout.count("\n") == 1  # one line, one object
    rep = json.loads(res.stdout)
    assert isinstance(rep, dict) and rep.keys() >= REQUIRED
    for a in rep["agents"]:
        assert set(a) == {"id", "final_error", "reached"}
    _matches(rep, _recompute(paper_record))


def test_paper_run_reaches_every_goal_without_violation(paper_record: Path) -> None:
    rep = summarize(read_record(paper_record))
    assert [a["id"] for a in rep["agents"]] == [1, 2, 3, 4]
    assert all(a["reached"] for a in rep["agents"])
    assert rep["violations"] == 0 and rep["link_drops"] == 0
    assert rep["min_c_agents"] > 0 and rep["min_c_obstacles"] > 0 and rep["min_c_region"] > 0
    assert rep["ok"] is True and rep["complete"] is True and rep["reason"] == "all_reached"
    assert rep["events"] == {"goal_reached": 4}


def test_readable_report_names_every_agent(
    paper_record: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["report", str(paper_record)]) == 0
    text = capsys.readouterr().out
    rep = summarize(read_record(paper_record))
    for a in rep["agents"]:
        row = re.search(rf"^\s*{a['id']}\s+(\S+)\s+yes$", text, re.MULTILINE)
        assert row is not None, f"no row for agent {a['id']}:\n{text}"
        assert float(row.group(1)) == pytest.approx(a["final_error"], rel=1e-3)
    assert "violations: 0" in text
    assert f"agents {rep['min_c_agents']:.4g}" in text
    assert text.rstrip().endswith("result: OK")


def test_crossing_agents_that_do_not_hear_each_other_collide(tmp_path: Path) -> None:
    cfg = tmp_path / "collide.toml"
    cfg.write_text(COLLIDE)
    out = tmp_path / "collide.mcap"
    res = _fleet("sim", str(cfg), "--out", str(out), "--quiet")
    assert res.returncode == 1, res.stdout + res.stderr
    assert "violation 1-2" in res.stdout and "FAILED" in res.stdout
    assert cli_main(["report", str(out), "--json"]) == 1
    rep = summarize(read_record(out))
    ref = _recompute(out)
    _matches(rep, ref)
    assert rep["violations"] >= 1
    assert rep["min_c_agents"] < 0
    assert all(a["reached"] for a in rep["agents"])  # they pass through each other
    assert rep["ok"] is False


MALFORMED = {"supervisor": 1, "world": 0, "agents": {"1": 0, "2": 3}}


def _write_events(path: Path) -> None:
    sc = load_scenario(PAPER)
    evs = [
        Event(step=1, t=0.01, kind="link_drop", agents=[2, 1], detail="silent"),
        Event(step=2, t=0.02, kind="link_restored", agents=[2, 1], detail="back"),
        Event(step=3, t=0.03, kind="link_drop", agents=[3, 1], detail="silent"),
        Event(
            step=3,
            t=0.03,
            kind="violation",
            agents=[1, 2],
            detail="collision: c_ij = -0.1 < 0",
            value=-0.1,
        ),
        Event(step=4, t=0.04, kind="agent_lost", agents=[4], detail="token gone"),
    ]
    with open_recorder(path, sc, mode="up", clock="lockstep") as rec:
        for k in range(5):
            step = Step(
                k=k,
                t=k * 0.01,
                x=[a.start[0] for a in sc.agents],
                y=[a.start[1] for a in sc.agents],
                theta=[0.0] * 4,
                cmd=[Command(0.0, 0.0, 0.5, 0.0, 0)] * 4,
                heard=[[]] * 4,
                links=[True] * 6,
                min_c_agents=[1.0 + k] * 4,
                min_c_obstacles=[2.0 - k] * 4,
                c_region=[3.0] * 4,
            )
            rec.write_step(step, [e for e in evs if e.step == k])
        rec.write_raw("fleet/r/state/1", b"\x90")
        rec.finish(Summary(steps=0, reason="stopped", rtf=0.97, late=2, malformed=MALFORMED))


def test_event_counts_and_summary_fields(tmp_path: Path) -> None:
    path = tmp_path / "events.mcap"
    _write_events(path)
    rec = read_record(path)
    rep = summarize(rec)
    assert rep["violations"] == 1 and rep["link_drops"] == 2
    assert rep["events"] == {"link_drop": 2, "link_restored": 1, "violation": 1, "agent_lost": 1}
    assert rep["min_c_agents"] == 1.0 and rep["min_c_obstacles"] == -2.0
    assert rep["min_c_region"] == 3.0
    assert rep["steps"] == 5 and rep["t_end"] == 0.04
    assert rep["mode"] == "up" and rep["clock"] == "lockstep" and rep["reason"] == "stopped"
    assert rep["rtf"] == 0.97 and rep["late"] == 2 and rep["malformed"] == MALFORMED
    assert rep["raw_messages"] == 1
    assert rep["ok"] is False  # nobody moved, and there is a violation
    text = render(rep, rec.events)
    assert "violations: 1   link drops: 2" in text
    assert "up/lockstep" in text and "real-time factor: 0.97   late commands: 2" in text
    assert "malformed messages dropped: supervisor 1, world 0, agents {1: 0, 2: 3}" in text
    listed = [line for line in text.splitlines() if line.startswith("  step")]
    assert len(listed) == 4  # link drops, the violation and the lost agent, not the restore
    assert "agent_lost 4" in text and "link_restored" not in "\n".join(listed)
    json.dumps(rep, allow_nan=False)


def test_a_rejoin_and_missing_steps_are_listed_and_reported(tmp_path: Path) -> None:
    sc = load_scenario(PAPER)
    path = tmp_path / "gap.mcap"
    back = Event(step=6, t=0.06, kind="agent_rejoined", agents=[2], detail="back", value=0.03)
    gap = Event(step=6, t=0.06, kind="steps_missed", agents=[], detail="steps 3 to 5", value=3)
    with open_recorder(path, sc, mode="up", clock="realtime") as rec:
        for k in (0, 1, 2, 6):
            step = Step(
                k=k,
                t=k * 0.01,
                x=[a.start[0] for a in sc.agents],
                y=[a.start[1] for a in sc.agents],
                theta=[0.0] * 4,
                cmd=[Command(0.0, 0.0, 0.5, 0.0, 0)] * 4,
                heard=[[]] * 4,
                links=[True] * 6,
                stopped=[2] if k == 2 else [],
                away=[2] if k == 2 else [],
                min_c_agents=[1.0] * 4,
                min_c_obstacles=[1.0] * 4,
                c_region=[1.0] * 4,
            )
            rec.write_step(step, [gap, back] if k == 6 else [])
        rec.finish(Summary(steps=4, reason="horizon", world_k=6, missing_steps=[(3, 5)]))
    got = read_record(path)
    assert [s.away for s in got.steps] == [[], [], [2], []]
    rep = summarize(got)
    assert [list(r) for r in rep["missing_steps"]] == [[3, 5]] and rep["world_k"] == 6
    assert rep["events"] == {"steps_missed": 1, "agent_rejoined": 1}
    text = render(rep, got.events)
    assert "missing steps: 3-5 (the supervisor was out of touch with the world)" in text
    listed = [line for line in text.splitlines() if line.startswith("  step")]
    assert [ln.split()[3] for ln in listed] == ["steps_missed", "agent_rejoined"]
    json.dumps(rep, allow_nan=False)


def test_report_of_non_finite_values_is_strict_json(tmp_path: Path) -> None:
    """Non-finite constraint values are counted, not taken as minima; a non-finite position
    gives no final error and reaches nothing; the JSON stays strict."""
    sc = load_scenario(PAPER)
    nan, inf = math.nan, math.inf
    c_agents = [[1.0] * 4, [nan, 0.5, inf, 1.0], [2.0] * 4]
    c_region = [[3.0] * 4, [3.0] * 4, [inf, 3.0, 3.0, 3.0]]
    path = tmp_path / "nonfinite.mcap"
    with open_recorder(path, sc) as rec:
        for k in range(3):
            x = [a.goal[0] for a in sc.agents]
            if k == 2:
                x[1] = nan  # agent 2's position breaks at the last step
            rec.write_step(
                Step(
                    k=k,
                    t=k * 0.01,
                    x=x,
                    y=[a.goal[1] for a in sc.agents],
                    theta=[0.0] * 4,
                    cmd=[Command(0.0, 0.0, 0.0, 0.0, 0)] * 4,
                    heard=[[]] * 4,
                    links=[True] * 6,
                    min_c_agents=c_agents[k],
                    min_c_obstacles=[nan] * 4,
                    c_region=c_region[k],
                ),
                [Event(step=k, t=k * 0.01, kind="violation", agents=[1, 2], value=nan)]
                if k == 1
                else [],
            )
    rec_data = read_record(path)
    assert rec_data.skipped == 0 and len(rec_data.steps) == 3
    assert rec_data.events[0].value is None  # NaN is stored as null
    rep = summarize(rec_data)
    assert rep["min_c_agents"] == 0.5
    assert rep["min_c_obstacles"] is None  # no finite value at all
    assert rep["min_c_region"] == 3.0
    assert rep["nonfinite_c"] == 1 + 3 * 4  # the NaNs: one agent's least c_ij, every c_im
    by_id = {a["id"]: a for a in rep["agents"]}
    assert by_id[2] == {"id": 2, "final_error": None, "reached": False}
    assert all(by_id[i]["reached"] and by_id[i]["final_error"] == 0.0 for i in (1, 3, 4))
    assert rep["violations"] == 1 and rep["ok"] is False
    json.dumps(rep, allow_nan=False)
    text = render(rep, rec_data.events)
    assert re.search(r"^\s*2\s+n/a\s+NO$", text, re.MULTILINE), text
    assert "nonfinite c: 13" in text and "obstacles n/a" in text
    # the same from the steps (a record never finished has no summary)
    assert summarize(dataclasses.replace(rec_data, summary=None)) | {"reason": rep["reason"]} == {
        **rep,
        "link_stats": [],
    }
    res = _fleet("report", str(path), "--json")
    assert res.returncode == 1, res.stderr
    assert json.loads(res.stdout, parse_constant=_no_constant) == rep


def _no_constant(token: str) -> Any:
    raise AssertionError(f"non-strict JSON constant {token}")


def test_report_on_an_unfinished_record(tmp_path: Path, paper_record: Path) -> None:
    data = paper_record.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    rec = read_record(cut)
    rep = summarize(rec)
    assert rep["complete"] is False and rep["reason"] == "unfinished"
    assert 0 < rep["steps"] < len(read_record(paper_record).steps)
    ref = _recompute_linear(cut)
    assert rep["steps"] == ref
    assert rep["link_stats"] == []  # in the summary only
    text = render(rep, rec.events)
    assert "UNFINISHED" in text and "never finished" in text


def _recompute_linear(path: Path) -> int:
    """The steps in an unfinished file, counted with the mcap StreamReader alone."""
    channels: dict[int, str] = {}
    count = 0
    with open(path, "rb") as f:
        try:
            for r in StreamReader(f).records:
                if isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message) and channels.get(r.channel_id) == "/fleet/steps":
                    count += msgpack.unpackb(r.data)["n"]
        except Exception:  # the torn tail
            pass
    return count


def test_report_on_a_record_with_no_steps(tmp_path: Path) -> None:
    sc = load_scenario(PAPER)
    path = tmp_path / "empty.mcap"
    with open_recorder(path, sc):
        pass
    rep = summarize(read_record(path))
    assert rep["steps"] == 0 and rep["t_end"] == 0.0
    assert rep["min_c_agents"] is None and rep["min_c_region"] is None
    start_goal = [math.dist(a.start, a.goal) for a in sc.agents]
    assert [a["final_error"] for a in rep["agents"]] == pytest.approx(start_goal)
    assert not any(a["reached"] for a in rep["agents"])
    assert "n/a" in render(rep)


def test_report_of_a_non_record_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    assert cli_main(["report", str(bad), "--json"]) == 2
    err = capsys.readouterr()
    assert err.out == "" and "not an MCAP file" in err.err
