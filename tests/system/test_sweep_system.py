"""``fleet sweep`` as a user runs it: the console script in its own process group, on real
scenario files, with real worker processes, writing a real table; compared with ``fleet sim``
and ``fleet report`` run on their own, and interrupted with real signals.

* A sweep over 20 scenarios from fleet gen gives, run by run, the outcome of ``fleet sim`` on
  each file (as ``fleet report --json`` reads it from the record).
* The same sweep twice gives the same table but for ``wall_s``.
* Ctrl-C (SIGINT to the process group) or SIGTERM (to the sweep alone) mid-sweep: exit 130, a
  valid table, no worker left; a re-run does the rest and ends with the uninterrupted table.
* ``--networked`` gives the in-process outcomes; ``--keep-records`` one record per run;
  ``--plot`` one PNG per axis; a failed run is a row with its error and exit 1.

Readiness is always a condition polled with a deadline (``wait_for``), never a sleep; no test
asserts on wall time. Every process goes through ``procs``, which ends what is left of them by
process group at teardown.
"""

from __future__ import annotations

import json
import math
import os
import signal
import tomllib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from syshelp import PAPER, Proc, Procs, config_copy, wait_for

from fleet.gen import generate, parse_spec, render
from fleet.record.reader import read_record
from fleet.report import summarize
from fleet.sweep import columns, load_sweep, plan_tasks, read_table

#: a whole sweep here takes seconds; these are deadlines for a slow, loaded machine
SWEEP_S = 90.0
SIM_S = 60.0
EXIT_S = 30.0
GONE_S = 15.0

#: what the engine decides about a run: every column but the bookkeeping and wall_s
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


def start_sweep(procs: Procs, name: str, sweep: Path, out: Path, *flags: str | Path) -> Proc:
    return procs.fleet(name, "sweep", sweep, "--out", out, "--quiet", *flags)


def finish(proc: Proc, timeout: float = SWEEP_S) -> int:
    rc = proc.wait(timeout)
    assert "Traceback" not in proc.stderr, proc.output()
    return rc


def sweep_ok(procs: Procs, name: str, sweep: Path, out: Path, *flags: str | Path) -> Proc:
    """Run a sweep to its end; every run must have run (exit 0)."""
    proc = start_sweep(procs, name, sweep, out, *flags)
    rc = finish(proc)
    assert rc == 0, proc.output()
    return proc


def without_wall(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def data_rows(path: Path) -> int:
    """Rows of the table on disk now (0 while it is not there yet)."""
    if not path.exists():
        return 0
    return len(read_table(path)[1])


def died(proc: Proc) -> str | None:
    rc = proc.poll()
    return None if rc is None else f"{proc.name} exited {rc} early\n{proc.output()}"


# ---- the same outcomes as fleet sim, file by file --------------------------------------------

N_FILES = 20


def gen_files(folder: Path) -> list[Path]:
    """20 scenarios of fleet gen (3 to 5 agents, some with an obstacle), each with a short
    horizon: 4 to 22 s, so that some runs reach every goal and some do not."""
    folder.mkdir(parents=True, exist_ok=True)
    files = []
    for n in range(N_FILES):
        spec = parse_spec({"agents": 3 + n % 3, "obstacles": n % 2, "seed": 100 + n})
        doc = generate(spec)
        doc["run"]["horizon"] = 4.0 + 6.0 * (n % 4)
        path = folder / f"gen-{n:02d}.toml"
        path.write_text(render(spec, doc), encoding="utf-8")
        files.append(path)
    return files


def run_all(procs: Procs, jobs: list[tuple[str, list[str | Path]]], at_once: int = 4) -> list[Proc]:
    """``fleet`` commands, ``at_once`` at a time; each must exit 0 or 1 (its outcome)."""
    done: list[Proc] = []
    for first in range(0, len(jobs), at_once):
        batch = [procs.fleet(name, *args) for name, args in jobs[first : first + at_once]]
        for p in batch:
            rc = p.wait(SIM_S)
            assert rc in (0, 1), p.output()
            done.append(p)
    return done


def t_converge(rec: Any) -> float | None:
    """The time of the first step at which every agent is within tolerance of its goal."""
    sc = rec.scenario
    tol = sc.run.goal_tolerance
    for s in rec.steps:
        if all(
            math.hypot(x - a.goal[0], y - a.goal[1]) <= tol
            for x, y, a in zip(s.x, s.y, sc.agents, strict=True)
        ):
            return float(s.k * sc.run.dt)
    return None


@pytest.mark.timeout(240)
def test_a_sweep_over_20_files_gives_fleet_sims_outcomes(tmp_path: Path, procs: Procs) -> None:
    files = gen_files(tmp_path / "scenarios")
    names = [f"scenarios/{f.name}" for f in files]
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        "[sweep]\nbase = [\n" + "".join(f'  "{n}",\n' for n in names) + "]\n", encoding="utf-8"
    )
    out = tmp_path / "results.csv"
    proc = sweep_ok(procs, "fleet sweep", sweep, out, "--jobs", "2")
    assert f"{out}: {N_FILES} runs (0 already in the table, {N_FILES} run now, 0 failed)" in (
        proc.stdout
    )
    header, rows = read_table(out)
    assert header == columns([])
    assert [r["index"] for r in rows] == list(range(N_FILES))
    assert [r["scenario"] for r in rows] == names

    records = [tmp_path / "records" / f"{f.stem}.mcap" for f in files]
    sims = run_all(
        procs,
        [
            (f"fleet sim {f.stem}", ["sim", f, "--out", r, "--quiet"])
            for f, r in zip(files, records, strict=True)
        ],
    )
    reports = run_all(procs, [(f"fleet report {r.stem}", ["report", r, "--json"]) for r in records])
    for row, sim, rep_proc, record in zip(rows, sims, reports, records, strict=True):
        rep = json.loads(rep_proc.stdout)
        rec = read_record(record)
        where = row["scenario"]
        assert row["error"] is None, where
        assert row["seed"] == rec.scenario.run.seed
        assert row["safe"] == (rep["violations"] == 0), where
        assert row["reached"] == all(a["reached"] for a in rep["agents"]), where
        assert row["violations"] == rep["violations"], where
        assert row["link_drops"] == rep["link_drops"], where
        assert row["steps"] == rep["steps"], where
        for key in ("min_c_agents", "min_c_obstacles", "min_c_region"):
            assert row[key] == rep[key], (where, key)  # the same floats, bit for bit
        assert row["t_converge"] == t_converge(rec), where
        kinds = {"agents": 0, "obstacles": 0, "region": 0}
        for e in rec.events:
            if e.kind == "violation":
                what = "agents" if len(e.agents) == 2 else "region"
                kinds["obstacles" if e.obstacle is not None else what] += 1
        assert [row[f"violations_{k}"] for k in kinds] == list(kinds.values()), where
        # and fleet sim's own verdict, its exit code, is the row's
        assert (sim.popen.returncode == 0) == (row["safe"] and row["reached"]), where
    # the comparison means something: both kinds of run, with and without obstacles
    assert {r["reached"] for r in rows} == {True, False}
    assert any(r["min_c_obstacles"] is None for r in rows)
    assert any(r["min_c_obstacles"] is not None for r in rows)
    assert len({r["steps"] for r in rows}) > 3


# ---- a longer sweep: determinism, interruption and resume ------------------------------------

#: 5 deltas x 2 losses x 2 repeats = 20 runs of 100 s of simulated time (10,001 steps), on the
#: scalar engine (no compiling); the loss makes each repeat (its seed) another run
LONG_SWEEP = """\
[sweep]
base = "paper.toml"
repeats = 2
engine = "scalar"

[axes]
"controller.delta" = [1.0, 1.5, 2.0, 3.0, 5.0]
"links.loss" = [0.0, 0.2]
"""
LONG_RUNS = 20


def long_sweep(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    config_copy(PAPER, folder / "paper.toml", run={"horizon": 100.0, "stop_when_done": False})
    path = folder / "sweep.toml"
    path.write_text(LONG_SWEEP, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, list[dict]]]:
    """The long sweep run once, whole (``--jobs 2``): its file and its table's rows."""
    folder = tmp_path_factory.mktemp("reference")
    sweep = long_sweep(folder)
    procs = Procs(folder / "procs")
    try:
        sweep_ok(procs, "reference sweep", sweep, folder / "results.csv", "--jobs", "2")
        header, rows = read_table(folder / "results.csv")
        assert header == columns(["controller.delta", "links.loss"])
        assert len(rows) == LONG_RUNS
        yield sweep, rows
    finally:
        procs.cleanup()


@pytest.mark.timeout(180)
def test_the_same_sweep_twice_gives_the_same_table(
    tmp_path: Path, procs: Procs, reference: tuple[Path, list[dict]]
) -> None:
    sweep, first = reference
    out = tmp_path / "again.csv"
    sweep_ok(procs, "fleet sweep", long_sweep(tmp_path / "copy"), out, "--jobs", "2")
    header, again = read_table(out)
    assert without_wall(again) == without_wall(first)
    assert [r["index"] for r in again] == list(range(LONG_RUNS))  # in run order, not end order
    assert all(r["error"] is None for r in again)
    # the text too, column by column, but for wall_s (a CSV a user diffs)
    assert header.index("wall_s") == len(header) - 2
    lines = out.read_text(encoding="utf-8").splitlines()
    ref_lines = (sweep.parent / "results.csv").read_text(encoding="utf-8").splitlines()
    strip = [",".join(ln.split(",")[:-2]) for ln in lines]
    assert strip == [",".join(ln.split(",")[:-2]) for ln in ref_lines]
    # not trivially equal: the loss is random in the run's seed, so repeats differ
    lossy = [r for r in again if r["links.loss"] == 0.2 and r["controller.delta"] == 1.0]
    assert [r["repeat"] for r in lossy] == [0, 1]
    assert {k: lossy[0][k] for k in OUTCOME} != {k: lossy[1][k] for k in OUTCOME}


@pytest.mark.timeout(240)
@pytest.mark.parametrize(
    ("sig", "to_group"),
    [(signal.SIGINT, True), (signal.SIGTERM, False)],
    ids=["SIGINT to the group (Ctrl-C)", "SIGTERM to the sweep"],
)
def test_an_interrupted_sweep_resumes_to_the_whole_table(
    tmp_path: Path,
    procs: Procs,
    reference: tuple[Path, list[dict]],
    sig: signal.Signals,
    to_group: bool,
) -> None:
    _, whole = reference
    sweep = long_sweep(tmp_path / "sweep")
    out = tmp_path / "results.csv"
    first = start_sweep(procs, "interrupted sweep", sweep, out, "--jobs", "2")

    def some_rows() -> bool:
        first.poll()  # learns the workers while they run
        return data_rows(out) >= 3

    wait_for("3 rows in the table", some_rows, SWEEP_S, interval=0.05, alive=lambda: died(first))
    workers = dict(first.snapshot())
    assert len(workers) >= 2, workers  # the two workers (and multiprocessing's tracker)
    (os.killpg if to_group else os.kill)(first.pid, sig)
    rc = finish(first, EXIT_S)
    assert rc == 130, first.output()
    assert "interrupted" in first.stderr
    wait_for("no process of the sweep left", lambda: not first.left_over(), GONE_S)

    header, part = read_table(out)
    assert header == columns(["controller.delta", "links.loss"])
    assert 3 <= len(part) < LONG_RUNS, len(part)  # interrupted mid-sweep, not at its end
    assert all(r["error"] is None for r in part)
    assert len({r["key"] for r in part}) == len(part)
    assert [r["index"] for r in part] == sorted(r["index"] for r in part)  # rewritten in order
    by_key = {r["key"]: r for r in whole}
    for r in part:  # what ended before the signal is what the whole sweep has
        assert without_wall([r]) == without_wall([by_key[r["key"]]])

    resume = sweep_ok(procs, "resumed sweep", sweep, out, "--jobs", "2")
    k = len(part)
    assert (
        f"{out}: {LONG_RUNS} runs ({k} already in the table, {LONG_RUNS - k} run now, 0 failed)"
        in resume.stdout
    ), resume.stdout
    header, rows = read_table(out)
    keys = [t.key for t in plan_tasks(load_sweep(sweep))]
    assert [r["key"] for r in rows] == keys  # every run once, in run order
    assert [r["index"] for r in rows] == list(range(LONG_RUNS))
    kept = {r["key"]: r for r in rows}
    for r in part:
        assert kept[r["key"]] == r  # not run again: the same row, wall_s and all
    assert without_wall(rows) == without_wall(whole)


def worker_pids(proc: Proc) -> list[int]:
    """The sweep's local workers now (multiprocessing's spawned children), by pid."""
    out = []
    for pid in proc.snapshot():
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            out.append(pid)
    return out


@pytest.mark.timeout(180)
def test_a_killed_worker_is_a_runtime_failure_and_the_sweep_resumes(
    tmp_path: Path, procs: Procs, reference: tuple[Path, list[dict]]
) -> None:
    _, whole = reference
    sweep = long_sweep(tmp_path / "sweep")
    out = tmp_path / "results.csv"
    first = start_sweep(procs, "sweep losing a worker", sweep, out, "--jobs", "2")

    def running() -> list[int] | None:
        first.poll()
        pids = worker_pids(first)
        return pids if len(pids) == 2 and data_rows(out) >= 2 else None

    victim = wait_for("2 workers and 2 rows", running, SWEEP_S, alive=lambda: died(first))[0]
    os.kill(victim, signal.SIGKILL)
    rc = first.wait(EXIT_S)
    wait_for("no process of the sweep left", lambda: not first.left_over(), GONE_S)
    header, part = read_table(out)
    assert header == columns(["controller.delta", "links.loss"])
    assert 2 <= len(part) < LONG_RUNS
    assert "Traceback" not in first.stderr, first.output()
    assert rc in (1, 3), first.output()
    assert "fleet sweep:" in first.stderr
    resumed = start_sweep(procs, "resumed sweep", sweep, out, "--jobs", "2")
    assert finish(resumed) in (0, 1)
    _, rows = read_table(out)
    assert [r["key"] for r in rows] == [t.key for t in plan_tasks(load_sweep(sweep))]
    ok = [r for r in rows if r["error"] is None]
    assert len(ok) >= LONG_RUNS - 1
    by_key = {r["key"]: r for r in whole}
    assert all(without_wall([r]) == without_wall([by_key[r["key"]]]) for r in ok)


# ---- the other ways to run and the outputs ---------------------------------------------------


def small_sweep(folder: Path, axes: str, base: Path = PAPER, **run: Any) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    name = str(base)
    if run:
        config_copy(base, folder / "base.toml", run=run)
        name = "base.toml"
    path = folder / "sweep.toml"
    path.write_text(f'[sweep]\nbase = "{name}"\n\n[axes]\n{axes}', encoding="utf-8")
    return path


@pytest.mark.timeout(180)
def test_networked_gives_the_in_process_outcomes(tmp_path: Path, procs: Procs) -> None:
    sweep = small_sweep(tmp_path, '"controller.delta" = [1.5, 3.0]\n')
    net, local = tmp_path / "networked.csv", tmp_path / "local.csv"
    proc = start_sweep(procs, "networked sweep", sweep, net, "--jobs", "1", "--networked")
    rc = finish(proc, 150.0)
    sweep_ok(procs, "in-process sweep", sweep, local, "--jobs", "1")
    _, over_zenoh = read_table(net)
    _, in_process = read_table(local)
    assert [r["error"] for r in over_zenoh] == [None, None], over_zenoh
    assert rc == 0, proc.output()
    assert len(over_zenoh) == len(in_process) == 2
    for a, b in zip(over_zenoh, in_process, strict=True):
        assert a["key"] != b["key"]  # another kind of run
        assert a["scenario_hash"] == b["scenario_hash"] and a["seed"] == b["seed"]
        assert a["controller.delta"] == b["controller.delta"]
        assert {k: a[k] for k in OUTCOME} == {k: b[k] for k in OUTCOME}  # bit for bit


@pytest.mark.timeout(120)
def test_keep_records_leaves_one_readable_record_per_run(tmp_path: Path, procs: Procs) -> None:
    sweep = small_sweep(
        tmp_path, '"controller.delta" = [1.5, 3.0]\n"links.loss" = [0.0, 0.2]\n', horizon=6.0
    )
    out, keep = tmp_path / "results.csv", tmp_path / "records"
    sweep_ok(procs, "fleet sweep", sweep, out, "--jobs", "2", "--keep-records", keep)
    _, rows = read_table(out)
    assert len(rows) == 4
    files = sorted(keep.iterdir())
    assert [f.name for f in files] == [f"run-{r['index']:06d}-{r['key']}.mcap" for r in rows]
    base = tomllib.loads((tmp_path / "base.toml").read_text(encoding="utf-8"))
    for f, row in zip(files, rows, strict=True):
        rec = read_record(f)
        assert rec.complete
        rep = summarize(rec)
        assert rec.scenario.controller.delta == row["controller.delta"]
        assert rec.scenario.links.loss == row["links.loss"]
        assert rec.scenario.run.horizon == base["run"]["horizon"]
        assert rep["steps"] == row["steps"] == 601
        assert rep["violations"] == row["violations"]
        for key in ("min_c_agents", "min_c_obstacles", "min_c_region"):
            assert rep[key] == row[key]
    # and fleet report reads them
    res = procs.fleet("fleet report", "report", files[0], "--json")
    assert res.wait(SIM_S) in (0, 1), res.output()
    assert '"steps": 601' in res.stdout


@pytest.mark.timeout(120)
def test_plot_draws_one_png_per_axis(tmp_path: Path, procs: Procs) -> None:
    pytest.importorskip("matplotlib")
    sweep = small_sweep(
        tmp_path, '"controller.delta" = [1.5, 3.0]\n"links.loss" = [0.0, 0.2]\n', horizon=4.0
    )
    plots = tmp_path / "plots"
    proc = sweep_ok(procs, "fleet sweep", sweep, tmp_path / "r.csv", "--jobs", "2", "--plot", plots)
    names = sorted(p.name for p in plots.iterdir())
    assert names == ["sweep-controller.delta.png", "sweep-links.loss.png"]
    for name in names:
        data = (plots / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        assert width > 100 and height > 100
        assert str(plots / name) in proc.stdout


@pytest.mark.timeout(120)
def test_a_failed_run_is_a_row_with_its_error_and_exit_1(tmp_path: Path, procs: Procs) -> None:
    sweep = small_sweep(tmp_path, '"agents[1].start" = [[-2.0, 4.0], [9.0, 0.0]]\n', horizon=4.0)
    out = tmp_path / "results.csv"
    proc = start_sweep(procs, "fleet sweep", sweep, out, "--jobs", "2")
    assert finish(proc) == 1, proc.output()
    assert f"{out}: 2 runs (0 already in the table, 2 run now, 1 failed)" in proc.stdout
    _, rows = read_table(out)
    assert [r["error"] is None for r in rows] == [True, False]
    assert rows[1]["error"].startswith("InfeasibleScenarioError")
    assert "agents[1].start" in rows[1]["error"]
    assert rows[0]["steps"] == 401 and rows[1]["steps"] is None
    # a re-run does not try the failed run again: it is in the table, with its error
    again = start_sweep(procs, "re-run", sweep, out, "--jobs", "2")
    assert finish(again) == 1
    assert "2 runs (2 already in the table, 0 run now, 0 failed)" in again.stdout
    assert read_table(out)[1] == rows
