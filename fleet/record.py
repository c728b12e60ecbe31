"""The run record: an MCAP file written by :class:`Recorder` and read by :func:`read_record`.

Channels (``log_time`` is sim time in ns; every schema is a JSON schema):

  /fleet/config   json     fleet.Config   once: the scenario, its TOML text, the array layout
  /fleet/step     msgpack  fleet.Step     every step: pose, command, V, phi, status, heard,
                                          c_ij, c_im, c_i0 and the links that are up
  /fleet/events   json     fleet.Event    violations, link drops, goals reached, ...
  /fleet/summary  json     fleet.Summary  once, at the end
  /raw/<key>      msgpack  (none)         networked runs: every wire message, as received

The per-step channel is msgpack because JSON's float formatting costs ~30 us a step, more than
the whole simulation step; the rare channels are JSON so that Foxglove shows them as they are.

The writer uses small chunks and flushes periodically, so a killed writer loses at most the
last chunk; :func:`read_record` falls back to a linear pass for a file never finished.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import msgpack
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from agent.lbf import Command, status_names
from fleet.config import Scenario, scenario_to_jsonable
from fleet.errors import RecordError
from fleet.monitor import Event, Layout, StepCheck

RECORD_VERSION = 1
PROFILE = "fleet"
TOPIC_CONFIG = "/fleet/config"
TOPIC_STEP = "/fleet/step"
TOPIC_EVENTS = "/fleet/events"
TOPIC_SUMMARY = "/fleet/summary"
RAW_PREFIX = "/raw/"

_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}
_INTS = {"type": "array", "items": {"type": "integer"}}


def _schema(title: str, props: dict[str, Any], required: list[str] | None = None) -> bytes:
    return json.dumps(
        {
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": title,
            "type": "object",
            "properties": props,
            "required": required if required is not None else list(props),
        }
    ).encode()


SCHEMAS: dict[str, tuple[str, bytes]] = {
    TOPIC_CONFIG: (
        "fleet.Config",
        _schema(
            "fleet.Config",
            {
                "version": {"type": "integer"},
                "mode": {"type": "string", "enum": ["sim", "up"]},
                "scenario": {"type": "object"},
                "toml": {"type": "string"},
                "layout": {"type": "object"},
                "run_id": {"type": "string"},
                "clock": {"type": "string"},
            },
            ["version", "mode", "scenario", "layout"],
        ),
    ),
    TOPIC_STEP: (
        "fleet.Step",
        _schema(
            "fleet.Step",
            {
                "step": {"type": "integer"},
                "t": _NUM,
                "x": _NUMS,
                "y": _NUMS,
                "theta": _NUMS,
                "u": _NUMS,
                "omega": _NUMS,
                "V": _NUMS,
                "phi": _NUMS,
                "status": _INTS,
                "heard": {"type": "array", "items": _INTS},
                "c_agents": _NUMS,
                "c_obstacles": _NUMS,
                "c_region": _NUMS,
                "links": {"type": "array", "items": {"type": "boolean"}},
                "stopped": _INTS,
                "rtf": _NUM,
                "late": {"type": "integer"},
            },
            [
                "step", "t", "x", "y", "theta", "u", "omega", "V", "phi", "status", "heard",
                "c_agents", "c_obstacles", "c_region", "links",
            ],
        ),
    ),
    TOPIC_EVENTS: (
        "fleet.Event",
        _schema(
            "fleet.Event",
            {
                "step": {"type": "integer"},
                "t": _NUM,
                "kind": {"type": "string"},
                "agents": _INTS,
                "detail": {"type": "string"},
                "value": {"type": ["number", "null"]},
                "obstacle": {"type": ["integer", "null"]},
            },
        ),
    ),
    TOPIC_SUMMARY: (
        "fleet.Summary",
        _schema("fleet.Summary", {"steps": {"type": "integer"}, "reason": {"type": "string"}},
                ["steps", "reason"]),
    ),
}


_pack = msgpack.Packer(use_bin_type=True).pack


def _unpack(data: bytes) -> Any:
    try:
        return msgpack.unpackb(data, raw=False, strict_map_key=False)
    except (msgpack.UnpackException, ValueError, TypeError) as err:
        raise ValueError(str(err)) from None


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


class Recorder:
    """Writes a fleet record. Use as a context manager; :meth:`finish` is idempotent.

    ``flush_every`` steps the writer closes its chunk and flushes the file, which bounds what a
    SIGKILL can lose.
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
    ) -> None:
        self.path = Path(path)
        self.sc = sc
        self.layout = Layout.for_scenario(sc)
        try:
            self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in finish()
        except OSError as err:
            raise RecordError(f"--out: cannot write {str(self.path)!r}: {err.strerror}") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile=PROFILE, library=f"fleet record v{RECORD_VERSION}")
        self._channels: dict[str, int] = {}
        for topic, (name, data) in SCHEMAS.items():
            sid = self._writer.register_schema(name, "jsonschema", data)
            enc = "msgpack" if topic == TOPIC_STEP else "json"
            self._channels[topic] = self._writer.register_channel(topic, enc, sid)
        self._flush_every = flush_every
        self._since_flush = 0
        self._finished = False
        self.steps = 0
        self._last_t_ns = 0
        self._write(
            TOPIC_CONFIG,
            0,
            {
                "version": RECORD_VERSION,
                "mode": mode,
                "scenario": scenario_to_jsonable(sc),
                "toml": toml_text,
                "layout": self.layout.to_json(),
                "run_id": run_id,
                "clock": clock,
            },
        )
        self._writer.flush()

    def _write(self, topic: str, t_ns: int, obj: dict[str, Any], pub_ns: int | None = None) -> None:
        self._writer.add_message(
            self._channels[topic], t_ns, json.dumps(obj).encode(), t_ns if pub_ns is None else pub_ns
        )

    def __enter__(self) -> Recorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        reason = "completed" if exc_type is None else f"aborted: {exc_type.__name__}"
        self.finish({"reason": reason})

    def write_step(
        self,
        step: int,
        t: float,
        poses: list[tuple[float, float, float]],
        commands: list[Command],
        heard: list[list[int]],
        check: StepCheck,
        extra: dict[str, Any] | None = None,
    ) -> None:
        """One step: the poses at ``t`` and the commands applied from ``t`` on."""
        if self._finished:
            return
        t_ns = _ns(t)
        self._last_t_ns = t_ns
        body: dict[str, Any] = {
            "step": step,
            "t": t,
            "x": [p[0] for p in poses],
            "y": [p[1] for p in poses],
            "theta": [p[2] for p in poses],
            "u": [c.u for c in commands],
            "omega": [c.omega for c in commands],
            "V": [c.V for c in commands],
            "phi": [c.phi for c in commands],
            "status": [c.status for c in commands],
            "heard": heard,
            "c_agents": check.c_agents,
            "c_obstacles": check.c_obstacles,
            "c_region": check.c_region,
            "links": check.links,
        }
        if extra:
            body.update(extra)
        self._writer.add_message(self._channels[TOPIC_STEP], t_ns, _pack(body), t_ns)
        for ev in check.events:
            self.write_event(ev)
        self.steps = step + 1
        self._since_flush += 1
        if self._since_flush >= self._flush_every:
            self.flush()

    def write_event(self, ev: Event) -> None:
        if not self._finished:
            self._write(TOPIC_EVENTS, _ns(ev.t), ev.to_json())

    def write_raw(self, key: str, data: bytes, wall_ns: int | None = None) -> None:
        """A wire message exactly as received, on the channel named by its key expression."""
        if self._finished:
            return
        topic = RAW_PREFIX + key
        cid = self._channels.get(topic)
        if cid is None:
            cid = self._writer.register_channel(topic, "msgpack", 0)
            self._channels[topic] = cid
        self._writer.add_message(cid, self._last_t_ns, data, wall_ns or time.time_ns())

    def flush(self) -> None:
        if not self._finished:
            self._writer.flush()
            self._since_flush = 0

    def finish(self, summary: dict[str, Any] | None = None) -> None:
        """Write the summary and the MCAP index, and close the file. Safe to call twice."""
        if self._finished:
            return
        body = {"steps": self.steps, "reason": "completed"}
        body.update(summary or {})
        self._write(TOPIC_SUMMARY, self._last_t_ns, _jsonable(body))
        self._finished = True
        try:
            self._writer.finish()
        finally:
            self._file.close()


def _jsonable(obj: Any) -> Any:
    """Replace non-finite floats (which JSON cannot hold) with None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


@dataclass
class RecordData:
    """A record read back: every JSON channel decoded, in log order."""

    config: dict[str, Any]
    steps: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] | None = None
    raw_counts: dict[str, int] = field(default_factory=dict)
    complete: bool = True  # False when the file was never finished (recovered linearly)

    @property
    def ids(self) -> list[int]:
        return list(self.config["layout"]["ids"])

    @property
    def layout(self) -> dict[str, Any]:
        return dict(self.config["layout"])

    def status_names(self, code: int) -> list[str]:
        return status_names(code)


def _iter_indexed(path: Path) -> Iterator[tuple[Channel, Message]]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema_rec, channel, message in reader.iter_messages(log_time_order=False):
            yield channel, message


def _iter_linear(path: Path) -> Iterator[tuple[Channel, Message]]:
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    yield channels[rec.channel_id], rec
        except (McapError, EOFError, ValueError, OSError, KeyError):
            return  # the torn tail of an unfinished file


def iter_messages(path: str | Path) -> Iterator[tuple[str, Message]]:
    """Every message of a record as ``(topic, message)``, finished or not."""
    p = Path(path)
    for channel, message in _iter(p)[0]:
        yield channel.topic, message


def _iter(p: Path) -> tuple[Iterator[tuple[Channel, Message]], bool]:
    if not p.is_file():
        raise RecordError(f"RUN: no such record {str(p)!r}")
    with open(p, "rb") as f:
        head = f.read(8)
    if head != b"\x89MCAP0\r\n":
        raise RecordError(f"RUN: {str(p)!r} is not an MCAP file")
    try:
        with open(p, "rb") as f:
            make_reader(f).get_summary()
            f.seek(-8, 2)
            complete = f.read(8) == b"\x89MCAP0\r\n"
    except Exception:  # noqa: BLE001 - any failure here means "read it linearly instead"
        complete = False
    return (_iter_indexed(p) if complete else _iter_linear(p)), complete


def read_record(path: str | Path) -> RecordData:
    """Read a fleet record. Raises :class:`RecordError` for a missing or foreign file."""
    p = Path(path)
    it, complete = _iter(p)
    data: RecordData | None = None
    pending: list[tuple[str, bytes]] = []
    raw: dict[str, int] = {}
    for channel, message in it:
        topic = channel.topic
        if topic.startswith(RAW_PREFIX):
            raw[topic] = raw.get(topic, 0) + 1
            continue
        pending.append((topic, message.data))
    for topic, payload in pending:
        try:
            obj = _unpack(payload) if topic == TOPIC_STEP else json.loads(payload)
        except ValueError:
            continue
        if not isinstance(obj, dict):
            continue
        if topic == TOPIC_CONFIG and data is None:
            data = RecordData(config=obj, complete=complete)
        elif data is None:
            continue
        elif topic == TOPIC_STEP:
            data.steps.append(obj)
        elif topic == TOPIC_EVENTS:
            data.events.append(obj)
        elif topic == TOPIC_SUMMARY:
            data.summary = obj
    if data is None:
        raise RecordError(f"RUN: {str(p)!r} is an MCAP file but not a fleet record (no {TOPIC_CONFIG})")
    data.raw_counts = raw
    data.steps.sort(key=lambda s: int(s.get("step", 0)))
    return data
