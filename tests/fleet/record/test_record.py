"""The run record: write it, read it back, and survive a writer that dies.

Round trips go through :class:`~fleet.record.writer.Recorder` and :func:`read_record`, and
also through the ``mcap`` library alone (``make_reader`` + msgpack/json), as a third-party reader
would. The crash tests use real subprocesses killed with SIGKILL or stopped with SIGTERM once they
report, on stdout, that a given number of steps has been flushed.
"""

from __future__ import annotations

import json
import math
import os
import random
import re
import selectors
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import msgspec
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from schemahelp import refs, resolve

from fleet.cli import main as cli_main
from fleet.core import wire
from fleet.core.config import AgentConfig, Scenario, dumps_toml, load_scenario, loads_scenario
from fleet.core.control import Command
from fleet.core.errors import BadInputError, RecordError
from fleet.core.wire import Config, Event, Step, StepBatch, Summary, layout_for
from fleet.record import open_recorder, viewer_sinks
from fleet.record.columns import StepRow, StepTable
from fleet.record.format import (
    CHANNELS,
    RAW_PREFIX,
    RECORD_VERSION,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_STEPS,
    TOPIC_SUMMARY,
)
from fleet.record.reader import RecordData, count_steps, iter_messages, read_record, stride
from fleet.record.writer import Recorder
from fleet.sim import run_sim

REPO = Path(__file__).resolve().parents[3]
PAPER = REPO / "configs" / "paper.toml"
MAGIC = b"\x89MCAP0\r\n"
FLEET_TOPICS = {TOPIC_CONFIG, TOPIC_STEPS, TOPIC_EVENTS, TOPIC_SUMMARY}


def _wire_names(kind: type[msgspec.Struct]) -> set[str]:
    """The keys a message of ``kind`` is encoded with: its fields, and its tag if it has one."""
    names = {f.encode_name for f in msgspec.structs.fields(kind)}
    tag_field = kind.__struct_config__.tag_field
    return names | {tag_field} if tag_field else names


def _required_names(kind: type[msgspec.Struct]) -> set[str]:
    names = {f.encode_name for f in msgspec.structs.fields(kind) if f.required}
    tag_field = kind.__struct_config__.tag_field
    return names | {tag_field} if tag_field else names


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def paper_record(tmp_path_factory: pytest.TempPathFactory, sc: Scenario) -> Path:
    out = tmp_path_factory.mktemp("paper") / "paper.mcap"
    with open_recorder(out, sc, mode="sim", toml_text=PAPER.read_text()) as rec:
        res = run_sim(sc, rec)
        rec.finish(reason=res.reason)
    return out


def _bits(v: float) -> bytes:
    return struct.pack("<d", v)


EDGE = [
    0.0,
    -0.0,
    5e-324,
    -5e-324,
    2.2250738585072014e-308,
    1.7976931348623157e308,
    math.pi,
    -1e-300,
    1.0 + 2**-52,
    math.inf,
    -math.inf,
]


def _synthetic_step(
    rng: random.Random, k: int, sc: Scenario, *, finite_commands: bool = True
) -> Step:
    """Random floats of every kind: random bit patterns (finite or infinite), and edge cases.

    Commands are finite unless ``finite_commands`` is False: see
    :func:`test_non_finite_commands_are_not_lost`."""
    layout = layout_for(sc)
    n = len(layout.ids)

    def f(finite: bool = False) -> float:
        while True:
            if rng.random() < 0.3:
                v = rng.choice(EDGE)
            else:
                v = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
            if not math.isnan(v) and (math.isfinite(v) or not finite):
                return v

    fc = finite_commands
    heard = [sorted(rng.sample(layout.ids, rng.randrange(n))) for _ in range(n)]
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    return Step(
        k=k,
        t=k * 0.01,
        x=[f() for _ in range(n)],
        y=[f() for _ in range(n)],
        theta=[f() for _ in range(n)],
        cmd=[Command(f(fc), f(fc), f(fc), f(fc), rng.randrange(32)) for _ in range(n)],
        heard=heard,
        age_steps=[[rng.randrange(50) for _ in h] for h in heard],
        links=[rng.random() < 0.5 for _ in range(6)],
        stopped=sorted(rng.sample(layout.ids, rng.randrange(n))),
        errors=[(layout.ids[0], f"raised at {k}")] if k % 7 == 3 else [],
        rtf=1.5,
        late=k % 3,
        min_c_agents=[f() for _ in range(n)],
        min_c_obstacles=[f() for _ in range(n)],
        c_region=[f() for _ in range(n)],
        near=[(a, b, f()) for a, b in sorted(rng.sample(pairs, rng.randrange(len(pairs))))],
        near_obstacles=[(a, 0, f()) for a in sorted(rng.sample(range(n), rng.randrange(n)))],
    )


def _write_synthetic(path: Path, sc: Scenario, count: int, seed: int = 1, **kw: Any) -> list[Step]:
    rng = random.Random(seed)
    written = [_synthetic_step(rng, k, sc) for k in range(count)]
    with Recorder(path, sc, sinks=viewer_sinks(sc), **kw) as rec:
        for step in written:
            rec.write_step(step)
    return written


def _same_bits(got: StepRow, want: Step) -> bool:
    """Every value a step's row keeps equal to what was written, floats bit for bit (so -0.0
    is not 0.0); what each agent heard as its count and oldest age."""
    if got.k != want.k or _bits(got.t) != _bits(want.t):
        return False
    for name in ("x", "y", "theta", "min_c_agents", "min_c_obstacles", "c_region"):
        if [_bits(v) for v in getattr(got, name)] != [_bits(v) for v in getattr(want, name)]:
            return False
    if len(got.cmd) != len(want.cmd):
        return False
    for g, w in zip(got.cmd, want.cmd, strict=True):
        assert isinstance(g, Command)
        if [_bits(v) for v in g[:4]] != [_bits(v) for v in w[:4]] or g.status != w.status:
            return False
    oldest = [max(a) if a else -1 for a in want.age_steps] if want.age_steps else [-1] * 4
    near = [(a, b, _bits(c)) for a, b, c in got.near]
    near_o = [(a, m, _bits(c)) for a, m, c in got.near_obstacles]
    errors = [(i, why) for k, i, why in got.table.errors if k == got.k]
    return (
        got.heard == [len(h) for h in want.heard]
        and got.oldest == oldest
        and got.stopped_ids == want.stopped
        and near == [(a, b, _bits(c)) for a, b, c in want.near]
        and near_o == [(a, m, _bits(c)) for a, m, c in want.near_obstacles]
        and errors == want.errors
        and got.rtf == want.rtf
        and got.late == want.late
    )


def _assert_same_bits(got: StepRow, want: Step) -> None:
    assert _same_bits(got, want), f"step {want.k}"


def _same_rows(table: StepTable, written: list[Step]) -> bool:
    """The table holds exactly these steps, bit for bit."""
    return len(table) == len(written) and all(
        _same_bits(r, w) for r, w in zip(table, written, strict=True)
    )


def _step(k: int, x: float = 0.0, c: float = 1.0) -> Step:
    """A plain step of the paper scenario (4 agents, 1 obstacle, 6 links)."""
    return Step(
        k=k,
        t=k * 0.01,
        x=[x] * 4,
        y=[0.0] * 4,
        theta=[0.0] * 4,
        cmd=[Command(1.0, 0.0, 0.0, 0.0, 0)] * 4,
        heard=[[]] * 4,
        links=[True] * 6,
        min_c_agents=[c] * 4,
        min_c_obstacles=[1.0] * 4,
        c_region=[1.0] * 4,
        near=[(0, 1, c)] if c < 1.0 else [],
    )


# ---------------------------------------------------------------- channels and schemas


def _stored_schemas(path: Path) -> dict[str, tuple[str, dict[str, Any]]]:
    """Each fleet channel's schema as the file stores it: ``topic -> (name, schema)``."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    out = {}
    for ch in summary.channels.values():
        if ch.topic in FLEET_TOPICS:
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            out[ch.topic] = (schema.name, json.loads(schema.data))
    return out


def test_every_channel_is_present_with_its_schema_and_encoding(paper_record: Path) -> None:
    with open(paper_record, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        header = reader.get_header()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) >= FLEET_TOPICS
        assert header.profile == "fleet"
        assert header.library == f"fleet record v{RECORD_VERSION}"
        for topic, ch in topics.items():
            if topic not in FLEET_TOPICS:
                continue  # the Foxglove channels: tests/fleet/core/test_scene.py
            assert ch.message_encoding == ("msgpack" if topic == TOPIC_STEPS else "json")
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            assert schema.name == CHANNELS[topic][1]
            assert json.loads(schema.data)["title"] == schema.name
        assert summary.schemas[topics[TOPIC_STEPS].schema_id].name == "fleet.StepBatch"
        assert summary.statistics is not None
        counts = summary.statistics.channel_message_counts
        by_topic = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
    assert by_topic[TOPIC_CONFIG] == 1
    assert by_topic[TOPIC_SUMMARY] == 1
    assert by_topic[TOPIC_EVENTS] == 4  # each agent reaches its goal once
    rec = read_record(paper_record)
    assert rec.summary is not None
    assert len(rec.steps) == rec.summary.steps > 1000
    # many steps a message: a batch at least every flush_every (500) steps
    assert by_topic[TOPIC_STEPS] == math.ceil(len(rec.steps) / 500)


def test_every_stored_schema_names_exactly_the_fields_of_its_message(paper_record: Path) -> None:
    """The schema in the file and the message type are one declaration: the same property
    names, the same required ones; and so for every struct the schema defines inside."""
    stored = _stored_schemas(paper_record)
    assert set(stored) == set(CHANNELS) == FLEET_TOPICS
    for topic, (name, schema) in stored.items():
        kind = CHANNELS[topic][0]
        assert name == CHANNELS[topic][1], topic
        assert set(schema["properties"]) == _wire_names(kind), topic
        assert set(schema.get("required", [])) == _required_names(kind), topic
        for def_name, sub in schema.get("$defs", {}).items():
            inner = getattr(wire, def_name, None)
            if isinstance(inner, type) and issubclass(inner, msgspec.Struct):
                assert set(sub["properties"]) == _wire_names(inner), (topic, def_name)
            elif isinstance(inner, type) and issubclass(inner, tuple):  # a NamedTuple
                fields = getattr(inner, "_fields")  # noqa: B009
                assert len(sub["prefixItems"]) == len(fields), (topic, def_name)
    # the nested types the record is made of are among those checked
    assert "Layout" in stored[TOPIC_CONFIG][1]["$defs"]
    assert stored[TOPIC_STEPS][1]["properties"]["x"]["type"] == "string"  # packed bytes


def test_the_config_schema_holds_the_scenario_pydantic_schema(paper_record: Path) -> None:
    _, schema = _stored_schemas(paper_record)[TOPIC_CONFIG]
    want = Scenario.model_json_schema(by_alias=True)
    want_defs = want.pop("$defs", {})
    got = dict(schema["properties"]["scenario"])
    # the scenario's definitions may sit beside it or at the top of the document
    got_defs = {**schema.get("$defs", {}), **got.pop("$defs", {})}
    assert got == want
    assert want_defs and {k: got_defs.get(k) for k in want_defs} == want_defs


def test_every_schema_reference_resolves_in_its_own_document(paper_record: Path) -> None:
    """A third-party validator resolves ``#/$defs/X`` from the root of the stored schema."""
    unresolved = []
    for topic, (_, schema) in _stored_schemas(paper_record).items():
        for ref in sorted(set(refs(schema))):
            try:
                resolve(schema, ref)
            except (KeyError, IndexError, ValueError):
                unresolved.append(f"{topic}: {ref}")
    assert unresolved == []


def test_mcap_library_alone_reads_a_record(paper_record: Path, sc: Scenario) -> None:
    """The recipe docs/record.md gives: make_reader, then msgpack for /fleet/step, JSON for the
    rest."""
    decoded: dict[str, list[Any]] = {t: [] for t in FLEET_TOPICS}
    with open(paper_record, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=FLEET_TOPICS):
            if channel.message_encoding == "msgpack":
                obj = msgpack.unpackb(message.data)
            else:
                obj = json.loads(message.data, parse_constant=_no_nan)
            decoded[channel.topic].append((message.log_time, obj))
    ((t0, config),) = decoded[TOPIC_CONFIG]
    assert t0 == 0 and config["mode"] == "sim" and config["layout"]["ids"] == [1, 2, 3, 4]
    assert config["version"] == RECORD_VERSION
    assert config["toml"] == PAPER.read_text()
    assert config.keys() == _wire_names(Config)
    assert config["scenario"] == sc.model_dump(mode="json", by_alias=True)
    assert config["layout"] == {"ids": [1, 2, 3, 4], "obstacles": 1}  # nothing O(N^2)
    batches = decoded[TOPIC_STEPS]
    n = len(config["layout"]["ids"])
    ks: list[int] = []
    xs: list[Any] = []
    for log_time, b in batches:
        assert b.keys() == _wire_names(StepBatch) and b["agents"] == n
        k = np.frombuffer(b["k"], "<i8")
        t = np.frombuffer(b["t"], "<f8")
        assert log_time == round(t[-1] * 1e9) and len(k) == b["n"]
        xs.append(np.frombuffer(b["x"], "<f8").reshape(b["n"], n))
        assert np.frombuffer(b["status"], "<i4").shape == (b["n"] * n,)
        assert np.frombuffer(b["near_n"], "<i4").sum() == len(np.frombuffer(b["near_c"], "<f8"))
        ks += k.tolist()
    assert ks == list(range(len(ks)))
    events = [e for _, e in decoded[TOPIC_EVENTS]]
    assert [e["kind"] for e in events] == ["goal_reached"] * 4
    assert all(e.keys() == _wire_names(Event) for e in events)
    ((_, summary),) = decoded[TOPIC_SUMMARY]
    assert summary["steps"] == len(ks) and summary["reason"] == "all_reached"
    assert len(summary["final_x"]) == n and summary["min_c_agents"] > 0
    # the typed reader gives the same steps
    rec = read_record(paper_record)
    assert np.array_equal(rec.steps.x, np.concatenate(xs))
    assert rec.steps.k.tolist() == ks


def _no_nan(token: str) -> Any:
    raise AssertionError(f"non-strict JSON constant {token} in a JSON channel")


# ---------------------------------------------------------------- round trips


def test_a_record_read_back_gives_the_scenario_of_its_file(tmp_path: Path) -> None:
    """The scenario read back is the validated model, equal to the file's, defaults included:
    the TOML below leaves every agent's radius out, so each is AgentConfig's default."""
    text, count = re.subn(r"^radius = 0\.2\n", "", PAPER.read_text(), flags=re.M)
    assert count == 4  # the agents' lines; the obstacle's, with its comment, stays
    assert len(re.findall(r"^radius =", text, flags=re.M)) == 1
    config = tmp_path / "no-radius.toml"
    config.write_text(text)
    want = load_scenario(config)
    default = AgentConfig.model_fields["radius"].default
    assert default == 0.2
    assert [a.radius for a in want.agents] == [default] * 4

    path = tmp_path / "no-radius.mcap"
    with open_recorder(path, want, toml_text=config.read_text()) as rec:
        rec.write_step(_step(0))
    got = read_record(path)
    assert isinstance(got.scenario, Scenario)
    assert got.scenario == want == load_scenario(config)
    assert [a.radius for a in got.scenario.agents] == [default] * 4
    assert got.ids == list(want.ids) and got.layout == layout_for(want)
    assert got.layout.ids == [1, 2, 3, 4] and got.layout.obstacles == 1
    # a third-party reader sees the default too: the stored scenario is the whole model
    with open(path, "rb") as f:
        ((_, _, msg),) = list(make_reader(f).iter_messages(topics=[TOPIC_CONFIG]))
    stored = json.loads(msg.data)["scenario"]
    assert [a["radius"] for a in stored["agents"]] == [default] * 4
    assert loads_scenario(got.config.toml) == want  # the TOML kept is the file's text


def test_step_values_round_trip_bit_for_bit(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "synthetic.mcap"
    written = _write_synthetic(path, sc, 300, chunk_size=4096, flush_every=37)
    rec = read_record(path)
    assert rec.complete and len(rec.steps) == 300 and rec.skipped == 0
    for k, (w, r) in enumerate(zip(written, rec.steps, strict=True)):
        assert r.k == k and r.t == k * 0.01
        _assert_same_bits(r, w)


def test_non_finite_commands_are_not_lost(tmp_path: Path, sc: Scenario) -> None:
    """What the recorder accepts, the reader gives back: a step whose commands hold
    infinities is either refused when written, loudly, or read back bit for bit; it is never
    written and then dropped, with its poses, as unreadable."""
    rng = random.Random(5)
    path = tmp_path / "inf-commands.mcap"
    steps = [_synthetic_step(rng, k, sc, finite_commands=k % 2 == 0) for k in range(200)]
    assert any(not math.isfinite(v) for s in steps for c in s.cmd for v in c[:4])
    accepted = []
    with open_recorder(path, sc) as rec:
        for step in steps:
            try:
                rec.write_step(step)
            except (ValueError, RecordError):
                assert any(not math.isfinite(v) for c in step.cmd for v in c[:4])
                continue
            accepted.append(step)
    got = read_record(path)
    assert len(accepted) >= len(steps) // 2  # the finite ones at least
    assert got.skipped == 0 and len(got.steps) == len(accepted)
    for r, w in zip(got.steps, accepted, strict=True):
        _assert_same_bits(r, w)


def test_events_round_trip_as_strict_json(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "events.mcap"
    events = [
        Event(step=3, t=0.03, kind="violation", agents=[1, 2], detail="collision", value=-0.25),
        Event(
            step=4,
            t=0.04,
            kind="violation",
            agents=[3],
            detail="obstacle",
            value=math.nan,
            obstacle=0,
        ),
        Event(step=5, t=0.05, kind="link_drop", agents=[2, 1], detail="range", value=math.inf),
    ]
    with open_recorder(path, sc) as rec:
        for ev in events:
            rec.write_event(ev)
        rec.finish(Summary(steps=0, reason="done", rtf=math.nan))
    raw: dict[str, list[Any]] = {}
    with open(path, "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":  # raises on NaN/Infinity
                raw.setdefault(channel.topic, []).append(
                    json.loads(message.data, parse_constant=_no_nan)
                )
    assert [e["value"] for e in raw[TOPIC_EVENTS]] == [-0.25, None, None]
    assert raw[TOPIC_SUMMARY] == [{"steps": 0, "reason": "done", "rtf": None}]
    got = read_record(path)
    assert [e.kind for e in got.events] == ["violation", "violation", "link_drop"]
    assert all(isinstance(e, Event) for e in got.events)
    assert got.events[0] == events[0]
    assert got.events[1].value is None and got.events[1].obstacle == 0
    assert got.events[1].agents == [3] and got.events[1].detail == "obstacle"
    assert got.events[2].value is None and got.events[2].obstacle is None
    assert got.summary == Summary(steps=0, reason="done")


def test_finish_is_idempotent_and_later_writes_are_ignored(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "twice.mcap"
    rec = open_recorder(path, sc)
    rec.write_step(_step(0))
    rec.finish(reason="first")
    size = path.stat().st_size
    rec.finish(reason="second")
    rec.finish(Summary(steps=7, reason="third"))
    rec.write_step(_step(1))
    rec.write_event(Event(step=1, t=0.01, kind="violation", agents=[1, 2], detail="late"))
    rec.write_raw("fleet/x", b"\x01")
    rec.flush()
    assert path.stat().st_size == size
    assert path.read_bytes().endswith(MAGIC)
    got = read_record(path)
    assert got.complete and len(got.steps) == 1 and got.events == [] and got.raw_counts == {}
    assert got.summary is not None and (got.summary.steps, got.summary.reason) == (1, "first")


def test_finish_counts_the_steps_whatever_the_summary_says(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "summary.mcap"
    with open_recorder(path, sc) as rec:
        for k in range(3):
            rec.write_step(_step(k))
        rec.finish(Summary(steps=99, reason="stopped", rtf=0.5, late=2, world_k=2))
    got = read_record(path)
    assert got.summary is not None
    assert (got.summary.steps, got.summary.reason, got.summary.rtf) == (3, "stopped", 0.5)
    assert (got.summary.late, got.summary.world_k) == (2, 2)
    # and what the report needs of every step
    assert got.summary.t_end == 0.02 and got.summary.final_y == [0.0] * 4
    assert got.summary.min_c_agents == 1.0 and got.summary.min_c_region == 1.0


def test_context_manager_finishes_on_exception(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "boom.mcap"
    with pytest.raises(ZeroDivisionError), open_recorder(path, sc, flush_every=10**9) as rec:
        for k in range(5):
            rec.write_step(_step(k, x=float(k)))
        _ = 1 / 0
    got = read_record(path)
    assert got.complete  # the unflushed steps were written by finish()
    assert [s.k for s in got.steps] == [0, 1, 2, 3, 4]
    assert [s.x for s in got.steps] == [[float(k)] * 4 for k in range(5)]
    assert got.summary is not None
    assert (got.summary.steps, got.summary.reason) == (5, "aborted: ZeroDivisionError")
    assert got.summary.t_end == 0.04 and got.summary.final_x == [4.0] * 4


def test_context_manager_clean_exit_says_completed(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "clean.mcap"
    with open_recorder(path, sc, run_id="r1", clock="lockstep", mode="up"):
        pass
    got = read_record(path)
    assert got.complete and got.summary == Summary(steps=0, reason="completed")
    assert got.config.run_id == "r1" and got.config.clock == "lockstep"
    assert got.config.mode == "up" and got.config.version == RECORD_VERSION


def test_raw_channels_are_counted_and_kept_byte_exact(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "raw.mcap"
    payloads = {
        "fleet/run/state/1": [msgpack.packb({"seq": k, "x": k / 3}) for k in range(5)],
        "fleet/run/cmd/2": [bytes([k]) * k for k in range(3)],
    }
    with open_recorder(path, sc) as rec:
        for key, items in payloads.items():
            for k, data in enumerate(items):
                rec.write_raw(key, data, wall_ns=k)  # wall_ns = 0 must be kept as 0
    got = read_record(path)
    assert got.raw_counts == {RAW_PREFIX + k: len(v) for k, v in payloads.items()}
    seen: dict[str, list[tuple[bytes, int]]] = {}
    with open(path, "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            if channel.topic.startswith(RAW_PREFIX):
                assert channel.message_encoding == "msgpack"
                seen.setdefault(channel.topic[len(RAW_PREFIX) :], []).append(
                    (message.data, message.publish_time)
                )
    assert seen == {k: [(d, n) for n, d in enumerate(v)] for k, v in payloads.items()}


# ---------------------------------------------------------------- errors


def test_recorder_refuses_an_unwritable_path(tmp_path: Path, sc: Scenario) -> None:
    with pytest.raises(RecordError, match="cannot write") as err:
        open_recorder(tmp_path / "no" / "such" / "dir" / "r.mcap", sc)
    assert isinstance(err.value, BadInputError)
    with pytest.raises(RecordError, match="cannot write"):
        open_recorder(tmp_path, sc)  # a directory


def _config_only(path: Path, config: dict[str, Any], *steps: bytes) -> Path:
    """A hand-made file: one /fleet/config message (and optional raw step payloads)."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel(TOPIC_CONFIG, "json", 0)
        w.add_message(cid, 0, json.dumps(config).encode(), 0)
        sid = w.register_channel(TOPIC_STEPS, "msgpack", 0)
        for k, data in enumerate(steps):
            w.add_message(sid, k, data, k)
        w.finish()  # type: ignore[no-untyped-call]
    return path


def test_read_record_rejects_what_is_not_a_fleet_record(tmp_path: Path, sc: Scenario) -> None:
    with pytest.raises(RecordError, match="no such record"):
        read_record(tmp_path / "missing.mcap")
    with pytest.raises(RecordError, match="not a file"):
        read_record(tmp_path)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RecordError, match="empty"):
        read_record(empty)
    text = tmp_path / "text.mcap"
    text.write_text("[run]\nname = 'x'\n")
    with pytest.raises(RecordError, match="not an MCAP file"):
        read_record(text)
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/camera", "json", sid)
        w.add_message(cid, 0, b"{}", 0)
        w.finish()  # type: ignore[no-untyped-call]
    with pytest.raises(RecordError, match="not a fleet record"):
        read_record(foreign)
    scenario = sc.model_dump(mode="json", by_alias=True)
    no_layout = {"version": RECORD_VERSION, "mode": "sim", "scenario": scenario}
    with pytest.raises(RecordError, match=r"config message.*layout"):
        read_record(_config_only(tmp_path / "no-layout.mcap", no_layout))
    layout = msgspec.to_builtins(layout_for(sc))
    bad_sc = {**scenario, "run": {**scenario["run"], "dt": 0}}
    with pytest.raises(RecordError, match=r"does not validate.*run\.dt"):
        read_record(
            _config_only(
                tmp_path / "bad-sc.mcap", {**no_layout, "scenario": bad_sc, "layout": layout}
            )
        )
    other = {**layout, "ids": [1, 2, 3, 9]}
    with pytest.raises(RecordError, match="disagree"):
        read_record(_config_only(tmp_path / "disagree.mcap", {**no_layout, "layout": other}))


def _batch(sc: Scenario, steps: list[Step]) -> StepBatch:
    """The batch a recorder writes of these steps."""
    from fleet.record.columns import BatchBuilder

    b = BatchBuilder(sc.ids, [a.proximity for a in sc.agents])
    for st in steps:
        b.add(st)
    return b.pack()[0]


def test_malformed_and_misshapen_steps_are_skipped(tmp_path: Path, sc: Scenario) -> None:
    config = {
        "version": RECORD_VERSION,
        "mode": "sim",
        "scenario": sc.model_dump(mode="json", by_alias=True),
        "layout": msgspec.to_builtins(layout_for(sc)),
    }
    good = wire.encode(_batch(sc, [_step(0)]))
    whole = msgpack.unpackb(wire.encode(_batch(sc, [_step(1)])))
    short = msgpack.packb({**whole, "x": whole["x"][:8]})  # 1 agent's x, not 4
    bad_type = msgpack.packb({**whole, "n": "one"})
    wrong_n = msgpack.packb({**whole, "n": 2})
    path = _config_only(
        tmp_path / "odd-steps.mcap", config, good, short, bad_type, wrong_n, b"\xc1"
    )
    got = read_record(path)
    assert [s.k for s in got.steps] == [0] and _same_rows(got.steps, [_step(0)])
    assert got.skipped == 4


def test_a_truncated_record_always_reads_as_a_prefix(tmp_path: Path, sc: Scenario) -> None:
    """Cut a finished record at many offsets: the result is a RecordError (nothing usable yet)
    or the first k steps exactly, k never decreasing with the offset."""
    full = tmp_path / "full.mcap"
    written = _write_synthetic(full, sc, 120, chunk_size=2048, flush_every=10)
    data = full.read_bytes()
    whole = read_record(full)
    assert _same_rows(whole.steps, written)
    cut = tmp_path / "cut.mcap"
    last_k = -1
    errors = 0
    for size in sorted({*range(0, len(data), max(1, len(data) // 150)), len(data) - 1}):
        cut.write_bytes(data[:size])
        try:
            got = read_record(cut)
        except RecordError:
            errors += 1
            assert last_k == -1, f"an error after steps were already recoverable (size {size})"
            continue
        assert got.complete is False, size
        assert got.scenario == sc, size
        k = len(got.steps)
        assert got.summary is None or k == len(whole.steps), size  # a cut in the index
        assert _same_rows(got.steps, written[:k]), size
        assert k >= last_k, size
        last_k = k
    assert errors >= 1  # the file's first bytes hold no config yet
    assert last_k >= 110 - 10  # all but the last batch survives a cut just before the end


def test_a_damaged_chunk_is_skipped_and_the_rest_is_read(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "damaged.mcap"
    written = _write_synthetic(path, sc, 200, chunk_size=2048, flush_every=10)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    steps_id = next(cid for cid, ch in summary.channels.items() if ch.topic == TOPIC_STEPS)
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    with_steps = [c for c in chunks if steps_id in c.message_index_offsets]
    assert len(with_steps) >= 6
    victim = with_steps[3]  # a chunk with a batch of steps in it
    data = bytearray(path.read_bytes())
    at = victim.chunk_start_offset + victim.chunk_length // 2
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    got = read_record(path)
    got_steps = [s.k for s in got.steps]
    assert got.skipped == 1
    assert 0 < len(got_steps) < 200
    assert got_steps[0] == 0 and got_steps[-1] == 199  # before and after the damage
    assert set(got_steps) < set(range(200))
    assert _same_rows(got.steps, [written[k] for k in got_steps])  # what is kept is intact


# ---------------------------------------------------------------- crash safety (subprocesses)

CHILD = r"""
import signal, sys
from fleet.core.config import load_scenario
from fleet.core.control import Command
from fleet.record import viewer_sinks
from fleet.record.writer import Recorder
from fleet.core.wire import Step
from fleet.sim import run_sim

mode, config, out = sys.argv[1], sys.argv[2], sys.argv[3]
flush_every, ready_after = int(sys.argv[4]), int(sys.argv[5])
if mode == "term":
    def _term(signum, frame):
        raise SystemExit(128 + signum)
    signal.signal(signal.SIGTERM, _term)


class Rec(Recorder):
    def flush(self):
        super().flush()
        print(f"flushed {self.steps}", flush=True)
        if mode != "running" and self.steps >= ready_after:
            print("ready", flush=True)
            sys.stdin.read()  # blocks until the parent stops this process


sc = load_scenario(config)
with Rec(out, sc, mode="sim", flush_every=flush_every, sinks=viewer_sinks(sc)) as rec:
    if mode == "running":  # write forever; the parent kills it mid-write
        k = 0
        while True:
            rec.write_step(Step(
                k=k, t=k * 0.01, x=[k * 1e-3] * 4, y=[-k * 1e-3] * 4, theta=[float(k)] * 4,
                cmd=[Command(1.0, 0.5, 0.25, 0.125, k % 5)] * 4, heard=[[]] * 4,
                links=[True] * 6, min_c_agents=[float(k)] * 4, min_c_obstacles=[1.0] * 4,
                c_region=[2.0] * 4,
            ))
            k += 1
    run_sim(sc, rec)
"""


def _start_child(
    tmp_path: Path, mode: str, flush_every: int, ready_after: int
) -> tuple[subprocess.Popen[bytes], Path]:
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    out = tmp_path / f"{mode}.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            str(script),
            mode,
            str(PAPER),
            str(out),
            str(flush_every),
            str(ready_after),
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
    )
    return proc, out


def _await(proc: subprocess.Popen[bytes], done: Any, timeout: float = 60.0) -> list[str]:
    """Read the child's stdout lines until ``done(line)`` is true, with a deadline."""
    assert proc.stdout is not None
    fd = proc.stdout.fileno()
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    buf = b""
    lines: list[str] = []
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                pytest.fail(f"child not ready within {timeout} s; stdout so far: {lines[-5:]}")
            if not sel.select(left):
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                err = proc.stderr.read().decode() if proc.stderr else ""
                pytest.fail(f"child exited early (rc {proc.wait()}): {err[-2000:]}")
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                lines.append(line.decode())
                if done(lines[-1]):
                    return lines
    finally:
        sel.close()


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=30)
    for stream in (proc.stdin, proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


def _first(table: StepTable, n: int) -> StepTable:
    """The first n rows of a table, as a table."""
    from fleet.record.columns import AGENT_COLUMNS, STEP_COLUMNS

    out = StepTable(table.agents, table.ids)
    cols: dict[str, Any] = {name: getattr(table, name)[:n] for name in STEP_COLUMNS}
    cols |= {name: getattr(table, name)[:n] for name in AGENT_COLUMNS}
    for flag in ("stopped", "away"):
        cols[flag] = cols[flag].astype(np.uint8)
    for name, (a, b) in (("near", ("a", "b")), ("near_obstacles", ("a", "m"))):
        s = getattr(table, f"{name}_s")
        keep = s < n
        cols[f"{name}_n"] = np.bincount(s[keep], minlength=n).astype("<i4")
        for col in (a, b, "c"):
            cols[f"{name}_{col}"] = getattr(table, f"{name}_{col}")[keep]
    cols["errors"] = [e for e in table.errors if e[0] < n]
    out.add(cols, np.ones(table.agents, dtype=np.bool_))
    return out.build()


def _fleet(*args: str) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("fleet")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "fleet.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)


def test_sigkill_after_a_flush_keeps_every_flushed_step(
    tmp_path: Path, paper_record: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    proc, out = _start_child(tmp_path, "kill", flush_every=100, ready_after=300)
    try:
        lines = _await(proc, lambda line: line == "ready")
        assert lines[-2] == "flushed 300"
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        _stop(proc)
    got = read_record(out)
    assert got.complete is False and got.summary is None
    # exactly the flushed steps, identical to the same steps of a complete run
    reference = read_record(paper_record)
    assert len(got.steps) == 300
    assert got.steps.differences(_first(reference.steps, 300)) == []
    assert got.scenario == reference.scenario
    assert got.config.scenario == reference.config.scenario

    res = _fleet("report", str(out), "--json")
    assert res.returncode == 1, res.stderr  # no agent has reached its goal at step 299
    rep = json.loads(res.stdout)
    assert rep["steps"] == 300 and rep["complete"] is False and rep["reason"] == "unfinished"
    assert rep["violations"] == 0 and not any(a["reached"] for a in rep["agents"])
    assert cli_main(["report", str(out)]) == 1
    assert "UNFINISHED" in capsys.readouterr().out


def test_sigkill_mid_write_recovers_a_clean_prefix(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    proc, out = _start_child(tmp_path, "running", flush_every=50, ready_after=0)
    seen = 0

    def enough(line: str) -> bool:
        nonlocal seen
        if line.startswith("flushed "):
            seen = int(line.split()[1])
        return seen >= 500

    try:
        _await(proc, enough)
        proc.send_signal(signal.SIGKILL)  # while it keeps writing
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        _stop(proc)
    got = read_record(out)
    assert got.complete is False
    n = len(got.steps)
    assert n >= seen  # everything flushed before the last report survived
    for k, s in enumerate(got.steps):
        assert s.k == k
        assert s.x == [k * 1e-3] * 4 and s.theta == [float(k)] * 4
        assert s.cmd == [Command(1.0, 0.5, 0.25, 0.125, k % 5)] * 4
        assert s.min_c_agents == [float(k)] * 4
    assert cli_main(["report", str(out), "--json"]) in (0, 1)
    assert json.loads(capsys.readouterr().out)["steps"] == n


def test_sigterm_with_a_handler_finishes_the_record(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    proc, out = _start_child(tmp_path, "term", flush_every=100, ready_after=200)
    try:
        _await(proc, lambda line: line == "ready")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    finally:
        _stop(proc)
    assert out.read_bytes().endswith(MAGIC)
    got: RecordData = read_record(out)
    assert got.complete is True
    assert len(got.steps) == 200
    assert got.summary is not None
    assert (got.summary.steps, got.summary.reason) == (200, "aborted: SystemExit")
    with open(out, "rb") as f:  # the index is whole: a seeking reader opens it
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count >= 3  # config, a batch, the summary
    cli_main(["report", str(out), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["complete"] is True and rep["reason"] == "aborted: SystemExit"


# ---------------------------------------------------------------- version 5


def test_a_version_4_record_is_refused_naming_its_version(
    tmp_path: Path, sc: Scenario, capsys: pytest.CaptureFixture[str]
) -> None:
    """An older record (one message a step, every pair's c) is refused, with what to do."""
    scenario = sc.model_dump(mode="json", by_alias=True)
    old_layout = {"ids": [1, 2, 3, 4], "agent_pairs": [[1, 2]], "obstacle_pairs": [], "links": []}
    config = {"version": 4, "mode": "sim", "scenario": scenario, "layout": old_layout}
    path = _config_only(tmp_path / "v4.mcap", config)
    with pytest.raises(RecordError, match=r"version 4 record.*version 5.*again") as err:
        read_record(path)
    assert "/fleet/config" in str(err.value)
    assert cli_main(["report", str(path)]) == RecordError.exit_code
    assert "is a version 4 record" in capsys.readouterr().err
    newer = {**config, "version": RECORD_VERSION + 1, "layout": {"ids": [1, 2, 3, 4]}}
    with pytest.raises(RecordError, match="upgrade"):
        read_record(_config_only(tmp_path / "v6.mcap", newer))


def test_the_config_is_stored_as_written(tmp_path: Path) -> None:
    """hears = "all" stays "all"; the layout holds the agents' order and no pair or link."""
    n = 40
    doc = {
        "region": {"center": [0.0, 0.0], "R0": 20.0},
        "agents": [
            {
                "id": i + 1,
                "role": "leader" if i == 0 else "follower",
                "start": [0.8 * (i % 8) - 3.0, 0.8 * (i // 8) - 3.0],
                "goal": [0.8 * (i % 8) - 3.0, 0.8 * (i // 8) - 2.5],
                "k": 0.5 if i == 0 else 1.0,
                "lambda": 5.0,
                "hears": [] if i == 0 else "all",
            }
            for i in range(n)
        ],
    }
    sc = loads_scenario(dumps_toml(doc))
    path = tmp_path / "all.mcap"
    with open_recorder(path, sc) as rec:
        rec.write_step(_plain(0, n))
    with open(path, "rb") as f:
        ((_, _, msg),) = list(make_reader(f).iter_messages(topics=[TOPIC_CONFIG]))
    config = json.loads(msg.data)
    assert config["layout"] == {"ids": list(range(1, n + 1)), "obstacles": 0}
    assert [a["hears"] for a in config["scenario"]["agents"]] == [[]] + ["all"] * (n - 1)
    assert len(msg.data) < 20_000  # O(N): 40 agents, 1,560 links allowed


def _plain(k: int, n: int) -> Step:
    return Step(
        k=k,
        t=k * 0.01,
        x=[float(k)] * n,
        y=[0.0] * n,
        theta=[0.0] * n,
        cmd=[Command(1.0, 0.0, 0.0, 0.0, 0)] * n,
        heard=[[]] * n,
        links=[],
        min_c_agents=[1.0 + k] * n,
        min_c_obstacles=[math.inf] * n,
        c_region=[1.0] * n,
    )


def test_a_batch_never_holds_more_than_flush_every_steps(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "batches.mcap"
    written = _write_synthetic(path, sc, 95, flush_every=20)
    with open(path, "rb") as f:
        sizes = [
            msgpack.unpackb(m.data)["n"]
            for _, ch, m in make_reader(f).iter_messages(topics=[TOPIC_STEPS])
        ]
    assert sizes == [20, 20, 20, 20, 15]
    assert _same_rows(read_record(path).steps, written)


def test_a_view_reads_every_s_th_step_and_the_last(tmp_path: Path, sc: Scenario) -> None:
    """``every``: the rows with k % s == 0 and the last, their near pairs with them; every
    step's fleet minima all the same; count_steps from the batches' heads alone."""
    path = tmp_path / "sampled.mcap"
    written = _write_synthetic(path, sc, 103, flush_every=10)
    assert count_steps(path) == 103
    s = stride(103, 12)
    assert s == 10
    full = read_record(path)
    got = read_record(path, every=s)
    keep = [w for w in written if w.k % s == 0] + [written[-1]]
    assert got.steps.k.tolist() == [w.k for w in keep]
    assert _same_rows(got.steps, keep)
    assert got.steps.lows.k.tolist() == list(range(103))
    assert np.array_equal(got.steps.lows.agents, full.steps.lows.agents, equal_nan=True)
    none = read_record(path, steps=False)
    assert len(none.steps) == 0 and none.summary is not None and none.summary.steps == 103


def test_rows_written_as_arrays_are_the_steps_written_one_by_one(
    tmp_path: Path, sc: Scenario
) -> None:
    """Recorder.write_rows (an engine's block of steps as arrays) makes the same record as
    write_step, step by step: the same columns, the same Foxglove messages (each sink given
    the whole step only where it draws one), a flush inside a block kept."""
    rng = random.Random(3)
    written = [_synthetic_step(rng, k, sc) for k in range(157)]
    one = tmp_path / "one.mcap"
    with Recorder(one, sc, sinks=viewer_sinks(sc), flush_every=50) as rec:
        for st in written:
            rec.write_step(st)
    rows = tmp_path / "rows.mcap"
    asked: list[int] = []
    with Recorder(rows, sc, sinks=viewer_sinks(sc), flush_every=50) as rec:
        for lo, hi in ((0, 1), (1, 40), (40, 120), (120, 157)):
            cols = _batch_cols(sc, written[lo:hi])

            def step_at(r: int, lo: int = lo) -> Step:
                asked.append(lo + r)
                return written[lo + r]

            rec.write_rows(cols, step_at)
    a, b = read_record(one), read_record(rows)
    assert a.steps.differences(b.steps) == [] and _same_rows(b.steps, written)
    assert a.summary == b.summary
    fox = {"/fleet/scene", "/tf", "/fleet/plot"}
    msgs_a = [(t, m.log_time, m.data) for t, m in iter_messages(one) if t in fox]
    msgs_b = [(t, m.log_time, m.data) for t, m in iter_messages(rows) if t in fox]
    assert msgs_a == msgs_b
    assert len(asked) < len(written) // 5  # the scene's steps and each block's last only
    with open(rows, "rb") as f:
        sizes = [
            msgpack.unpackb(m.data)["n"]
            for _, ch, m in make_reader(f).iter_messages(topics=[TOPIC_STEPS])
        ]
    assert sizes == [50, 50, 50, 7]  # a flush every 50 steps, inside a block too


def _batch_cols(sc: Scenario, steps: list[Step]) -> dict[str, Any]:
    from fleet.record.columns import unpack

    cols = unpack(_batch(sc, steps))
    assert cols is not None
    return cols
