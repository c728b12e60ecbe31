"""Reading a record back: :func:`read_record` into typed messages, :func:`iter_messages` for
every message as it is in the file.

The writer uses small chunks and flushes periodically, so a killed writer loses at most what
it wrote since its last flush. :func:`read_record` reads every file in one linear pass, which
needs no index, so a file never finished (SIGKILL, power loss) reads the same way as a
finished one, up to its last whole chunk; it reports which it was in ``RecordData.complete``.
A finished record is a plain MCAP file: the ``mcap`` library's ``make_reader`` reads it,
decoding ``/fleet/steps`` with msgpack (its columns with numpy) and the rest as JSON.

The steps come back as one :class:`~fleet.record.columns.StepTable` of numpy arrays; a view
of a large fleet reads every s-th step only (``every``, chosen with :func:`count_steps`), and
``fleet report`` reads none (``steps=False``) when the summary holds what it needs. A record
older than version 5 is refused, naming its version (:data:`~fleet.record.format.OLDEST_READ`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from fleet.core.config import Scenario, parse_scenario
from fleet.core.errors import ConfigError, RecordError
from fleet.core.wire import Config, Event, Layout, StepBatch, Summary
from fleet.record.columns import StepTable, unpack
from fleet.record.format import (
    OLDEST_READ,
    RAW_PREFIX,
    RECORD_VERSION,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_STEPS,
    TOPIC_SUMMARY,
)

_DECODERS: dict[str, Any] = {
    TOPIC_CONFIG: msgspec.json.Decoder(Config),
    TOPIC_STEPS: msgspec.msgpack.Decoder(StepBatch),
    TOPIC_EVENTS: msgspec.json.Decoder(Event),
    TOPIC_SUMMARY: msgspec.json.Decoder(Summary),
}


class _Head(msgspec.Struct):
    """A batch's step count, decoded alone (the columns skipped)."""

    n: int


@dataclass
class RecordData:
    """A record read back: every fleet channel decoded into its typed message, in log order.

    ``complete`` is False for a file that was never finished (a killed writer): what it holds
    is everything up to the last chunk that reached the disk. ``skipped`` counts what could
    not be used: undecodable or malformed messages, messages of an unknown channel, and chunks
    that failed their CRC.
    """

    config: Config
    scenario: Scenario
    steps: StepTable = field(default_factory=lambda: StepTable(0, []).build())
    events: list[Event] = field(default_factory=list)
    summary: Summary | None = None
    raw_counts: dict[str, int] = field(default_factory=dict)
    complete: bool = True  # False when the file was never finished (recovered linearly)
    skipped: int = 0
    path: str = ""

    @property
    def ids(self) -> list[int]:
        return list(self.config.layout.ids)

    @property
    def layout(self) -> Layout:
        return self.config.layout


_MAGIC = b"\x89MCAP0\r\n"


def _summary_channels(f: IO[bytes]) -> dict[int, Channel]:
    """The channels a finished file repeats in its summary section, or none for an unfinished
    one. A channel record lives in the chunk that was open when it was registered; knowing the
    channels up front keeps the later messages of a channel whose chunk is damaged."""
    try:
        summary = make_reader(f).get_summary()
    except Exception:  # no summary: an unfinished or damaged file, read the channels inline
        return {}
    return dict(summary.channels) if summary is not None else {}


class _Scan:
    """One linear pass over a file, finished or not, as its messages stream by: iterate it
    for ``(topic, message)``; once done, ``complete``, ``bad_chunks`` and ``orphans`` tell
    what it found.

    Chunks are opened one at a time, so a chunk that fails its CRC is skipped and the pass goes
    on; a torn or garbled record (the tail of a killed writer) ends the pass. The file is
    complete when the pass reaches the footer and the closing magic. Nothing is kept: a
    record is read in the memory of one chunk (and of what its reader keeps).
    """

    def __init__(self, p: Path) -> None:
        self.path = p
        self.complete = False
        self.bad_chunks = 0
        self.orphans = 0

    def __iter__(self) -> Iterator[tuple[str, Message]]:
        p = self.path
        try:
            f = open(p, "rb")  # noqa: SIM115 - closed below
        except OSError as err:
            raise RecordError(f"RUN: cannot read {str(p)!r}: {err.strerror}") from None
        with f:
            channels = _summary_channels(f)
            f.seek(0)
            reader = StreamReader(f, skip_magic=False, emit_chunks=True)
            try:
                for rec in reader.records:
                    if isinstance(rec, Chunk):
                        try:
                            inner = breakup_chunk(rec, validate_crc=True)
                        except Exception:  # a damaged chunk: skip it, keep going
                            self.bad_chunks += 1
                            continue
                    else:
                        inner = [rec]
                    for r in inner:
                        if isinstance(r, Channel):
                            channels[r.id] = r
                        elif isinstance(r, Message):
                            ch = channels.get(r.channel_id)
                            if ch is not None:
                                yield ch.topic, r
                            else:
                                self.orphans += 1  # its channel record was in a damaged chunk
                        elif isinstance(r, Footer):
                            self.complete = True
            except RecordError:
                raise
            except Exception:  # the torn tail of an unfinished file, whatever it raises
                self.complete = False


def _scan(p: Path) -> _Scan:
    return _Scan(p)


def _check_head(p: Path) -> None:
    if not p.exists():
        raise RecordError(f"RUN: no such record {str(p)!r}")
    if not p.is_file():
        raise RecordError(f"RUN: {str(p)!r} is not a file")
    try:
        with open(p, "rb") as f:
            head = f.read(len(_MAGIC))
    except OSError as err:
        raise RecordError(f"RUN: cannot read {str(p)!r}: {err.strerror}") from None
    if not head:
        raise RecordError(f"RUN: {str(p)!r} is empty, not an MCAP file")
    if head != _MAGIC:
        raise RecordError(f"RUN: {str(p)!r} is not an MCAP file")


def iter_messages(path: str | Path) -> Iterator[tuple[str, Message]]:
    """Every message of a record as ``(topic, message)``, finished or not, in file order."""
    p = Path(path)
    _check_head(p)
    yield from _scan(p)


def _scenario_of(cfg: Config, p: Path) -> Scenario:
    """The record's scenario, validated like a scenario file, and agreeing with the layout."""
    try:
        sc = parse_scenario(cfg.scenario)
    except ConfigError as err:
        raise RecordError(
            f"RUN: {str(p)!r} is not a usable fleet record: "
            f"its config scenario does not validate: {err}"
        ) from None
    if list(sc.ids) != list(cfg.layout.ids):
        raise RecordError(
            f"RUN: {str(p)!r} is not a usable fleet record: "
            "its config scenario and layout disagree on the agents"
        )
    return sc


def _check_version(cfg: Config, p: Path) -> None:
    """Refuse a record of a version this build does not read, saying what to do."""
    if cfg.version < OLDEST_READ:
        raise RecordError(
            f"RUN: {str(p)!r} is a version {cfg.version} record; this fleet reads record "
            f"version {OLDEST_READ} and later (its steps are columns of O(N) a step, where "
            f"version {cfg.version} held every pair of agents each step). Run its scenario "
            "again to record it anew: its config, and the TOML text it was run from, are in "
            "the record's /fleet/config message"
        )
    if cfg.version > RECORD_VERSION:
        raise RecordError(
            f"RUN: {str(p)!r} is a version {cfg.version} record, newer than this fleet "
            f"(version {RECORD_VERSION}): upgrade fleet to read it"
        )


def count_steps(path: str | Path) -> int:
    """How many steps a record holds, finished or not, from its batches' headers."""
    p = Path(path)
    _check_head(p)
    head = msgspec.msgpack.Decoder(_Head)
    total = 0
    for topic, message in _scan(p):
        if topic == TOPIC_STEPS:
            try:
                total += head.decode(message.data).n
            except (msgspec.DecodeError, ValueError):
                continue
    return total


def stride(steps: int, frames: int) -> int:
    """Every s-th step for at most ``frames`` frames of ``steps`` (the last one added):
    s = ceil((steps - 1) / (frames - 1))."""
    if steps <= frames or frames < 2:
        return 1
    return -(-(steps - 1) // (frames - 1))


def read_record(path: str | Path, *, steps: bool = True, every: int = 1) -> RecordData:
    """Read a fleet record, finished or not, into typed messages.

    ``steps=False`` skips the steps (the table is empty); ``every``: keep the steps with
    k % every == 0 and the last one only (:func:`stride`), every step's fleet minima all
    the same (``steps.lows``).

    Raises :class:`RecordError` for a missing, unreadable or foreign file, one whose config
    message is missing or malformed, or one of a version this build does not read.
    """
    p = Path(path)
    _check_head(p)
    scan = _scan(p)
    data: RecordData | None = None
    skipped = 0
    seen = 0
    raw: dict[str, int] = {}
    table: StepTable | None = None
    keep = np.ones(0, dtype=np.bool_)
    for topic, message in scan:
        seen += 1
        if topic.startswith(RAW_PREFIX):
            raw[topic] = raw.get(topic, 0) + 1
            continue
        dec = _DECODERS.get(topic)
        if dec is None or (topic == TOPIC_STEPS and not steps):
            continue  # a channel some later version added: not ours to judge
        try:
            obj = dec.decode(message.data)
        except (msgspec.DecodeError, ValueError) as err:
            if topic == TOPIC_CONFIG and data is None:
                raise RecordError(
                    f"RUN: {str(p)!r} is not a usable fleet record: its config message: {err}"
                ) from None
            skipped += 1
            continue
        if isinstance(obj, Config):
            if data is None:
                _check_version(obj, p)
                sc = _scenario_of(obj, p)
                data = RecordData(config=obj, scenario=sc, path=str(p))
                table = StepTable(len(obj.layout.ids), obj.layout.ids, max(1, every))
                keep = np.array([a.proximity for a in sc.agents], dtype=np.bool_)
        elif data is None or table is None:
            skipped += 1  # nothing is meaningful before the config
        elif isinstance(obj, StepBatch):
            cols = unpack(obj) if obj.agents == table.agents else None
            if cols is None:
                skipped += 1
            else:
                table.add(cols, keep)
        elif isinstance(obj, Event):
            data.events.append(obj)
        elif isinstance(obj, Summary):
            data.summary = obj
    skipped += scan.bad_chunks + scan.orphans
    if data is None or table is None:
        if not scan.complete and not seen:
            raise RecordError(
                f"RUN: {str(p)!r} holds no readable {TOPIC_CONFIG} message "
                "(an unfinished record cut before its first flush, or not a fleet record)"
            )
        raise RecordError(
            f"RUN: {str(p)!r} is an MCAP file but not a fleet record (no {TOPIC_CONFIG})"
        )
    data.complete = scan.complete
    data.raw_counts = raw
    data.skipped = skipped
    data.steps = table.build()
    return data
