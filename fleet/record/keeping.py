"""A record that also keeps what it writes in memory (:class:`KeepingRecorder`)."""

from __future__ import annotations

import gc
from collections.abc import Sequence
from pathlib import Path

from fleet.core.config import Scenario, scenario_to_jsonable
from fleet.core.wire import Config, Event, Step, Summary
from fleet.record.format import RECORD_VERSION
from fleet.record.reader import RecordData
from fleet.record.writer import Recorder, Sink, Tap

#: KeepingRecorder keeps the run in memory while it holds at most this many values
KEEP_VALUES = 4_000_000
#: and moves what it keeps out of the cyclic GC's generations every this many steps
FREEZE_EVERY = 1024


class KeepingRecorder(Recorder):
    """A :class:`Recorder` that also keeps what it writes, while that stays small (about
    :data:`KEEP_VALUES` numbers), so that ``fleet sim`` can print the report of the record it
    has just written without reading the file back: the same messages, so the same report
    (decoding the record costs more than writing it: ~18 us a step of the paper's 4 agents).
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
        lay = self.layout
        self._per_step = 8 * len(lay.ids) + 3 * len(lay.links) + len(lay.agent_pairs)
        self._per_step += len(lay.obstacle_pairs)
        self.kept_steps: list[Step] | None = []
        self.kept_events: list[Event] = []
        self._summary: Summary | None = None
        self._frozen = False

    def write_step(self, step: Step, events: Sequence[Event] = ()) -> None:
        kept = self.kept_steps
        if kept is not None and not self._finished:
            if (len(kept) + 1) * self._per_step > KEEP_VALUES:
                self.kept_steps = None  # too big to keep: the report reads the file
            else:
                kept.append(step)
                if len(kept) % FREEZE_EVERY == 0:
                    # the kept lists are long-lived: out of the cyclic GC's way, which would
                    # otherwise scan them again and again (+50% on the paper's 4 agents)
                    gc.freeze()
                    self._frozen = True
        super().write_step(step, events)

    def write_event(self, ev: Event) -> None:
        if not self._finished:
            self.kept_events.append(ev)
        super().write_event(ev)

    def finish(self, summary: Summary | None = None, *, reason: str = "completed") -> None:
        if not self._finished:
            self._summary = summary or Summary(steps=self.steps, reason=reason)
        if self._frozen:
            gc.unfreeze()
            self._frozen = False
        super().finish(self._summary, reason=reason)

    def record_data(self) -> RecordData | None:
        """The finished record as :func:`~fleet.record.reader.read_record` would read it, or
        None when it was too big to keep (or is not finished)."""
        if self.kept_steps is None or not self._finished:
            return None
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
            steps=self.kept_steps,
            events=self.kept_events,
            summary=self._summary,
            complete=True,
            path=str(self.path),
        )
