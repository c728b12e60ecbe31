"""The run record: write it, read it back, and survive a writer that dies.

Round trips go through :class:`~fleet.core.record.Recorder` and :func:`read_record`, and
also through the ``mcap`` library alone (``make_reader`` + msgpack/json), as a third-party reader
would. The crash tests use real subprocesses killed with SIGKILL or stopped with SIGTERM once they
report, on stdout, that a given number of steps has been flushed.
"""

from __future__ import annotations

import json
import math
import os
import random
import selectors
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from fleet.cli import main as cli_main
from fleet.core.config import Scenario, load_scenario
from fleet.core.control import Command
from fleet.core.errors import BadInputError, RecordError
from fleet.core.record import (
    RAW_PREFIX,
    STEP_REQUIRED,
    TOPIC_CONFIG,
    TOPIC_EVENTS,
    TOPIC_STEP,
    TOPIC_SUMMARY,
    RecordData,
    Recorder,
    read_record,
)
from fleet.sim import run_sim
from fleet.supervisor.monitor import Event, StepCheck

REPO = Path(__file__).resolve().parents[3]
PAPER = REPO / "configs" / "paper.toml"
MAGIC = b"\x89MCAP0\r\n"
FLEET_TOPICS = {TOPIC_CONFIG, TOPIC_STEP, TOPIC_EVENTS, TOPIC_SUMMARY}


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return load_scenario(PAPER)


@pytest.fixture(scope="module")
def paper_record(tmp_path_factory: pytest.TempPathFactory, sc: Scenario) -> Path:
    out = tmp_path_factory.mktemp("paper") / "paper.mcap"
    with Recorder(out, sc, mode="sim", toml_text=PAPER.read_text()) as rec:
        res = run_sim(sc, rec)
        rec.finish({"reason": res.reason})
    return out


def _bits(v: float) -> bytes:
    return struct.pack("<d", v)


def _synthetic_step(rng: random.Random, n: int, pairs: int, obstacles: int) -> dict[str, Any]:
    """Random floats of every kind: random bit patterns (finite or infinite), and edge cases."""
    edge = [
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

    def f() -> float:
        if rng.random() < 0.3:
            return rng.choice(edge)
        while True:
            v: float = struct.unpack("<d", rng.getrandbits(64).to_bytes(8, "little"))[0]
            if not math.isnan(v):
                return v

    return {
        "poses": [(f(), f(), f()) for _ in range(n)],
        "commands": [Command(f(), f(), f(), f(), rng.randrange(32)) for _ in range(n)],
        "heard": [sorted(rng.sample(range(1, n + 1), rng.randrange(n))) for _ in range(n)],
        "check": StepCheck(
            [f() for _ in range(pairs)],
            [f() for _ in range(obstacles)],
            [f() for _ in range(n)],
            [rng.random() < 0.5 for _ in range(6)],
            [],
        ),
    }


def _write_synthetic(
    path: Path, sc: Scenario, count: int, seed: int = 1, **kw: Any
) -> list[dict[str, Any]]:
    rng = random.Random(seed)
    n = len(sc.agents)
    pairs = n * (n - 1) // 2
    obstacles = n * len(sc.obstacles)
    written = []
    with Recorder(path, sc, **kw) as rec:
        for k in range(count):
            s = _synthetic_step(rng, n, pairs, obstacles)
            rec.write_step(
                k,
                k * 0.01,
                s["poses"],
                s["commands"],
                s["heard"],
                s["check"],
                extra={"rtf": 1.5, "late": k % 3},
            )
            written.append(s)
    return written


# ---------------------------------------------------------------- channels and round trips


def test_every_channel_is_present_with_its_schema_and_encoding(paper_record: Path) -> None:
    with open(paper_record, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        header = reader.get_header()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        assert set(topics) >= FLEET_TOPICS
        assert header.profile == "fleet"
        for topic, ch in topics.items():
            assert ch.message_encoding == ("msgpack" if topic == TOPIC_STEP else "json")
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "jsonschema"
            assert json.loads(schema.data)["title"] == schema.name
        assert summary.schemas[topics[TOPIC_STEP].schema_id].name == "fleet.Step"
        counts = summary.statistics.channel_message_counts
        by_topic = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
    assert by_topic[TOPIC_CONFIG] == 1
    assert by_topic[TOPIC_SUMMARY] == 1
    assert by_topic[TOPIC_EVENTS] == 4  # each agent reaches its goal once
    rec = read_record(paper_record)
    assert rec.summary is not None
    assert by_topic[TOPIC_STEP] == len(rec.steps) == rec.summary["steps"] > 1000


def test_mcap_library_alone_reads_a_record(paper_record: Path) -> None:
    """The recipe the README gives: make_reader, then msgpack for /fleet/step, JSON for the rest."""
    decoded: dict[str, list[Any]] = {t: [] for t in FLEET_TOPICS}
    with open(paper_record, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "msgpack":
                obj = msgpack.unpackb(message.data)
            else:
                obj = json.loads(message.data, parse_constant=_no_nan)
            decoded[channel.topic].append((message.log_time, obj))
    ((t0, config),) = decoded[TOPIC_CONFIG]
    assert t0 == 0 and config["mode"] == "sim" and config["layout"]["ids"] == [1, 2, 3, 4]
    assert config["toml"] == PAPER.read_text()
    steps = decoded[TOPIC_STEP]
    assert [s["step"] for _, s in steps] == list(range(len(steps)))
    for log_time, s in steps:
        assert s.keys() >= STEP_REQUIRED
        assert log_time == round(s["t"] * 1e9)
    assert [e["kind"] for _, e in decoded[TOPIC_EVENTS]] == ["goal_reached"] * 4
    ((_, summary),) = decoded[TOPIC_SUMMARY]
    assert summary == {"steps": len(steps), "reason": "all_reached"}


def _no_nan(token: str) -> Any:
    raise AssertionError(f"non-strict JSON constant {token} in a JSON channel")


def test_step_values_round_trip_bit_for_bit(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "synthetic.mcap"
    written = _write_synthetic(path, sc, 300, chunk_size=4096, flush_every=37)
    rec = read_record(path)
    assert rec.complete and len(rec.steps) == 300 and rec.skipped == 0
    for k, (w, r) in enumerate(zip(written, rec.steps, strict=True)):
        assert r["step"] == k and r["t"] == k * 0.01
        assert [_bits(v) for v in r["x"]] == [_bits(p[0]) for p in w["poses"]]
        assert [_bits(v) for v in r["y"]] == [_bits(p[1]) for p in w["poses"]]
        assert [_bits(v) for v in r["theta"]] == [_bits(p[2]) for p in w["poses"]]
        for name, idx in (("u", 0), ("omega", 1), ("V", 2), ("phi", 3)):
            assert [_bits(v) for v in r[name]] == [_bits(c[idx]) for c in w["commands"]]
        assert r["status"] == [c.status for c in w["commands"]]
        assert r["heard"] == w["heard"]
        for name in ("c_agents", "c_obstacles", "c_region"):
            assert [_bits(v) for v in r[name]] == [_bits(v) for v in getattr(w["check"], name)]
        assert r["links"] == w["check"].links
        assert r["rtf"] == 1.5 and r["late"] == k % 3


def test_events_round_trip_as_strict_json(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "events.mcap"
    events = [
        Event(3, 0.03, "violation", (1, 2), "collision", -0.25),
        Event(4, 0.04, "violation", (3,), "obstacle", math.nan, 0),
        Event(5, 0.05, "link_drop", (2, 1), "out of range", math.inf),
    ]
    with Recorder(path, sc) as rec:
        for ev in events:
            rec.write_event(ev)
        rec.finish({"reason": "done", "rtf": math.nan})
    with open(path, "rb") as f:
        for _s, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding == "json":
                json.loads(message.data, parse_constant=_no_nan)  # raises on NaN/Infinity
    got = read_record(path)
    assert [e["kind"] for e in got.events] == ["violation", "violation", "link_drop"]
    assert got.events[0] == events[0].to_json()
    assert got.events[1]["value"] is None and got.events[1]["obstacle"] == 0
    assert got.events[2]["value"] is None
    assert got.summary == {"steps": 0, "reason": "done", "rtf": None}


def test_finish_is_idempotent_and_later_writes_are_ignored(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "twice.mcap"
    rec = Recorder(path, sc)
    check = StepCheck([1.0] * 6, [1.0] * 4, [1.0] * 4, [True] * 6, [])
    cmds = [Command(0.0, 0.0, 0.0, 0.0, 0)] * 4
    rec.write_step(0, 0.0, [(0.0, 0.0, 0.0)] * 4, cmds, [[]] * 4, check)
    rec.finish({"reason": "first"})
    size = path.stat().st_size
    rec.finish({"reason": "second"})
    rec.write_step(1, 0.01, [(0.0, 0.0, 0.0)] * 4, cmds, [[]] * 4, check)
    rec.write_event(Event(1, 0.01, "violation", (1, 2), "late"))
    rec.write_raw("fleet/x", b"\x01")
    rec.flush()
    assert path.stat().st_size == size
    assert path.read_bytes().endswith(MAGIC)
    got = read_record(path)
    assert got.complete and len(got.steps) == 1 and got.events == [] and got.raw_counts == {}
    assert got.summary == {"steps": 1, "reason": "first"}


def test_context_manager_finishes_on_exception(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "boom.mcap"
    with pytest.raises(ZeroDivisionError), Recorder(path, sc, flush_every=10**9) as rec:
        check = StepCheck([1.0] * 6, [1.0] * 4, [1.0] * 4, [True] * 6, [])
        for k in range(5):
            rec.write_step(
                k, k * 0.01, [(k, 0.0, 0.0)] * 4, [Command(1, 0, 0, 0, 0)] * 4, [[]] * 4, check
            )
        _ = 1 / 0
    got = read_record(path)
    assert got.complete  # the unflushed steps were written by finish()
    assert [s["step"] for s in got.steps] == [0, 1, 2, 3, 4]
    assert got.summary == {"steps": 5, "reason": "aborted: ZeroDivisionError"}


def test_context_manager_clean_exit_says_completed(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "clean.mcap"
    with Recorder(path, sc, run_id="r1", clock="lockstep", mode="up"):
        pass
    got = read_record(path)
    assert got.complete and got.summary == {"steps": 0, "reason": "completed"}
    assert got.config["run_id"] == "r1" and got.config["clock"] == "lockstep"
    assert got.config["mode"] == "up"


def test_raw_channels_are_counted_and_kept_byte_exact(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "raw.mcap"
    payloads = {
        "fleet/run/state/1": [msgpack.packb({"seq": k, "x": k / 3}) for k in range(5)],
        "fleet/run/cmd/2": [bytes([k]) * k for k in range(3)],
    }
    with Recorder(path, sc) as rec:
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
        Recorder(tmp_path / "no" / "such" / "dir" / "r.mcap", sc)
    assert isinstance(err.value, BadInputError)
    with pytest.raises(RecordError, match="cannot write"):
        Recorder(tmp_path, sc)  # a directory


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
        w.finish()
    with pytest.raises(RecordError, match="not a fleet record"):
        read_record(foreign)
    broken = tmp_path / "broken-config.mcap"
    with open(broken, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel(TOPIC_CONFIG, "json", 0)
        w.add_message(cid, 0, json.dumps({"version": 1, "mode": "sim"}).encode(), 0)
        w.finish()
    with pytest.raises(RecordError, match="layout"):
        read_record(broken)


def test_a_truncated_record_always_reads_as_a_prefix(tmp_path: Path, sc: Scenario) -> None:
    """Cut a finished record at many offsets: the result is a RecordError (nothing usable yet)
    or the first k steps exactly, k never decreasing with the offset."""
    full = tmp_path / "full.mcap"
    _write_synthetic(full, sc, 120, chunk_size=2048, flush_every=10)
    data = full.read_bytes()
    whole = read_record(full)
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
        k = len(got.steps)
        assert got.summary is None or k == len(whole.steps), size  # a cut in the index
        assert got.steps == whole.steps[:k], size
        assert k >= last_k, size
        last_k = k
    assert errors >= 1  # the file's first bytes hold no config yet
    assert last_k >= 110  # almost everything survives a cut just before the end


def test_a_damaged_chunk_is_skipped_and_the_rest_is_read(tmp_path: Path, sc: Scenario) -> None:
    path = tmp_path / "damaged.mcap"
    _write_synthetic(path, sc, 200, chunk_size=2048, flush_every=10)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 6
    victim = chunks[3]
    data = bytearray(path.read_bytes())
    at = victim.chunk_start_offset + victim.chunk_length // 2
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    got = read_record(path)
    whole_steps = list(range(200))
    got_steps = [s["step"] for s in got.steps]
    assert got.skipped == 1
    assert 0 < len(got_steps) < 200
    assert got_steps[0] == 0 and got_steps[-1] == 199  # before and after the damage
    assert set(got_steps) < set(whole_steps)


# ---------------------------------------------------------------- crash safety (subprocesses)

CHILD = r"""
import signal, sys
from fleet.core.config import load_scenario
from fleet.core.record import Recorder
from fleet.sim import run_sim
from fleet.supervisor.monitor import StepCheck
from fleet.core.control import Command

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
with Rec(out, sc, mode="sim", flush_every=flush_every) as rec:
    if mode == "running":  # write forever; the parent kills it mid-write
        k = 0
        while True:
            rec.write_step(k, k * 0.01, [(k * 1e-3, -k * 1e-3, float(k))] * 4,
                           [Command(1.0, 0.5, 0.25, 0.125, k % 5)] * 4, [[]] * 4,
                           StepCheck([float(k)] * 6, [1.0] * 4, [2.0] * 4, [True] * 6, []))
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
    assert got.steps == reference.steps[:300]
    assert got.config["scenario"] == reference.config["scenario"]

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
        assert s["step"] == k
        assert s["x"] == [k * 1e-3] * 4 and s["theta"] == [float(k)] * 4
        assert s["c_agents"] == [float(k)] * 6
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
    assert got.summary == {"steps": 200, "reason": "aborted: SystemExit"}
    with open(out, "rb") as f:  # the index is whole: a seeking reader opens it
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count >= 202
    cli_main(["report", str(out), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["complete"] is True and rep["reason"] == "aborted: SystemExit"
