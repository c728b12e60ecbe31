"""The run record: an MCAP file written by :class:`Recorder` and read by :func:`read_record`.

Channels (``log_time`` is sim time in ns; every schema is a JSON schema, generated from the
message's one declaration in :mod:`fleet.core.wire`):

  /fleet/config   json     fleet.Config   once: the scenario, its TOML text, the array layout
  /fleet/step     msgpack  fleet.Step     every step: poses, commands ([u, omega, V, phi,
                                          status] per agent), heard, links up, c_ij, c_im, c_i0
  /fleet/events   json     fleet.Event    violations, link drops, goals reached, ...
  /fleet/summary  json     fleet.Summary  once, at the end
  /raw/<key>      msgpack  (none)         networked runs: every wire message, as received

and, for viewers, Foxglove's standard messages built by :mod:`fleet.core.scene` at the rates
of ``[record]``: ``/fleet/scene`` (foxglove.SceneUpdate), ``/tf`` (foxglove.FrameTransform),
``/fleet/log`` (foxglove.Log, every event) and ``/fleet/plot`` (fleet.Plot, flat JSON).

The per-step channel is msgpack because JSON's float formatting costs ~30 us a step, more than
the whole simulation step; the rare channels are JSON so that Foxglove shows them as they are.

The writer uses small chunks and flushes periodically, so a killed writer loses at most what
it wrote since its last flush (``flush_every`` steps, 500 by default). :func:`read_record`
reads every file in one linear pass, which needs no index, so a file never finished (SIGKILL,
power loss) reads the same way as a finished one, up to its last whole chunk; it reports
which it was in ``RecordData.complete``. A finished record is a plain MCAP file: the ``mcap``
library's ``make_reader`` reads it, decoding ``/fleet/step`` with msgpack and the rest as JSON.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

import msgspec
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from fleet.core.config import Scenario, parse_scenario, scenario_to_jsonable
from fleet.core.errors import ConfigError, RecordError
from fleet.core.wire import Config, Event, Layout, Step, Summary, encode, json_schema, to_json

if TYPE_CHECKING:
    from fleet.core.scene import LiveServer, SceneBuilder

#: 4: the Foxglove channels (fleet.core.scene) and the scenario's [record]
RECORD_VERSION = 4
PROFILE = "fleet"
TOPIC_CONFIG = "/fleet/config"
TOPIC_STEP = "/fleet/step"
TOPIC_EVENTS = "/fleet/events"
TOPIC_SUMMARY = "/fleet/summary"
RAW_PREFIX = "/raw/"

#: each record channel: its message type, schema name and encoding
CHANNELS: dict[str, tuple[type[msgspec.Struct], str, str]] = {
    TOPIC_CONFIG: (Config, "fleet.Config", "json"),
    TOPIC_STEP: (Step, "fleet.Step", "msgpack"),
    TOPIC_EVENTS: (Event, "fleet.Event", "json"),
    TOPIC_SUMMARY: (Summary, "fleet.Summary", "json"),
}
_DECODERS: dict[str, Any] = {
    TOPIC_CONFIG: msgspec.json.Decoder(Config),
    TOPIC_STEP: msgspec.msgpack.Decoder(Step),
    TOPIC_EVENTS: msgspec.json.Decoder(Event),
    TOPIC_SUMMARY: msgspec.json.Decoder(Summary),
}


def layout_for(sc: Scenario) -> Layout:
    """The array layout of a scenario's record: the order of agents, pairs and links."""
    ids = list(sc.ids)
    return Layout(
        ids=ids,
        agent_pairs=[(ids[a], ids[b]) for a in range(len(ids)) for b in range(a + 1, len(ids))],
        obstacle_pairs=[(i, m) for i in ids for m in range(len(sc.obstacles))],
        links=list(sc.hearing_pairs()),
    )


def make_parent(path: Path) -> None:
    """Create the folder a record goes in; a failure is bad input naming ``--out``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise RecordError(f"--out: cannot create {str(path.parent)!r}: {err.strerror}") from None


_MAX_NS = 2**63 - 1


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


def _ns(t: float) -> int:
    """Sim time in ns, clamped to what an MCAP timestamp (uint64, read as int64) can hold."""
    if not t > 0.0:  # negative, zero or NaN
        return 0
    return _MAX_NS if t >= 9.2e9 else round(t * 1e9)


#: the log time of sim time ``t`` in every record channel
sim_ns = _ns


class Recorder:
    """Writes a fleet record. Use as a context manager; :meth:`finish` is idempotent.

    ``flush_every`` steps the writer closes its chunk and flushes the file, which bounds what a
    SIGKILL can lose. ``scene`` (default on) adds the Foxglove channels of
    :mod:`fleet.core.scene`; ``live`` serves them as they are written, paced by its speed.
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
        scene: bool = True,
        live: LiveServer | None = None,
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
        self._scene: SceneBuilder | None = None
        self._live = live
        if scene or live is not None:
            from fleet.core.scene import SceneBuilder

            self._scene = SceneBuilder(sc, self.layout)
            for spec in self._scene.channels:
                sid = self._writer.register_schema(
                    spec.schema_name, spec.schema_encoding, spec.schema
                )
                self._channels[spec.topic] = self._writer.register_channel(
                    spec.topic, spec.message_encoding, sid
                )
        self._flush_every = flush_every
        self._since_flush = 0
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
        """One step: the poses at ``t`` and the commands applied from ``t`` on."""
        if self._finished:
            return
        if self._live is not None:
            self._live.at(step.t)
        t_ns = _ns(step.t)
        self._last_t_ns = t_ns
        self._writer.add_message(self._channels[TOPIC_STEP], t_ns, encode(step), t_ns)
        for ev in events:
            self.write_event(ev)
        if self._scene is not None:
            self._write_viewer(self._scene.step(step, t_ns))
        self.steps += 1
        self.last_k = step.k
        self._since_flush += 1
        if self._since_flush >= self._flush_every:
            self.flush()

    def write_event(self, ev: Event) -> None:
        if not self._finished:
            t_ns = _ns(ev.t)
            self._writer.add_message(self._channels[TOPIC_EVENTS], t_ns, to_json(ev), t_ns)
            if self._scene is not None:
                self._write_viewer([self._scene.event(ev, t_ns)])

    def _write_viewer(self, msgs: Sequence[tuple[str, int, bytes]]) -> None:
        """Foxglove messages: into the record, and to the live server if there is one."""
        add = self._writer.add_message
        channels = self._channels
        live = self._live
        for topic, t_ns, data in msgs:
            add(channels[topic], t_ns, data, t_ns)
            if live is not None:
                live.publish(topic, t_ns, data)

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
        if not self._finished:
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._since_flush = 0

    def finish(self, summary: Summary | None = None, *, reason: str = "completed") -> None:
        """Write the summary and the MCAP index, and close the file. Safe to call twice."""
        if self._finished:
            return
        body = summary or Summary(steps=self.steps, reason=reason)
        body.steps = self.steps
        if self._scene is not None:
            self._write_viewer(self._scene.last())  # the last step, drawn
        t_ns = self._last_t_ns
        self._writer.add_message(self._channels[TOPIC_SUMMARY], t_ns, to_json(body), t_ns)
        self._finished = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._file.close()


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
