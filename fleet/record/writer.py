"""Writing a record: :class:`Recorder`, an MCAP file of the channels of
:mod:`fleet.record.format`, plus the channels of its sinks.

A *sink* (:class:`Sink`) adds channels of its own, built from the steps and events as they are
written: the Foxglove channels (:class:`fleet.record.foxglove.SceneBuilder`) are one. A *tap*
(:class:`Tap`) is told every step's sim time and gets every message of the sinks as it is
written: the live server (:class:`fleet.record.live.LiveServer`) is one. The recorder builds
neither; :func:`fleet.record.open_recorder` makes the record a run writes, with the sinks its
scenario asks for.

Steps are written in columnar batches (:mod:`fleet.record.columns`), a batch at the latest
when the file is flushed; the writer uses small chunks and flushes periodically, so a killed
writer loses at most what it wrote since its last flush (``flush_every`` steps, 500 by
default); see :mod:`fleet.record.reader` for how such a file is read.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Protocol

import numpy as np
from mcap.writer import CompressionType, Writer

from fleet.core.config import Scenario, scenario_to_jsonable
from fleet.core.errors import RecordError
from fleet.core.wire import (
    Config,
    Event,
    Step,
    StepBatch,
    Summary,
    encode,
    json_schema,
    layout_for,
    sim_ns,
    to_json,
)
from fleet.record.columns import NEAR_COLUMNS, BatchBuilder, batch_steps
from fleet.record.format import (
    CHANNELS,
    PROFILE,
    RAW_PREFIX,
    RECORD_VERSION,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_STEPS,
    TOPIC_SUMMARY,
)

#: a message of a sink: its topic, its log time (ns) and its bytes
Msg = tuple[str, int, bytes]


def _split(cols: dict[str, Any], at: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """A block of rows' columns cut into rows ``[:at]`` and ``[at:]``."""
    head: dict[str, Any] = {}
    tail: dict[str, Any] = {}
    for name, arr in cols.items():
        if name in NEAR_COLUMNS or name.endswith(("_a", "_b", "_m", "_c")) or name == "errors":
            continue
        head[name], tail[name] = arr[:at], arr[at:]
    for name, (first, second) in NEAR_COLUMNS.items():
        counts = np.asarray(cols[f"{name}_n"])
        cut = int(counts[:at].sum())
        for col in (first, second, "c"):
            arr = np.asarray(cols[f"{name}_{col}"])
            head[f"{name}_{col}"], tail[f"{name}_{col}"] = arr[:cut], arr[cut:]
    k_cut = int(np.asarray(cols["k"])[at]) if at < len(cols["k"]) else None
    errors = list(cols.get("errors", ()))
    head["errors"] = [e for e in errors if k_cut is None or e[0] < k_cut]
    tail["errors"] = [e for e in errors if k_cut is not None and e[0] >= k_cut]
    return head, tail


class SinkChannel(Protocol):
    """A channel a sink writes: its topic, schema and message encoding."""

    @property
    def topic(self) -> str: ...
    @property
    def schema_name(self) -> str: ...
    @property
    def schema_encoding(self) -> str: ...
    @property
    def schema(self) -> bytes: ...
    @property
    def message_encoding(self) -> str: ...


class Sink(Protocol):
    """Channels built from what the record holds, written beside it."""

    @property
    def channels(self) -> Sequence[SinkChannel]: ...

    def step(self, step: Step, t_ns: int) -> Sequence[Msg]:
        """The messages due at this step (often none)."""
        ...

    def wants(self, k: int) -> bool:
        """Does step k make a message (is :meth:`step` worth a whole step for it)?"""
        ...

    def event(self, ev: Event, t_ns: int) -> Sequence[Msg]:
        """The messages of an event."""
        ...

    def last(self) -> Sequence[Msg]:
        """What is still due at the end of the run."""
        ...


class Tap(Protocol):
    """What watches a record as it is written."""

    def at(self, t: float) -> None:
        """A step of sim time ``t`` is about to be written (a tap may pace the run here)."""
        ...

    def publish(self, topic: str, t_ns: int, data: bytes) -> None:
        """A sink's message, as it is written."""
        ...


def make_parent(path: Path) -> None:
    """Create the folder a record goes in; a failure is bad input naming ``--out``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordError(f"--out: cannot create {str(path.parent)!r}: {err.strerror}") from None


def default_record_path(name: str) -> Path:
    """Where ``fleet sim`` and ``fleet up`` write a record when no ``--out`` is given."""
    return Path("runs") / f"{name}.mcap"


def check_writable(path: Path) -> None:
    """``--out`` must be a file this process can write, checked before any work is done."""
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as err:
        raise RecordError(f"--out: cannot write {str(path)!r}: {err.strerror}") from None
    if not existed:
        path.unlink()


class Recorder:
    """Writes a fleet record. Use as a context manager; :meth:`finish` is idempotent.

    ``flush_every`` steps the writer closes its chunk and flushes the file, which bounds what a
    SIGKILL can lose. ``sinks`` add their channels (see the module's docstring); ``tap`` is
    told of every step and gets the sinks' messages as they are written.
    """

    def __init__(
        self,
        path: str | Path,
        sc: Scenario,
        *,
        mode: str = "sim",
        toml_text: str = "",
        run_id: str = "",
        clock: str = "",
        chunk_size: int = 64 * 1024,
        flush_every: int = 500,
        sinks: Sequence[Sink] = (),
        tap: Tap | None = None,
    ) -> None:
        self.path = Path(path)
        self.sc = sc
        self.layout = layout_for(sc)
        try:
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        except OSError as err:
            raise RecordError(f"--out: cannot write {str(self.path)!r}: {err.strerror}") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"fleet record v{RECORD_VERSION}")
        self._channels: dict[str, int] = {}
        for topic, (kind, name, enc) in CHANNELS.items():
            sid = self._writer.register_schema(name, "jsonschema", json_schema(kind, name))
            self._channels[topic] = self._writer.register_channel(topic, enc, sid)
        self._sinks = tuple(sinks)
        self._tap = tap
        for sink in self._sinks:
            for spec in sink.channels:
                sid = self._writer.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema
                )
                self._channels[spec.topic] = self._writer.register_channel(
                    spec.topic, spec.message_encoding, sid
                )
        self._flush_every = max(1, flush_every)
        self._since_flush = 0
        self._batch_steps = batch_steps(len(self.layout.ids), self._flush_every)
        self._batch = BatchBuilder(self.layout.ids, [a.proximity for a in sc.agents])
        self._finished = False
        self.steps = 0
        self.last_k = -1
        self._last_t_ns = 0
        config = Config(
            version=RECORD_VERSION,
            mode=mode,
            scenario=scenario_to_jsonable(sc),
            layout=self.layout,
            toml=toml_text,
            run_id=run_id,
            clock=clock,
        )
        self._writer.add_message(self._channels[TOPIC_CONFIG], 0, to_json(config), 0)
        self._writer.flush()  # type: ignore[no-untyped-call]

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        reason = "completed" if exc_type is None else f"aborted: {exc_type.__name__}"
        self.finish(reason=reason)

    def write_step(self, step: Step, events: Sequence[Event] = ()) -> None:
        """One step: the poses at ``t`` and the commands applied from ``t`` on, into the
        current batch; its events at once."""
        if self._finished:
            return
        if self._tap is not None:
            self._tap.at(step.t)
        t_ns = sim_ns(step.t)
        self._last_t_ns = t_ns
        self._batch.add(step)
        for ev in events:
            self.write_event(ev)
        for sink in self._sinks:
            self._write_sunk(sink.step(step, t_ns))
        self.steps += 1
        self.last_k = step.k
        self._since_flush += 1
        if self._batch.rows >= self._batch_steps or self._since_flush >= self._flush_every:
            self._write_batch()
        if self._since_flush >= self._flush_every:
            self.flush()

    def write_rows(
        self,
        cols: dict[str, Any],
        step_at: Callable[[int], Step],
        events: Sequence[Event] = (),
    ) -> None:
        """Consecutive steps as arrays (:meth:`BatchBuilder.add_rows` says which), for an
        engine that computes many steps at once. ``step_at(r)`` is row r as a
        :class:`~fleet.core.wire.Step` (with what each agent heard and the links): it is asked
        for only the rows a sink draws (:meth:`Sink.wants`) and the last; ``events`` are
        written before the rows' sinks' messages (the events of the rows' steps)."""
        if self._finished:
            return
        ks = np.asarray(cols["k"]).tolist()
        ts = np.asarray(cols["t"]).tolist()
        n = len(ks)
        if n == 0:
            return
        room = self._flush_every - self._since_flush
        if n > room:  # a flush falls inside the block: write it in two
            head, tail = _split(cols, room)
            self.write_rows(head, step_at, events)
            self.write_rows(tail, lambda r: step_at(r + room))
            return
        self._batch.add_rows(cols)
        for ev in events:
            self.write_event(ev)
        tap = self._tap
        for r, (k, t) in enumerate(zip(ks, ts, strict=True)):
            if tap is not None:
                tap.at(t)
            t_ns = sim_ns(t)
            wanted = r == n - 1 or any(sink.wants(k) for sink in self._sinks)
            if wanted and self._sinks:
                step = step_at(r)
                for sink in self._sinks:
                    self._write_sunk(sink.step(step, t_ns))
        self._last_t_ns = sim_ns(ts[-1])
        self.steps += n
        self.last_k = ks[-1]
        self._since_flush += n
        if self._batch.rows >= self._batch_steps or self._since_flush >= self._flush_every:
            self._write_batch()
        if self._since_flush >= self._flush_every:
            self.flush()

    def _write_batch(self) -> None:
        """The steps batched so far, as one message. Its log time is its last step's: it is
        written after that step's events and scene, so the file's log times never go back."""
        if self._batch.rows == 0:
            return
        t_ns = self._last_t_ns
        batch, cols = self._batch.pack()
        self._writer.add_message(self._channels[TOPIC_STEPS], t_ns, encode(batch), t_ns)
        self._batch_written(batch, cols)

    def _batch_written(self, batch: StepBatch, cols: dict[str, object]) -> None:
        """A batch is in the file (a subclass may keep it)."""

    def write_event(self, ev: Event) -> None:
        if not self._finished:
            t_ns = sim_ns(ev.t)
            self._writer.add_message(self._channels[TOPIC_EVENTS], t_ns, to_json(ev), t_ns)
            for sink in self._sinks:
                self._write_sunk(sink.event(ev, t_ns))

    def _write_sunk(self, msgs: Sequence[Msg]) -> None:
        """A sink's messages: into the record, and to the tap if there is one."""
        add = self._writer.add_message
        channels = self._channels
        tap = self._tap
        for topic, t_ns, data in msgs:
            add(channels[topic], t_ns, data, t_ns)
            if tap is not None:
                tap.publish(topic, t_ns, data)

    def write_raw(self, key: str, data: bytes, wall_ns: int | None = None) -> None:
        """A wire message exactly as received, on the channel named by its key expression."""
        if self._finished:
            return
        topic = RAW_PREFIX + key
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(topic, "msgpack", 0)
            self._channels[topic] = cid
        self._writer.add_message(
            cid, self._last_t_ns, data, time.time_ns() if wall_ns is None else wall_ns
        )

    def flush(self) -> None:
        """Write the batch so far and flush the file: what a kill can lose ends here."""
        if not self._finished:
            self._write_batch()
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._since_flush = 0

    def _complete(self, body: Summary) -> None:
        """The summary's numbers of every step written (those its writer did not set)."""
        b = self._batch
        if body.min_c_agents is None:
            body.min_c_agents = b.lows[0] if b.lows[0] < float("inf") else None
        if body.min_c_obstacles is None:
            body.min_c_obstacles = b.lows[1] if b.lows[1] < float("inf") else None
        if body.min_c_region is None:
            body.min_c_region = b.lows[2] if b.lows[2] < float("inf") else None
        if body.nonfinite_c is None and b.nonfinite:
            body.nonfinite_c = b.nonfinite
        if b.last is not None and body.t_end is None:
            body.t_end, fx, fy = b.last
            body.final_x = [v if v == v and abs(v) != float("inf") else None for v in fx]
            body.final_y = [v if v == v and abs(v) != float("inf") else None for v in fy]

    def finish(self, summary: Summary | None = None, *, reason: str = "completed") -> None:
        """Write the summary and the MCAP index, and close the file. Safe to call twice."""
        if self._finished:
            return
        self._write_batch()
        body = summary or Summary(steps=self.steps, reason=reason)
        body.steps = self.steps
        self._complete(body)
        for sink in self._sinks:
            self._write_sunk(sink.last())  # e.g. the last step, drawn
        t_ns = self._last_t_ns
        self._writer.add_message(self._channels[TOPIC_SUMMARY], t_ns, to_json(body), t_ns)
        self._finished = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._file.close()
