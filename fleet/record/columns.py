"""The record's steps in columns: :class:`BatchBuilder` packs steps into
:class:`~fleet.core.wire.StepBatch` messages (the writer's side), :class:`StepTable` holds them
read back as numpy arrays (the reader's), and :class:`Lows` the fleet's least c of every step.

A batch's columns are little-endian packed arrays (their dtypes below); per-agent columns are
``[steps, agents]``, step-major. See docs/record.md#the-steps-in-columns.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
import numpy.typing as npt

from fleet.core.control import Command
from fleet.core.wire import Step, StepBatch

#: the per-step and per-agent columns of a batch, and their dtypes
STEP_COLUMNS = {"k": "<i8", "t": "<f8", "rtf": "<f8", "late": "<i8"}
AGENT_COLUMNS = {
    "x": "<f8",
    "y": "<f8",
    "theta": "<f8",
    "u": "<f8",
    "omega": "<f8",
    "V": "<f8",
    "phi": "<f8",
    "status": "<i4",
    "stopped": "u1",
    "away": "u1",
    "heard": "<u2",
    "oldest": "<i4",
    "min_c_agents": "<f8",
    "min_c_obstacles": "<f8",
    "c_region": "<f8",
}
#: the near pairs' columns (one row per pair), with their per-step counts ``<name>_n``
NEAR_COLUMNS = {"near": ("a", "b"), "near_obstacles": ("a", "m")}
#: bytes a batch holds per agent and step (the near pairs aside)
#: the per-agent flags, each from a step's list of ids (``stopped``, ``away``)
FLAGS = ("stopped", "away")
AGENT_BYTES = sum(np.dtype(d).itemsize for d in AGENT_COLUMNS.values())
#: a batch holds at most about this many bytes: steps = this // (AGENT_BYTES * agents)
BATCH_BYTES = 4 << 20

F64 = npt.NDArray[np.float64]


def batch_steps(agents: int, flush_every: int) -> int:
    """How many steps a batch of this fleet holds: about :data:`BATCH_BYTES`, at most
    ``flush_every`` (a batch is written at the latest when the file is flushed)."""
    return max(1, min(flush_every, BATCH_BYTES // max(AGENT_BYTES * agents, 1)))


def _oldest(ages: list[list[int]], n: int) -> list[int]:
    if not ages:
        return [-1] * n
    return [max(a) if a else -1 for a in ages]


class BatchBuilder:
    """Steps into columns, :meth:`pack` into a :class:`StepBatch`; keeps what the record's
    summary needs of every step (the last positions, the least c, the NaNs)."""

    def __init__(self, ids: Sequence[int], proximity: Sequence[bool]) -> None:
        agents = len(ids)
        self.agents = agents
        self._index = {i: a for a, i in enumerate(ids)}
        self._keep = np.array(proximity, dtype=np.bool_)
        self._all_keep = bool(self._keep.all())
        self._zeros = bytes(agents)
        self._new()
        self.lows = [math.inf, math.inf, math.inf]
        self.nonfinite = 0
        self.last: tuple[float, list[float], list[float]] | None = None

    def _new(self) -> None:
        self.rows = 0
        self._segments: list[dict[str, Any]] = []  # blocks of rows added as arrays
        self._open = 0  # rows in the lists below, after the segments
        self._step: dict[str, list[Any]] = {name: [] for name in STEP_COLUMNS}
        self._agent: dict[str, list[Any]] = {
            name: [] for name in AGENT_COLUMNS if name not in FLAGS
        }
        self._flags = {name: bytearray() for name in FLAGS}
        self._near: dict[str, list[Any]] = {}
        for name, (first, second) in NEAR_COLUMNS.items():
            for col in ("n", first, second, "c"):
                self._near[f"{name}_{col}"] = []
        self._errors: list[tuple[int, int, str]] = []

    def add(self, step: Step) -> None:
        """One step (its ``heard`` and ``age_steps`` are summed up: how many, the oldest)."""
        n = self.agents
        st = self._step
        st["k"].append(step.k)
        st["t"].append(step.t)
        st["rtf"].append(math.nan if step.rtf is None else step.rtf)
        st["late"].append(-1 if step.late is None else step.late)
        ag = self._agent
        ag["x"].extend(step.x)
        ag["y"].extend(step.y)
        ag["theta"].extend(step.theta)
        u, om, v, phi, status = zip(*step.cmd, strict=True) if step.cmd else ((),) * 5
        ag["u"].extend(u)
        ag["omega"].extend(om)
        ag["V"].extend(v)
        ag["phi"].extend(phi)
        ag["status"].extend(status)
        ag["heard"].extend([len(h) for h in step.heard] if step.heard else [0] * n)
        ag["oldest"].extend(_oldest(step.age_steps, n))
        ag["min_c_agents"].extend(step.min_c_agents)
        ag["min_c_obstacles"].extend(step.min_c_obstacles)
        ag["c_region"].extend(step.c_region)
        for name in FLAGS:
            flags = self._flags[name]
            base = len(flags)
            flags += self._zeros
            ids = getattr(step, name)
            if ids:
                index = self._index
                for i in ids:
                    flags[base + index[i]] = 1
        near = self._near
        near["near_n"].append(len(step.near))
        for a, b, c in step.near:
            near["near_a"].append(a)
            near["near_b"].append(b)
            near["near_c"].append(c)
        near["near_obstacles_n"].append(len(step.near_obstacles))
        for a, m, c in step.near_obstacles:
            near["near_obstacles_a"].append(a)
            near["near_obstacles_m"].append(m)
            near["near_obstacles_c"].append(c)
        for i, why in step.errors:
            self._errors.append((step.k, i, why))
        self.rows += 1
        self._open += 1

    def add_rows(self, cols: dict[str, Any]) -> None:
        """Consecutive steps as arrays (what :func:`unpack` gives of a batch: per-step
        columns ``[n]``, per-agent ``[n, agents]``, the near pairs' rows with their counts
        per step, ``errors`` as (k, agent id, why)): no Python object per step or agent."""
        rows = int(cols["k"].shape[0])
        if rows == 0:
            return
        self._seal()
        seg: dict[str, Any] = {}
        for name, dt in STEP_COLUMNS.items():
            seg[name] = np.asarray(cols[name], dtype=dt).reshape(rows)
        for name, dt in AGENT_COLUMNS.items():
            seg[name] = np.asarray(cols[name], dtype=dt).reshape(rows, self.agents)
        for name, (first, second) in NEAR_COLUMNS.items():
            seg[f"{name}_n"] = np.asarray(cols[f"{name}_n"], dtype="<i4").reshape(rows)
            for col in (first, second, "c"):
                dt = "<f8" if col == "c" else "<i4"
                seg[f"{name}_{col}"] = np.asarray(cols[f"{name}_{col}"], dtype=dt)
        self._segments.append(seg)
        self._errors += list(cols.get("errors", ()))
        self.rows += rows

    def _seal(self) -> None:
        """The rows added one by one so far, as a segment of arrays."""
        rows = self._open
        if rows == 0:
            return
        seg: dict[str, Any] = {}
        for name, dt in STEP_COLUMNS.items():
            seg[name] = np.array(self._step[name], dtype=dt)
        for name, dt in AGENT_COLUMNS.items():
            if name in FLAGS:
                arr = np.frombuffer(bytes(self._flags[name]), dtype=dt)
            else:
                arr = np.array(self._agent[name], dtype=dt)
            seg[name] = arr.reshape(rows, self.agents)
        for name, values in self._near.items():
            dt = "<f8" if name.endswith("_c") else "<i4"
            seg[name] = np.array(values, dtype=dt)
        self._segments.append(seg)
        self._open = 0
        self._step = {name: [] for name in STEP_COLUMNS}
        self._agent = {name: [] for name in AGENT_COLUMNS if name not in FLAGS}
        self._flags = {name: bytearray() for name in FLAGS}
        self._near = {name: [] for name in self._near}

    def pack(self) -> tuple[StepBatch, dict[str, Any]]:
        """The batch of the steps added since the last pack, and its columns as arrays."""
        self._seal()
        rows = self.rows
        segs = self._segments
        cols: dict[str, Any] = {}
        for name in (*STEP_COLUMNS, *AGENT_COLUMNS, *self._near):
            parts = [seg[name] for seg in segs]
            cols[name] = parts[0] if len(parts) == 1 else np.concatenate(parts)
        if not segs:  # an empty batch
            for name, dt in STEP_COLUMNS.items():
                cols[name] = np.zeros(0, dtype=dt)
            for name, dt in AGENT_COLUMNS.items():
                cols[name] = np.zeros((0, self.agents), dtype=dt)
            for name in self._near:
                cols[name] = np.zeros(0, dtype="<f8" if name.endswith("_c") else "<i4")
        self._summarize(cols)
        batch = StepBatch(
            n=rows,
            agents=self.agents,
            errors=self._errors,
            **{name: arr.tobytes() for name, arr in cols.items()},
        )
        cols["errors"] = self._errors
        self._new()
        return batch, cols

    def _summarize(self, cols: dict[str, Any]) -> None:
        for n, name in enumerate(("min_c_agents", "min_c_obstacles", "c_region")):
            arr = cols[name]
            if name == "c_region" and not self._all_keep:
                arr = arr[:, self._keep]
            if arr.size:
                nan = np.isnan(arr)
                self.nonfinite += int(nan.sum())
                lo = float(np.min(arr, initial=math.inf, where=~nan))
                if lo < self.lows[n]:
                    self.lows[n] = lo
        if self.rows:
            self.last = (
                float(cols["t"][-1]),
                cols["x"][-1].tolist(),
                cols["y"][-1].tolist(),
            )


def _frombuf(batch: StepBatch, name: str, dtype: str) -> npt.NDArray[Any]:
    return np.frombuffer(getattr(batch, name), dtype=dtype)


def unpack(batch: StepBatch) -> dict[str, Any] | None:
    """A batch's columns as numpy arrays, or None when its lengths do not fit together."""
    n, agents = batch.n, batch.agents
    cols: dict[str, Any] = {}
    try:
        for name, dt in STEP_COLUMNS.items():
            cols[name] = _frombuf(batch, name, dt)
            if cols[name].shape[0] != n:
                return None
        for name, dt in AGENT_COLUMNS.items():
            cols[name] = _frombuf(batch, name, dt).reshape(n, agents)
        for name, (first, second) in NEAR_COLUMNS.items():
            counts = _frombuf(batch, f"{name}_n", "<i4")
            cols[f"{name}_n"] = counts
            total = int(counts.sum()) if counts.shape[0] == n else -1
            for col in (first, second, "c"):
                arr = _frombuf(batch, f"{name}_{col}", "<f8" if col == "c" else "<i4")
                if arr.shape[0] != total:
                    return None
                cols[f"{name}_{col}"] = arr
    except ValueError:  # a buffer whose size is no multiple of its shape
        return None
    cols["errors"] = list(batch.errors)
    return cols


@dataclass
class Lows:
    """Every step's least c over the fleet (NaN skipped; inf: none), whatever the table
    keeps: ``k``, ``agents``, ``obstacles``, ``region`` (proximity agents only), and how many
    per-agent values were NaN (``nonfinite``)."""

    k: npt.NDArray[np.int64]
    agents: F64
    obstacles: F64
    region: F64
    nonfinite: npt.NDArray[np.int64]


def lows_of(cols: dict[str, Any], keep: npt.NDArray[np.bool_]) -> Lows:
    """The :class:`Lows` of a batch's columns (``keep``: the agents with proximity)."""
    out = []
    bad = np.zeros(cols["k"].shape[0], dtype=np.int64)
    for name in ("min_c_agents", "min_c_obstacles", "c_region"):
        arr = cols[name]
        if name == "c_region" and not keep.all():
            arr = arr[:, keep]
        nan = np.isnan(arr)
        bad += nan.sum(axis=1)
        out.append(np.min(arr, axis=1, initial=math.inf, where=~nan))
    return Lows(cols["k"].astype(np.int64), out[0], out[1], out[2], bad)


def _cat(parts: list[Any], dtype: str, shape: tuple[int, ...]) -> Any:
    return np.concatenate(parts) if parts else np.zeros(shape, dtype=dtype)


class StepTable:
    """The steps of a record (or every ``every``-th of them, and the last), as arrays: per
    step ``k``, ``t``, ``rtf`` (NaN: none), ``late`` (-1: none); per step and agent ``x``,
    ``y``, ``theta``, ``u``, ``omega``, ``V``, ``phi``, ``status``, ``stopped`` and ``away`` (bool),
    ``heard`` (positions used), ``oldest`` (the oldest one's age in steps, -1: none),
    ``min_c_agents``, ``min_c_obstacles``, ``c_region``; the near pairs as parallel arrays
    (``near_s`` the row, ``near_a``, ``near_b``, ``near_c``; ``near_obstacles_s``, ``_a``,
    ``_m``, ``_c``); ``errors`` as (k, agent id, why); ``lows``, every step's fleet minima.

    ``table[r]`` is row r as a :class:`StepRow`; iterating gives every row."""

    def __init__(self, agents: int, ids: Sequence[int], every: int = 1) -> None:
        self.agents = agents
        self.ids = list(ids)
        self.every = every
        self._parts: list[dict[str, Any]] = []
        self._lows: list[Lows] = []
        self._built = False
        self._pending: dict[str, Any] | None = None  # the last row seen, if not kept
        self.errors: list[tuple[int, int, str]] = []
        self.k: npt.NDArray[np.int64] = np.zeros(0, dtype=np.int64)

    def add(self, cols: dict[str, Any], keep: npt.NDArray[np.bool_]) -> None:
        """A batch's columns (from :func:`unpack`), decimated to ``every`` as they come."""
        self._lows.append(lows_of(cols, keep))
        self.errors += cols["errors"]
        rows = cols["k"].shape[0]
        if rows == 0:
            return
        if self.every > 1:
            pick = np.flatnonzero(cols["k"] % self.every == 0)
            last = rows - 1
            self._pending = _take(cols, np.array([last])) if last not in set(pick[-1:]) else None
            if pick.shape[0] == 0:
                return
            cols = _take(cols, pick)
        self._parts.append(cols)

    def build(self) -> StepTable:
        """Join the batches (sorted by step). Called by the reader once every batch is in."""
        if self._pending is not None:
            self._parts.append(self._pending)
            self._pending = None
        parts = self._parts
        n = self.agents
        ks = [p["k"] for p in parts]
        k = _cat(ks, "<i8", (0,))
        order = np.argsort(k, kind="stable")
        sorted_already = bool(np.all(order == np.arange(order.shape[0])))
        for name, dt in STEP_COLUMNS.items():
            arr = _cat([p[name] for p in parts], dt, (0,))
            setattr(self, name, arr if sorted_already else arr[order])
        for name, dt in AGENT_COLUMNS.items():
            arr = _cat([p[name] for p in parts], dt, (0, n))
            if name in FLAGS:
                arr = arr.astype(np.bool_)
            setattr(self, name, arr if sorted_already else arr[order])
        rank = np.empty_like(order)
        rank[order] = np.arange(order.shape[0])
        for name, (first, second) in NEAR_COLUMNS.items():
            rows: list[Any] = []
            base = 0
            for p in parts:
                counts = p[f"{name}_n"]
                rows.append(np.repeat(np.arange(base, base + counts.shape[0]), counts))
                base += counts.shape[0]
            s = rank[_cat(rows, "<i8", (0,))].astype(np.int64)
            cols = {
                col: _cat([p[f"{name}_{col}"] for p in parts], "<i4", (0,))
                for col in (first, second)
            }
            c = _cat([p[f"{name}_c"] for p in parts], "<f8", (0,))
            by = np.argsort(s, kind="stable")
            setattr(self, f"{name}_s", s[by])
            setattr(self, f"{name}_{first}", cols[first].astype(np.int64)[by])
            setattr(self, f"{name}_{second}", cols[second].astype(np.int64)[by])
            setattr(self, f"{name}_c", c[by])
        lows = self._lows
        self.lows = Lows(
            _cat([x.k for x in lows], "<i8", (0,)),
            _cat([x.agents for x in lows], "<f8", (0,)),
            _cat([x.obstacles for x in lows], "<f8", (0,)),
            _cat([x.region for x in lows], "<f8", (0,)),
            _cat([x.nonfinite for x in lows], "<i8", (0,)),
        )
        lo_order = np.argsort(self.lows.k, kind="stable")
        for name in ("k", "agents", "obstacles", "region", "nonfinite"):
            setattr(self.lows, name, getattr(self.lows, name)[lo_order])
        self.errors.sort(key=lambda e: e[0])
        self._parts = []
        self._lows = []
        self._built = True
        return self

    def __len__(self) -> int:
        return int(self.k.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, StepTable):
            return NotImplemented
        return self.differences(other) == []

    __hash__ = None  # type: ignore[assignment]

    @overload
    def __getitem__(self, r: int) -> StepRow: ...
    @overload
    def __getitem__(self, r: slice) -> list[StepRow]: ...

    def __getitem__(self, r: int | slice) -> StepRow | list[StepRow]:
        n = len(self)
        if isinstance(r, slice):
            return [StepRow(self, i) for i in range(n)[r]]
        if r < 0:
            r += n
        if not 0 <= r < n:
            raise IndexError(f"row {r} of {n}")
        return StepRow(self, r)

    def __iter__(self) -> Iterator[StepRow]:
        for r in range(len(self)):
            yield StepRow(self, r)

    def differences(
        self, other: StepTable, tol: float = 0.0, skip: Sequence[str] = ()
    ) -> list[str]:
        """The columns in which two tables differ (NaN equals NaN), but those of ``skip``:
        exactly, or for the floats of the commands, poses and constraint values by more than
        ``tol``."""
        out: list[str] = []
        if len(self) != len(other) or self.agents != other.agents:
            return ["shape"]
        names = [*STEP_COLUMNS, *AGENT_COLUMNS]
        for name, (first, second) in NEAR_COLUMNS.items():
            names += [f"{name}_s", f"{name}_{first}", f"{name}_{second}", f"{name}_c"]
        for name in (n for n in names if n not in skip):
            a, b = getattr(self, name), getattr(other, name)
            if a.shape != b.shape:
                out.append(name)
            elif tol > 0.0 and a.dtype.kind == "f" and name not in ("t", "rtf"):
                both = np.isnan(a) & np.isnan(b)
                with np.errstate(invalid="ignore"):
                    same = (a == b) | both | (np.abs(a - b) <= tol)
                if not bool(same.all()):
                    out.append(name)
            elif not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                out.append(name)
        if "errors" not in skip and self.errors != other.errors:
            out.append("errors")
        return out

    def near_rows(self, r: int) -> list[tuple[int, int, float]]:
        """Row r's near agent pairs (a, b, c), agent indices."""
        lo, hi = np.searchsorted(self.near_s, [r, r + 1])
        return list(
            zip(
                self.near_a[lo:hi].tolist(),
                self.near_b[lo:hi].tolist(),
                self.near_c[lo:hi].tolist(),
                strict=True,
            )
        )

    def near_obstacle_rows(self, r: int) -> list[tuple[int, int, float]]:
        """Row r's near (agent, obstacle) pairs (a, m, c)."""
        s = self.near_obstacles_s
        lo, hi = np.searchsorted(s, [r, r + 1])
        return list(
            zip(
                self.near_obstacles_a[lo:hi].tolist(),
                self.near_obstacles_m[lo:hi].tolist(),
                self.near_obstacles_c[lo:hi].tolist(),
                strict=True,
            )
        )

    # set by build(): declared for the type checker
    t: F64
    rtf: F64
    late: npt.NDArray[np.int64]
    x: F64
    y: F64
    theta: F64
    u: F64
    omega: F64
    V: F64
    phi: F64
    status: npt.NDArray[np.int32]
    stopped: npt.NDArray[np.bool_]
    away: npt.NDArray[np.bool_]
    heard: npt.NDArray[np.uint16]
    oldest: npt.NDArray[np.int32]
    min_c_agents: F64
    min_c_obstacles: F64
    c_region: F64
    near_s: npt.NDArray[np.int64]
    near_a: npt.NDArray[np.int64]
    near_b: npt.NDArray[np.int64]
    near_c: F64
    near_obstacles_s: npt.NDArray[np.int64]
    near_obstacles_a: npt.NDArray[np.int64]
    near_obstacles_m: npt.NDArray[np.int64]
    near_obstacles_c: F64
    lows: Lows


def _take(cols: dict[str, Any], pick: npt.NDArray[np.intp]) -> dict[str, Any]:
    """The rows ``pick`` (sorted) of a batch's columns, near pairs included."""
    out: dict[str, Any] = {"errors": []}
    for name in STEP_COLUMNS:
        out[name] = cols[name][pick]
    for name in AGENT_COLUMNS:
        out[name] = cols[name][pick]
    for name, (first, second) in NEAR_COLUMNS.items():
        counts = cols[f"{name}_n"]
        ends = np.cumsum(counts)
        starts = ends - counts
        keep = np.zeros(int(ends[-1]) if ends.shape[0] else 0, dtype=np.bool_)
        for r in pick.tolist():
            keep[starts[r] : ends[r]] = True
        out[f"{name}_n"] = counts[pick]
        for col in (first, second, "c"):
            out[f"{name}_{col}"] = cols[f"{name}_{col}"][keep]
    return out


class StepRow:
    """One row of a :class:`StepTable`, field by field as the steps were written: ``k``,
    ``t``, ``rtf``, ``late`` (None: none), each per-agent column as a list, ``cmd`` (a
    :class:`~fleet.core.control.Command` per agent), ``stopped_ids``, ``near`` and
    ``near_obstacles``."""

    __slots__ = ("r", "table")

    def __init__(self, table: StepTable, r: int) -> None:
        self.table = table
        self.r = r

    @property
    def k(self) -> int:
        return int(self.table.k[self.r])

    @property
    def t(self) -> float:
        return float(self.table.t[self.r])

    def __getattr__(self, name: str) -> Any:
        if name in AGENT_COLUMNS:
            return getattr(self.table, name)[self.r].tolist()
        if name in ("rtf", "late"):
            v = getattr(self.table, name)[self.r].item()
            return None if (v != v or v == -1) else v
        raise AttributeError(name)

    @property
    def cmd(self) -> list[Command]:
        tb, r = self.table, self.r
        return [
            Command(*c)
            for c in zip(
                tb.u[r].tolist(),
                tb.omega[r].tolist(),
                tb.V[r].tolist(),
                tb.phi[r].tolist(),
                tb.status[r].tolist(),
                strict=True,
            )
        ]

    @property
    def stopped(self) -> list[int]:
        """The ids of the agents stopped at this row (as a step's ``stopped``)."""
        return [self.table.ids[a] for a in np.flatnonzero(self.table.stopped[self.r]).tolist()]

    stopped_ids = stopped

    @property
    def away(self) -> list[int]:
        """The ids of the agents out of touch at this row (as a step's ``away``)."""
        return [self.table.ids[a] for a in np.flatnonzero(self.table.away[self.r]).tolist()]

    @property
    def errors(self) -> list[tuple[int, str]]:
        """The laws that raised at this row's step: (agent id, why)."""
        k = self.k
        return [(i, why) for kk, i, why in self.table.errors if kk == k]

    @property
    def near(self) -> list[tuple[int, int, float]]:
        return self.table.near_rows(self.r)

    @property
    def near_obstacles(self) -> list[tuple[int, int, float]]:
        return self.table.near_obstacle_rows(self.r)

    def to_step(self) -> Step:
        """The row as a :class:`~fleet.core.wire.Step` (what each agent heard, and the links,
        which the record does not keep, empty)."""
        tb, r = self.table, self.r
        k = self.k
        return Step(
            k=k,
            t=self.t,
            x=tb.x[r].tolist(),
            y=tb.y[r].tolist(),
            theta=tb.theta[r].tolist(),
            cmd=self.cmd,
            heard=[],
            links=[],
            stopped=self.stopped,
            away=self.away,
            errors=self.errors,
            rtf=self.rtf,
            late=self.late,
            min_c_agents=tb.min_c_agents[r].tolist(),
            min_c_obstacles=tb.min_c_obstacles[r].tolist(),
            c_region=tb.c_region[r].tolist(),
            near=self.near,
            near_obstacles=self.near_obstacles,
        )
