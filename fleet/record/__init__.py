"""The run record: an MCAP file (:mod:`fleet.record.format`) written by
:mod:`fleet.record.writer` and read by :mod:`fleet.record.reader`, with the Foxglove channels
of :mod:`fleet.record.foxglove` for viewers, served live by :mod:`fleet.record.live`.

:func:`open_recorder` makes the record a run writes (a :class:`Recorder`; :func:`read_record`
reads one back): the record's own channels, and the
Foxglove channels its scenario's ``[record]`` asks for (:func:`viewer_sinks`);
:class:`~fleet.record.keeping.KeepingRecorder` also keeps what it writes.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from fleet.core.wire import layout_for
from fleet.record.reader import RecordData, read_record
from fleet.record.writer import Recorder, Sink

if TYPE_CHECKING:
    from fleet.core.config import Scenario
    from fleet.record.live import LiveServer

__all__ = ["RecordData", "Recorder", "open_recorder", "read_record", "viewer_sinks"]


def viewer_sinks(sc: Scenario, *, scene: bool = True, live: bool = False) -> list[Sink]:
    """The sinks of a run's record: the Foxglove channels unless ``scene`` is off (always when
    the record is served live)."""
    if not (scene or live):
        return []
    from fleet.record.foxglove import SceneBuilder

    return [SceneBuilder(sc, layout_for(sc))]


def open_recorder(
    path: str | Path,
    sc: Scenario,
    *,
    mode: str = "sim",
    toml_text: str = "",
    run_id: str = "",
    clock: str = "",
    flush_every: int = 500,
    scene: bool = True,
    live: LiveServer | None = None,
) -> Recorder:
    """The record of a run of ``sc`` at ``path``, with :func:`viewer_sinks`; served ``live``,
    which the record then paces and feeds."""
    return Recorder(
        path,
        sc,
        mode=mode,
        toml_text=toml_text,
        run_id=run_id,
        clock=clock,
        flush_every=flush_every,
        sinks=viewer_sinks(sc, scene=scene, live=live is not None),
        tap=live,
    )
