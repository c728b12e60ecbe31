"""A record that also keeps what it writes in memory (:class:`KeepingRecorder`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fleet.core.config import Scenario, scenario_to_jsonable
from fleet.core.wire import Config, Event, StepBatch, Summary
from fleet.record.columns import AGENT_COLUMNS, StepTable
from fleet.record.format import RECORD_VERSION
from fleet.record.reader import RecordData
from fleet.record.writer import Recorder, Sink, Tap

#: KeepingRecorder keeps the run in memory while it holds at most this many values
KEEP_VALUES = 4_000_000


class KeepingRecorder(Recorder):
    """A :class:`Recorder` that also keeps what it writes, while that stays small (about
    :data:`KEEP_VALUES` numbers), so that ``fleet sim`` can print the report of the record it
    has just written without reading the file back: the same messages, so the same report
    (decoding the record costs more than writing it). What it keeps is the batches' columns,
    as the reader makes them.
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
        flush_every: int = 500,
        sinks: Sequence[Sink] = (),
        tap: Tap | None = None,
    ) -> None:
        super().__init__(
            path,
            sc,
            mode=mode,
            toml_text=toml_text,
            run_id=run_id,
            clock=clock,
            flush_every=flush_every,
            sinks=sinks,
            tap=tap,
        )
        self._mode, self._toml, self._run_id, self._clock = mode, toml_text, run_id, clock
        self._per_step = len(AGENT_COLUMNS) * len(self.layout.ids) + 4
        self._kept_values = 0
        self.kept_batches: list[dict[str, Any]] | None = []
        self.kept_events: list[Event] = []
        self._summary: Summary | None = None

    def _batch_written(self, batch: StepBatch, cols: dict[str, Any]) -> None:
        kept = self.kept_batches
        if kept is None:
            return
        self._kept_values += batch.n * self._per_step + 4 * len(cols["near_c"])
        if self._kept_values > KEEP_VALUES:
            self.kept_batches = None  # too big to keep: the report reads the file
        else:
            kept.append(cols)

    def write_event(self, ev: Event) -> None:
        if not self._finished:
            self.kept_events.append(ev)
        super().write_event(ev)

    def finish(self, summary: Summary | None = None, *, reason: str = "completed") -> None:
        if not self._finished:
            self._summary = summary or Summary(steps=self.steps, reason=reason)
        super().finish(self._summary, reason=reason)

    def record_data(self) -> RecordData | None:
        """The finished record as :func:`~fleet.record.reader.read_record` would read it, or
        None when it was too big to keep (or is not finished)."""
        if self.kept_batches is None or not self._finished:
            return None
        table = StepTable(len(self.layout.ids), self.layout.ids)
        keep = np.array([a.proximity for a in self.sc.agents], dtype=np.bool_)
        for cols in self.kept_batches:
            table.add(cols, keep)
        config = Config(
            version=RECORD_VERSION,
            mode=self._mode,
            scenario=scenario_to_jsonable(self.sc),
            layout=self.layout,
            toml=self._toml,
            run_id=self._run_id,
            clock=self._clock,
        )
        return RecordData(
            config=config,
            scenario=self.sc,
            steps=table.build(),
            events=self.kept_events,
            summary=self._summary,
            complete=True,
            path=str(self.path),
        )
