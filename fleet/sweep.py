"""``fleet sweep SWEEP.toml``: many runs of one question, their table and their statistics.

A sweep file (validated like a scenario: one pydantic model per table, unknown keys refused,
every error naming its field) says what to run:

    [sweep]
    base = "configs/paper.toml"      # a scenario, or a list of them (relative to this file)
    # or, instead of base, random scenarios from fleet gen's generator:
    # [sweep.generate]
    # agents = 8                     # fleet gen's options (agents, obstacles, hears, leader)
    # seed = 0                       # the first generator seed ...
    # count = 100                    # ... and how many scenarios (seeds seed .. seed+count-1)
    sampling = "grid"                # "grid": every combination of the axes' values;
    samples = 20                     # "random": this many points, each axis value drawn at random
    repeats = 1                      # runs of each point, run.seed = base seed + repeat
    seed = 0                         # the seed of random sampling

    [axes]                           # dotted config paths -> the values to try
    "controller.delta" = [1.0, 1.5, 2.0, 3.0, 5.0]
    "links.loss" = [0.0, 0.1, 0.3]
    "agents.k" = [1.0, 2.0]          # agents.<key>: every agent; agents[2].k: the third
    "generate.agents" = [4, 8, 16]   # a generator option (with [sweep.generate] only)

Each run is one in-process simulation (the engine of ``fleet sim``), or with ``networked`` a
whole ``fleet up``. The runs are listed in a fixed order (base, then axis point, then repeat),
each with a key that hashes what it runs; the table has one row per run. Runs go to local
worker processes (``--jobs``), or to a Dask cluster (``--scheduler``).

The table is CSV by default: each row is written and flushed as its run ends, so an interrupted
sweep leaves a valid table that a re-run resumes (it skips the keys already there) and any tool
reads. Parquet (``--out X.parquet``, with pyarrow) keeps the column types and is smaller for big
sweeps; it is written from a CSV journal next to it, at the end and on Ctrl-C. At the end the
table is rewritten in run order, so the same sweep file gives the same table, wall times aside.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import itertools
import json
import math
import os
import random
import re
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from fleet.core.config import (
    Scenario,
    check_feasible,
    dumps_toml,
    parse_scenario,
    scenario_to_jsonable,
)
from fleet.core.errors import BadInputError, ConfigError, FleetError

# ---- the sweep file ------------------------------------------------------------------------


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class GenerateBase(_Table):
    """``[sweep.generate]``: random scenarios from :func:`fleet.gen.generate`."""

    agents: Annotated[int, Field(ge=1)]
    obstacles: Annotated[int, Field(ge=0)] = 0
    hears: int | Literal["all", "half", "ring"] = "all"
    leader: bool = True
    seed: Annotated[int, Field(ge=0)] = 0
    count: Annotated[int, Field(ge=1, le=1_000_000)] = 1
    #: each agent's robot, drawn from these ("unicycle,diff_drive"; fleet gen --models)
    models: str = "unicycle"


class SweepTable(_Table):
    """``[sweep]``."""

    base: str | list[str] | None = None
    generate: GenerateBase | None = None
    sampling: Literal["grid", "random"] = "grid"
    samples: Annotated[int, Field(ge=1, le=10_000_000)] | None = None
    repeats: Annotated[int, Field(ge=1, le=100_000)] = 1
    seed: Annotated[int, Field(ge=0)] = 0
    engine: Literal["auto", "scalar", "fast"] = "auto"

    @model_validator(mode="after")
    def _one_base(self) -> SweepTable:
        if (self.base is None) == (self.generate is None):
            which = "not both" if self.base is not None else "one is needed"
            raise ValueError(f"give either base (scenario files) or [sweep.generate] ({which})")
        if self.sampling == "random" and self.samples is None:
            raise ValueError('sampling = "random" needs samples (how many points to draw)')
        if isinstance(self.base, list) and not self.base:
            raise ValueError("base: an empty list of scenarios")
        return self


class SweepFile(_Table):
    sweep: SweepTable
    axes: dict[str, Annotated[list[Any], Field(min_length=1)]] = Field(default_factory=dict)


#: an axis path: dotted keys, an agent by index (agents[2].k) or every agent (agents.k)
_AXIS = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])?(\.[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])?)*$")
GENERATE = "generate"
GENERATOR_KEYS = ("agents", "obstacles", "hears", "leader", "models")


@dataclass(frozen=True)
class Base:
    """One scenario the axes apply to: from a file (``label`` its path as given) or from the
    generator (``label`` its seed)."""

    label: str
    doc: dict[str, Any] | None  # the file's document; None: made by the generator per run
    generate: dict[str, Any] | None = None


@dataclass(frozen=True)
class Task:
    """One run of the sweep: everything a worker needs, picklable."""

    index: int
    key: str
    label: str
    point: tuple[tuple[str, Any], ...]  # (axis path, value), in the file's axis order
    repeat: int
    doc: dict[str, Any] | None
    generate: dict[str, Any] | None
    engine: str
    networked: bool = False
    keep: str | None = None  # a directory for the run's record


@dataclass
class Sweep:
    path: Path
    spec: SweepFile
    bases: list[Base]
    axes: list[tuple[str, list[Any]]]
    tasks: list[Task] = field(default_factory=list)

    @property
    def axis_names(self) -> list[str]:
        return [a for a, _ in self.axes]


def _problems(err: ValidationError) -> list[tuple[str, str]]:
    out = []
    for e in err.errors():
        loc = ".".join(f'"{x}"' if "." in str(x) else str(x) for x in e["loc"])
        msg = str(e["msg"]).removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        elif e["type"] not in ("value_error", "missing"):
            msg = f"{msg} (got {e['input']!r})"
        out.append((loc, msg))
    return out


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file, its bases and its axes. Raises :class:`ConfigError`
    (exit 2) naming each bad field, or :class:`BadInputError` for a file that is missing."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInputError(f"SWEEP: no such file {str(p)!r}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise BadInputError(f"SWEEP: cannot read {str(p)!r}: {err}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError([("", f"not valid TOML: {err}")], str(p)) from None
    try:
        spec = SweepFile.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_problems(err), str(p)) from None
    bases = _bases(p, spec)
    axes = list(spec.axes.items())
    problems = _check_axes(spec, bases, axes)
    if problems:
        raise ConfigError(problems, str(p))
    sweep = Sweep(p, spec, bases, axes)
    return sweep


def _bases(path: Path, spec: SweepFile) -> list[Base]:
    sw = spec.sweep
    if sw.generate is not None:
        g = sw.generate.model_dump()
        count = g.pop("count")
        first = g.pop("seed")
        from fleet.gen import GenSpec

        try:
            GenSpec.model_validate({**g, "seed": first})
        except ValidationError as err:
            raise ConfigError(
                [(f"sweep.generate.{p}", m) for p, m in _problems(err)], str(path)
            ) from None
        return [Base(str(first + n), None, {**g, "seed": first + n}) for n in range(count)]
    names = [sw.base] if isinstance(sw.base, str) else list(sw.base or [])
    out = []
    problems = []
    for n, name in enumerate(names):
        where = "sweep.base" if isinstance(sw.base, str) else f"sweep.base[{n}]"
        f = (path.parent / name) if not Path(name).is_absolute() else Path(name)
        try:
            doc = tomllib.loads(f.read_text(encoding="utf-8"))
        except FileNotFoundError:
            problems.append((where, f"no such scenario file {name!r} (relative to the sweep file)"))
            continue
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as err:
            problems.append((where, f"cannot read the scenario {name!r}: {err}"))
            continue
        try:
            parse_scenario(doc, source=name)
        except ConfigError as err:
            problems += [(where, f"{name!r}: {p}: {m}") for p, m in err.problems]
            continue
        out.append(Base(name, doc))
    if problems:
        raise ConfigError(problems, str(path))
    return out


def apply_axis(doc: dict[str, Any], path: str, value: Any) -> None:
    """Set ``path`` (``controller.delta``, ``agents[2].k``, ``agents.k``: every agent) in a
    scenario document, making the tables on the way. Raises KeyError naming what is wrong."""
    parts = path.split(".")
    targets: list[Any] = [doc]
    for depth, part in enumerate(parts):
        m = re.fullmatch(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[([0-9]+)\])?", part)
        if m is None:
            raise KeyError(f"{part!r} is not a key")
        key, idx = m.group(1), m.group(2)
        last = depth == len(parts) - 1
        nxt: list[Any] = []
        for t in targets:
            if not isinstance(t, dict):
                raise KeyError(f"{'.'.join(parts[:depth])} is not a table")
            if last and idx is None:
                t[key] = copy.deepcopy(value)
                continue
            if key not in t:
                if idx is not None:
                    raise KeyError(f"{key} is not in the scenario")
                t[key] = {}
            child = t[key]
            if idx is not None:
                if not isinstance(child, list) or int(idx) >= len(child):
                    raise KeyError(f"{key}[{idx}]: the scenario has no such entry")
                if last:
                    child[int(idx)] = copy.deepcopy(value)
                    continue
                child = child[int(idx)]
            if isinstance(child, list):
                nxt.extend(child)  # agents.k: every agent
            else:
                nxt.append(child)
        targets = nxt


def _check_axes(
    spec: SweepFile, bases: list[Base], axes: list[tuple[str, list[Any]]]
) -> list[tuple[str, str]]:
    """Every axis path is a config field (or a generator option), and every value of it makes
    a valid scenario of the first base, alone: named as ``axes."path"[n]``."""
    problems: list[tuple[str, str]] = []
    gen = spec.sweep.generate is not None
    for path, values in axes:
        where = f'axes."{path}"'
        if not _AXIS.match(path):
            problems.append((where, "not a dotted config path (e.g. controller.delta)"))
            continue
        if path.startswith(GENERATE + "."):
            key = path.split(".", 1)[1]
            if not gen:
                problems.append((where, "a generator option needs [sweep.generate]"))
            elif key not in GENERATOR_KEYS:
                problems.append(
                    (where, f"not a generator option (one of: {', '.join(GENERATOR_KEYS)})")
                )
            else:
                for n, v in enumerate(values):
                    try:
                        _generated(dict(bases[0].generate or {}, **{key: v}))
                    except FleetError as err:
                        problems.append((f"{where}[{n}]", f"{err}"))
            continue
        if path.split(".")[0].split("[")[0] not in Scenario.model_fields:
            sections = ", ".join(Scenario.model_fields)
            problems.append((where, f"not a config section (one of: {sections})"))
            continue
        for n, v in enumerate(values):
            base = bases[0]
            doc = copy.deepcopy(base.doc) if base.doc is not None else _generated(base.generate)
            try:
                apply_axis(doc, path, v)
                parse_scenario(doc)
            except KeyError as err:
                problems.append((f"{where}[{n}]", str(err.args[0])))
            except ConfigError as err:
                msg = "; ".join(f"{p}: {m}" for p, m in err.problems)
                problems.append((f"{where}[{n}]", f"{v!r} makes a bad scenario: {msg}"))
    return problems


def _generated(options: Mapping[str, Any] | None) -> dict[str, Any]:
    from fleet.gen import generate, parse_spec

    spec = parse_spec(dict(options or {}), name=lambda f: f"generate.{f}")
    return generate(spec)


def points(sweep: Sweep) -> list[tuple[tuple[str, Any], ...]]:
    """The axis points, in order: the grid's product in the file's axis order, or ``samples``
    points drawn with the sweep's seed."""
    axes = sweep.axes
    sw = sweep.spec.sweep
    if not axes:
        return [()]
    if sw.sampling == "grid":
        return [
            tuple(zip((a for a, _ in axes), combo, strict=True))
            for combo in itertools.product(*(v for _, v in axes))
        ]
    rng = random.Random(f"fleet/sweep/{sw.seed}")
    return [tuple((a, rng.choice(v)) for a, v in axes) for _ in range(sw.samples or 0)]


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def plan_tasks(sweep: Sweep, *, networked: bool = False, keep: str | None = None) -> list[Task]:
    """Every run, in order: base, then point, then repeat. Its key hashes what it runs (the
    base's document or generator options, the point, the repeat), so a changed base file is
    run again, and the same run in another sweep file has the same key."""
    tasks: list[Task] = []
    sw = sweep.spec.sweep
    drawn = sw.sampling == "random"
    for base in sweep.bases:
        what = base.doc if base.doc is not None else {"generate": base.generate}
        for n, point in enumerate(points(sweep)):
            for r in range(sw.repeats):
                # a random draw may repeat a point: its ordinal tells the runs apart
                ident = [what, list(point), r, networked] + ([n] if drawn else [])
                key = _digest(ident)
                tasks.append(
                    Task(
                        index=len(tasks),
                        key=key,
                        label=base.label,
                        point=point,
                        repeat=r,
                        doc=base.doc,
                        generate=base.generate,
                        engine=sw.engine,
                        networked=networked,
                        keep=keep,
                    )
                )
    sweep.tasks = tasks
    return tasks


# ---- one run ---------------------------------------------------------------------------------

#: the table's columns before the axes, and after them
LEAD_COLUMNS = ("index", "key", "scenario", "scenario_hash")
#: the outcome of a run: what the engine decides (not the bookkeeping, not the wall time)
OUTCOME_COLUMNS = (
    "safe",
    "reached",
    "min_c_agents",
    "min_c_obstacles",
    "min_c_region",
    "violations",
    "violations_agents",
    "violations_obstacles",
    "violations_region",
    "violations_mutual",
    "violations_one_way",
    "violations_unheard",
    "link_drops",
    "t_converge",
    "steps",
)
TAIL_COLUMNS = ("repeat", "seed", *OUTCOME_COLUMNS, "wall_s", "error")


def columns(axis_names: Sequence[str]) -> list[str]:
    return [*LEAD_COLUMNS, *axis_names, *TAIL_COLUMNS]


def scenario_for(task: Task) -> Scenario:
    """The task's scenario: its base with the point applied, and the repeat's seed."""
    gen = dict(task.generate or {})
    for path, value in task.point:
        if path.startswith(GENERATE + "."):
            gen[path.split(".", 1)[1]] = value
    doc = copy.deepcopy(task.doc) if task.doc is not None else _generated(gen)
    seeded = False
    for path, value in task.point:
        if not path.startswith(GENERATE + "."):
            apply_axis(doc, path, value)
            seeded = seeded or path == "run.seed"
    if task.repeat and not seeded:
        run = doc.setdefault("run", {})
        run["seed"] = int(run.get("seed", 0)) + task.repeat
    sc = parse_scenario(doc, source=task.label)
    check_feasible(sc, task.label)
    return sc


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def run_task(task: Task) -> dict[str, Any]:
    """One run, as one row of the table. Never raises: a run that fails has its ``error``."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {
        "index": task.index,
        "key": task.key,
        "scenario": task.label,
        "scenario_hash": None,
        "repeat": task.repeat,
        "seed": None,
    }
    row.update(dict.fromkeys(TAIL_COLUMNS))
    row.update({path: value for path, value in task.point})
    row["repeat"] = task.repeat
    try:
        sc = scenario_for(task)
        row["scenario_hash"] = _digest(scenario_to_jsonable(sc))
        row["seed"] = sc.run.seed
        row.update(_networked(sc, task) if task.networked else _in_process(sc, task))
    except Exception as err:  # one bad run never kills a sweep: it is a row with its error
        row["error"] = f"{type(err).__name__}: {err}".replace("\n", "; ")
    row["wall_s"] = time.perf_counter() - t0
    return row


def _in_process(sc: Scenario, task: Task) -> dict[str, Any]:
    from fleet.record import viewer_sinks
    from fleet.record.keeping import KeepingRecorder
    from fleet.sim import simulate

    if task.keep is None:
        res = simulate(sc, None, None, task.engine)
    else:
        out = Path(task.keep) / f"run-{task.index:06d}-{task.key}.mcap"
        out.parent.mkdir(parents=True, exist_ok=True)
        with KeepingRecorder(out, sc, mode="sim", sinks=viewer_sinks(sc)) as rec:
            res = simulate(sc, rec, None, task.engine)
            rec.finish(reason=res.reason)
    m = res.monitor
    tol = sc.run.goal_tolerance
    return {
        "safe": m.counts["violation"] == 0,
        "reached": all(e <= tol for e in res.final_errors),
        "min_c_agents": _finite(m.min_c_agents),
        "min_c_obstacles": _finite(m.min_c_obstacles),
        "min_c_region": _finite(m.min_c_region),
        "violations": m.counts["violation"],
        "violations_agents": m.violation_kinds["agents"],
        "violations_obstacles": m.violation_kinds["obstacles"],
        "violations_region": m.violation_kinds["region"],
        **{f"violations_{h}": n for h, n in m.violation_pairs.items()},
        "link_drops": m.counts["link_drop"],
        "t_converge": None if m.reached_step is None else m.reached_step * sc.run.dt,
        "steps": res.steps,
    }


def _first_all_within(rec: Any, goals: list[tuple[float, float]], tol: float) -> int | None:
    """The first step of a record at which every agent is within ``tol`` of its goal."""
    import numpy as np

    tb = rec.steps
    if not len(tb):
        return None
    g = np.array(goals, dtype=np.float64).reshape(-1, 2)
    within = (np.hypot(tb.x - g[:, 0], tb.y - g[:, 1]) <= tol).all(axis=1)
    hit = np.flatnonzero(within)
    return int(tb.k[hit[0]]) if hit.shape[0] else None


def _networked(sc: Scenario, task: Task) -> dict[str, Any]:
    """The run through ``fleet up`` (its own processes over Zenoh), read back from its record."""
    from fleet.record.reader import read_record
    from fleet.report import summarize

    with tempfile.TemporaryDirectory(prefix="fleet-sweep-") as tmp:
        cfg = Path(tmp) / "scenario.toml"
        doc = sc.model_dump(mode="json", by_alias=True, exclude_none=True)
        cfg.write_text(dumps_toml(doc), encoding="utf-8")
        out = (
            Path(task.keep) / f"run-{task.index:06d}-{task.key}.mcap"
            if task.keep
            else Path(tmp) / "run.mcap"
        )
        out.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "fleet.cli", "up", str(cfg), "--out", str(out), "--quiet"]
        cmd += ["--run-id", f"sweep-{task.key}-{os.getpid()}"]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode not in (0, 1):
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            raise RuntimeError(f"fleet up exited {proc.returncode}: {' | '.join(tail)}")
        rec = read_record(out)
        rep = summarize(rec)
    from fleet.supervisor.monitor import PAIR_HEARINGS, pair_hearing, violation_kind

    kinds = {"agents": 0, "obstacles": 0, "region": 0}
    pairs = dict.fromkeys(PAIR_HEARINGS, 0)
    for e in rec.events:
        if e.kind == "violation":
            kinds[violation_kind(e)] += 1
            if violation_kind(e) == "agents":
                pairs[pair_hearing(sc, e.agents[0], e.agents[1])] += 1
    tol = sc.run.goal_tolerance
    goals = [(a.goal[0], a.goal[1]) for a in sc.agents]
    first = _first_all_within(rec, goals, tol)
    all_reached = all(a["reached"] for a in rep["agents"])
    return {
        "safe": rep["violations"] == 0,
        "reached": all_reached,
        "min_c_agents": rep["min_c_agents"],
        "min_c_obstacles": rep["min_c_obstacles"],
        "min_c_region": rep["min_c_region"],
        "violations": rep["violations"],
        "violations_agents": kinds["agents"],
        "violations_obstacles": kinds["obstacles"],
        "violations_region": kinds["region"],
        **{f"violations_{h}": n for h, n in pairs.items()},
        "link_drops": rep["link_drops"],
        "t_converge": None if first is None else first * sc.run.dt,
        "steps": rep["steps"],
    }


# ---- the table -------------------------------------------------------------------------------


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list | dict):
        return json.dumps(v)
    return str(v)


def _parse_cell(text: str, column: str) -> Any:
    if text == "":
        return None
    if column in ("safe", "reached"):
        return text == "true"
    if column in ("scenario", "key", "scenario_hash", "error"):
        return text
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    if text in ("true", "false"):
        return text == "true"
    try:
        return json.loads(text)
    except ValueError:
        return text


def read_table(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """The columns and rows of a results table (CSV, or Parquet with pyarrow); a row cut off
    by a crash (the last line, unfinished) is dropped."""
    if path.suffix == ".parquet":
        pq = _pyarrow()
        table = pq.read_table(path)
        return list(table.column_names), table.to_pylist()
    with open(path, newline="", encoding="utf-8") as f:
        text = f.read()
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines = lines[:-1]  # the row being written when the sweep was killed
    reader = csv.reader(lines)
    header = next(reader, None)
    if header is None:
        return [], []
    rows = []
    for rec in reader:
        if len(rec) != len(header):
            continue
        rows.append({c: _parse_cell(v, c) for c, v in zip(header, rec, strict=True)})
    return header, rows


def _pyarrow() -> Any:
    try:
        import pyarrow.parquet as pq
    except ModuleNotFoundError:
        from fleet.core.errors import MissingExtraError

        raise MissingExtraError(
            "--out *.parquet needs pyarrow (pip install pyarrow); a .csv table needs nothing"
        ) from None
    return pq


class Table:
    """The results, as they come: appended and flushed row by row to a CSV file (the table
    itself, or the journal of a Parquet table)."""

    def __init__(self, out: Path, cols: list[str]) -> None:
        self.out = out
        self.cols = cols
        self.parquet = out.suffix == ".parquet"
        if out.suffix not in (".csv", ".parquet"):
            raise BadInputError(f"--out: {str(out)!r} must end in .csv or .parquet")
        if self.parquet:
            _pyarrow()
        self.journal = out.with_name(out.name + ".journal.csv") if self.parquet else out
        self.rows: dict[str, dict[str, Any]] = {}
        self._load()
        self._f: Any = None

    def _load(self) -> None:
        for path in (self.out, self.journal) if self.parquet else (self.out,):
            if not path.exists():
                continue
            try:
                header, rows = read_table(path)
            except Exception as err:
                raise BadInputError(f"--out: cannot read {str(path)!r} to resume: {err}") from None
            if header and header != self.cols:
                raise BadInputError(
                    f"--out: {str(path)!r} is the table of another sweep (its columns are "
                    f"{', '.join(header)}); give another --out"
                )
            for r in rows:
                self.rows[str(r["key"])] = r

    def done(self) -> set[str]:
        return set(self.rows)

    def open(self) -> None:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        fresh = not self.journal.exists() or self.journal.stat().st_size == 0
        if not fresh:
            with open(self.journal, "rb") as f:  # a torn last line: end it, so rows stay rows
                f.seek(0, os.SEEK_END)
                if f.tell() > 0:
                    f.seek(-1, os.SEEK_END)
                    torn = f.read(1) != b"\n"
            if torn:
                self._rewrite_journal()
        self._f = open(self.journal, "a", newline="", encoding="utf-8")  # noqa: SIM115
        self._w = csv.writer(self._f)
        if fresh:
            self._w.writerow(self.cols)
            self._f.flush()

    def _rewrite_journal(self) -> None:
        self._write_csv(self.journal, sorted(self.rows.values(), key=_order))

    def add(self, row: dict[str, Any]) -> None:
        self.rows[str(row["key"])] = row
        self._w.writerow([_cell(row.get(c)) for c in self.cols])
        self._f.flush()

    def close(self) -> None:
        """Rewrite the table in run order (and the Parquet file from its journal)."""
        if self._f is not None:
            self._f.close()
            self._f = None
        rows = sorted(self.rows.values(), key=_order)
        if self.parquet:
            import pyarrow as pa

            pq = _pyarrow()
            arrays = {c: _arrow_column(pa, [r.get(c) for r in rows]) for c in self.cols}
            tmp = self.out.with_name(self.out.name + ".tmp")
            pq.write_table(pa.table(arrays), tmp)
            os.replace(tmp, self.out)
        self._write_csv(self.journal, rows)

    def _write_csv(self, path: Path, rows: Iterable[dict[str, Any]]) -> None:
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(self.cols)
            for r in rows:
                w.writerow([_cell(r.get(c)) for c in self.cols])
        os.replace(tmp, path)


def _arrow_column(pa: Any, values: list[Any]) -> Any:
    """A column of one Arrow type; values of mixed types (an axis of 3 and "all") as text."""
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([v if v is None or isinstance(v, str) else json.dumps(v) for v in values])


def _order(row: Mapping[str, Any]) -> tuple[int, str]:
    idx = row.get("index")
    return (idx if isinstance(idx, int) else 1 << 62, str(row.get("key")))


# ---- running ---------------------------------------------------------------------------------


def _quiet_worker() -> None:
    """A local worker leaves Ctrl-C to the sweep, which ends it; and it ends itself if the
    sweep is gone without ending it (killed: no cleanup ran)."""
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)  # the sweep that started this worker is gone: no one wants its results

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def run_local(tasks: Sequence[Task], jobs: int) -> Iterator[dict[str, Any]]:
    """The rows of ``tasks`` as they end, on ``jobs`` local worker processes (spawned: a
    forked child of a process that opened Zenoh hangs), or in this process for ``jobs == 1``."""
    if jobs <= 1 or len(tasks) <= 1:
        for t in tasks:
            yield run_task(t)
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_quiet_worker)
    pending = set()
    todo = iter(tasks)
    try:
        for t in itertools.islice(todo, 2 * jobs):
            pending.add(pool.submit(run_task, t))
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                try:
                    row = f.result()
                except BrokenProcessPool:
                    raise FleetError(
                        "a worker process died; the table holds the runs that ended: run the "
                        "sweep again to resume"
                    ) from None
                yield row
                for t in itertools.islice(todo, 1):
                    pending.add(pool.submit(run_task, t))
    finally:
        for f in pending:
            f.cancel()
        # the runs in flight are lost: end the workers by pid (they are this process's own)
        workers = list(multiprocessing.active_children())
        for w in workers:
            w.terminate()
        for w in workers:
            w.join(timeout=5)
        # then the pool, waiting for its manager thread (it sees its workers gone): one still
        # running at exit races the interpreter's exit hook for its wake-up pipe, which then
        # prints a traceback ("Bad file descriptor") after an interrupted sweep
        pool.shutdown(wait=True, cancel_futures=True)


def run_dask(tasks: Sequence[Task], scheduler: str) -> Iterator[dict[str, Any]]:
    """The rows of ``tasks`` as they end, on a Dask distributed cluster. Connects at once (so a
    bad address fails before anything is written) and checks that every worker runs this
    version of fleet."""
    import concurrent.futures
    import importlib
    import importlib.metadata

    from fleet.core.errors import TransportError

    try:
        dist: Any = importlib.import_module("distributed")  # untyped: used as Any
    except ModuleNotFoundError:
        from fleet.core.errors import MissingExtraError

        raise MissingExtraError(
            "--scheduler needs Dask's distributed scheduler, the optional extra 'cluster': "
            "pip install -e '.[cluster]'"
        ) from None
    try:
        client = dist.Client(scheduler, timeout="10s")
    except ValueError as err:
        raise BadInputError(
            f"--scheduler: {scheduler!r} is not a scheduler address (tcp://HOST:PORT): {err}"
        ) from None
    except (OSError, TimeoutError) as err:
        raise TransportError(f"--scheduler: cannot reach {scheduler}: {err}") from None
    try:
        mine = importlib.metadata.version("fleet")
        # a stdlib function, so that it runs on a worker without fleet too
        theirs = client.run(importlib.metadata.version, "fleet", on_error="return")
        bad = {w: v for w, v in theirs.items() if v != mine}
        if bad:
            what = ", ".join(f"{w}: {v!r}" for w, v in sorted(bad.items()))
            raise TransportError(
                f"--scheduler: workers without fleet {mine} (each needs the same install): {what}"
            )
        if not theirs:
            print(f"fleet sweep: {scheduler} has no worker yet; waiting for one", file=sys.stderr)
    except BaseException:
        client.close()
        raise
    return _dask_rows(client, tasks, scheduler, concurrent.futures.CancelledError)


def _dask_rows(
    client: Any, tasks: Sequence[Task], scheduler: str, cancelled: type[BaseException]
) -> Iterator[dict[str, Any]]:
    import importlib

    from fleet.core.errors import TransportError

    dist: Any = importlib.import_module("distributed")
    futures = []
    try:
        futures = client.map(run_task, list(tasks), pure=False)
        try:
            for f in dist.as_completed(futures):
                yield f.result()
        except (cancelled, OSError) as err:
            raise TransportError(
                f"--scheduler: lost the cluster at {scheduler}: {err}; the table holds the runs "
                "that ended: run the sweep again to resume"
            ) from None
    finally:
        client.cancel(futures)
        client.close()


# ---- statistics ------------------------------------------------------------------------------


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval of a proportion (95% by default); (0, 1) for n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    d = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _median(values: list[float]) -> float | None:
    if not values:
        return None
    v = sorted(values)
    mid = len(v) // 2
    return v[mid] if len(v) % 2 else (v[mid - 1] + v[mid]) / 2


@dataclass(frozen=True)
class Stat:
    """One axis value's runs: the rates with their 95% Wilson intervals."""

    axis: str
    value: Any
    runs: int
    failed: int
    safe: int
    reached: int
    safe_ci: tuple[float, float]
    reached_ci: tuple[float, float]
    t_converge_median: float | None

    @property
    def safe_rate(self) -> float | None:
        return self.safe / self.runs if self.runs else None

    @property
    def reached_rate(self) -> float | None:
        return self.reached / self.runs if self.runs else None


def statistics(rows: Sequence[Mapping[str, Any]], axis_names: Sequence[str]) -> list[Stat]:
    """Per axis value (and, for a sweep with no axes, the whole sweep under ``"all"``): runs,
    safe and reached counts and rates with Wilson intervals, median time to converge. A run
    that failed (error) is counted apart, not as unsafe."""
    groups: list[tuple[str, Any, list[Mapping[str, Any]]]] = []
    for axis in axis_names or ["all"]:
        values: dict[str, tuple[Any, list[Mapping[str, Any]]]] = {}
        for r in rows:
            v = r.get(axis) if axis != "all" else "all"
            values.setdefault(json.dumps(v, sort_keys=True), (v, []))[1].append(r)
        for _, (v, rs) in sorted(values.items(), key=lambda kv: _sort_key(kv[1][0])):
            groups.append((axis, v, rs))
    out = []
    for axis, v, rs in groups:
        ok = [r for r in rs if not r.get("error")]
        safe = sum(1 for r in ok if r.get("safe"))
        reached = sum(1 for r in ok if r.get("reached"))
        tc = [float(r["t_converge"]) for r in ok if r.get("t_converge") is not None]
        out.append(
            Stat(
                axis=axis,
                value=v,
                runs=len(ok),
                failed=len(rs) - len(ok),
                safe=safe,
                reached=reached,
                safe_ci=wilson(safe, len(ok)),
                reached_ci=wilson(reached, len(ok)),
                t_converge_median=_median(tc),
            )
        )
    return out


def _sort_key(v: Any) -> tuple[int, Any]:
    if isinstance(v, bool):
        return (1, int(v))
    if isinstance(v, int | float):
        return (0, float(v))
    return (2, json.dumps(v, sort_keys=True))


def _rate(k: int, n: int, ci: tuple[float, float]) -> str:
    return "n/a" if not n else f"{k / n:6.1%} [{ci[0]:.1%}, {ci[1]:.1%}]"


def render_stats(stats: Sequence[Stat]) -> str:
    lines = [
        f"{'axis':<24} {'value':>10} {'runs':>6} {'failed':>6}  {'safe (95% CI)':<22} "
        f"{'reached (95% CI)':<22} {'t_converge':>10}"
    ]
    for s in stats:
        tc = "n/a" if s.t_converge_median is None else f"{s.t_converge_median:.2f} s"
        value = json.dumps(s.value) if not isinstance(s.value, str) else s.value
        lines.append(
            f"{s.axis:<24} {value:>10} {s.runs:>6} {s.failed:>6}  "
            f"{_rate(s.safe, s.runs, s.safe_ci):<22} {_rate(s.reached, s.runs, s.reached_ci):<22} "
            f"{tc:>10}"
        )
    return "\n".join(lines)


# ---- the whole sweep -------------------------------------------------------------------------


@dataclass
class Outcome:
    total: int
    skipped: int
    ran: int
    failed: int
    interrupted: bool
    rows: list[dict[str, Any]]
    stats: list[Stat]


def run_sweep(
    sweep: Sweep,
    out: Path,
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    networked: bool = False,
    keep: Path | None = None,
    progress: Callable[[int, int, int], None] | None = None,
) -> Outcome:
    """Run what the table at ``out`` does not hold yet; the table holds every run after."""
    tasks = plan_tasks(sweep, networked=networked, keep=str(keep) if keep else None)
    table = Table(out, columns(sweep.axis_names))
    done = table.done()
    todo = [t for t in tasks if t.key not in done]
    skipped = len(tasks) - len(todo)
    rows_iter = run_dask(todo, scheduler) if scheduler else run_local(todo, jobs)
    ran = failed = 0
    interrupted = False
    table.open()
    try:
        if progress is not None:
            progress(skipped, len(tasks), 0)
        for row in rows_iter:
            table.add(row)
            ran += 1
            failed += bool(row.get("error"))
            if progress is not None:
                progress(skipped + ran, len(tasks), failed)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        close = getattr(rows_iter, "close", None)
        if close is not None:
            close()  # ends the workers (local) or cancels the futures (Dask)
        keys = {t.key for t in tasks}
        # rows of runs this sweep no longer has (a base file changed): not this sweep's table
        table.rows = {k: r for k, r in table.rows.items() if k in keys}
        table.close()
    rows = [r for r in sorted(table.rows.values(), key=_order) if str(r["key"]) in keys]
    return Outcome(
        total=len(tasks),
        skipped=skipped,
        ran=ran,
        failed=failed,
        interrupted=interrupted,
        rows=rows,
        stats=statistics(rows, sweep.axis_names),
    )
