"""Reading a record back: :func:`read_record` into typed messages, :func:`iter_messages` for
every message as it is in the file.

The writer uses small chunks and flushes periodically, so a killed writer loses at most what
it wrote since its last flush. :func:`read_record` reads every file in one linear pass, which
needs no index, so a file never finished (SIGKILL, power loss) reads the same way as a
finished one, up to its last whole chunk; it reports which it was in ``RecordData.complete``.
A finished record is a plain MCAP file: the ``mcap`` library's ``make_reader`` reads it,
decoding ``/fleet/step`` with msgpack and the rest as JSON.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from fleet.core.config import Scenario, parse_scenario
from fleet.core.errors import ConfigError, RecordError
from fleet.core.wire import Config, Event, Layout, Step, Summary
from fleet.record.format import (
    RAW_PREFIX,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_STEP,
    TOPIC_SUMMARY,
)

_DECODERS: dict[str, Any] = {
    TOPIC_CONFIG: msgspec.json.Decoder(Config),
    TOPIC_STEP: msgspec.msgpack.Decoder(Step),
    TOPIC_EVENTS: msgspec.json.Decoder(Event),
    TOPIC_SUMMARY: msgspec.json.Decoder(Summary),
}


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
    steps: list[Step] = field(default_factory=list)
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


@dataclass
class _Scan:
    """What one linear pass over a file found."""

    messages: list[tuple[str, Message]] = field(default_factory=list)
    complete: bool = False
    bad_chunks: int = 0
    orphans: int = 0


def _summary_channels(f: IO[bytes]) -> dict[int, Channel]:
    """The channels a finished file repeats in its summary section, or none for an unfinished
    one. A channel record lives in the chunk that was open when it was registered; knowing the
    channels up front keeps the later messages of a channel whose chunk is damaged."""
    try:
        summary = make_reader(f).get_summary()
    except Exception:  # no summary: an unfinished or damaged file, read the channels inline
        return {}
    return dict(summary.channels) if summary is not None else {}


def _scan(p: Path) -> _Scan:
    """One linear pass over the whole file, finished or not.

    Chunks are opened one at a time, so a chunk that fails its CRC is skipped and the pass goes
    on; a torn or garbled record (the tail of a killed writer) ends the pass. The file is
    complete when the pass reaches the footer and the closing magic.
    """
    out = _Scan()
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
                        out.bad_chunks += 1
                        continue
                else:
                    inner = [rec]
                for r in inner:
                    if isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        ch = channels.get(r.channel_id)
                        if ch is not None:
                            out.messages.append((ch.topic, r))
                        else:
                            out.orphans += 1  # its channel record was in a damaged chunk
                    elif isinstance(r, Footer):
                        out.complete = True
        except Exception:  # the torn tail of an unfinished file, whatever it raises
            out.complete = False
    return out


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
    yield from _scan(p).messages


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


def _step_fits(s: Step, shape: tuple[int, int, int]) -> bool:
    """Do a step's arrays have the lengths the layout gives?"""
    n, pairs, obstacles = shape
    return (
        len(s.x) == n
        and len(s.y) == n
        and len(s.theta) == n
        and len(s.cmd) == n
        and len(s.heard) == n
        and len(s.c_agents) == pairs
        and len(s.c_obstacles) == obstacles
        and len(s.c_region) == n
    )


def read_record(path: str | Path) -> RecordData:
    """Read a fleet record, finished or not, into typed messages.

    Raises :class:`RecordError` for a missing, unreadable or foreign file, or one whose config
    message is missing or malformed.
    """
    p = Path(path)
    _check_head(p)
    scan = _scan(p)
    data: RecordData | None = None
    skipped = scan.bad_chunks + scan.orphans
    raw: dict[str, int] = {}
    shape = (0, 0, 0)
    for topic, message in scan.messages:
        if topic.startswith(RAW_PREFIX):
            raw[topic] = raw.get(topic, 0) + 1
            continue
        dec = _DECODERS.get(topic)
        if dec is None:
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
                data = RecordData(
                    config=obj, scenario=_scenario_of(obj, p), complete=scan.complete, path=str(p)
                )
                lay = obj.layout
                shape = (len(lay.ids), len(lay.agent_pairs), len(lay.obstacle_pairs))
        elif data is None:
            skipped += 1  # nothing is meaningful before the config
        elif isinstance(obj, Step):
            if _step_fits(obj, shape):
                data.steps.append(obj)
            else:
                skipped += 1
        elif isinstance(obj, Event):
            data.events.append(obj)
        elif isinstance(obj, Summary):
            data.summary = obj
    if data is None:
        if not scan.complete and not scan.messages:
            raise RecordError(
                f"RUN: {str(p)!r} holds no readable {TOPIC_CONFIG} message "
                "(an unfinished record cut before its first flush, or not a fleet record)"
            )
        raise RecordError(
            f"RUN: {str(p)!r} is an MCAP file but not a fleet record (no {TOPIC_CONFIG})"
        )
    data.raw_counts = raw
    data.skipped = skipped
    data.steps.sort(key=lambda s: s.k)
    return data
