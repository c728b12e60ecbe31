"""The live view: ``fleet sim --live``, ``fleet play`` and ``fleet up --live`` serve the
record's Foxglove channels on foxglove-sdk's WebSocket server, as a viewer sees them.

A plain WebSocket client (``websockets``) speaks the ``foxglove.sdk.v1`` subprotocol: it reads
the advertised channels and their schema names, subscribes, and decodes the binary frames
(opcode 1, subscription id, log time, payload) with only the advertised schemas: protobuf
through the FileDescriptorSet, JSON with ``json``. The runs start with port 0 and print the
real URL, which the test reads from their stdout.
"""

from __future__ import annotations

import asyncio
import base64
import json
import re
import signal
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from syshelp import PAPER, Proc, Procs, config_copy, wait_for

from fleet.core.config import load_scenario
from fleet.record import open_recorder
from fleet.record.reader import iter_messages, read_record
from fleet.sim import run_sim

SUBPROTOCOL = "foxglove.sdk.v1"
URL_RE = re.compile(r"live: (ws://127\.0\.0\.1:(\d+))")
WANT = {
    "/fleet/scene": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransforms",
    "/fleet/log": "foxglove.Log",
    "/fleet/plot": "fleet.Plot",
}
#: seconds for a process to print its URL, and for the frames to come
START_S = 60.0
FRAMES_S = 60.0
#: scenes a paced run is watched for (10 Hz: 2 s of sim time)
PACED_SCENES = 21
#: how far the frames' arrival may trail their sending: the first frame seen may have waited
#: in the server or the client (it can only make the wall span look shorter)
PACE_SLACK_S = 1.0


def _decoder(channel: dict[str, Any]) -> Callable[[bytes], Any]:
    """A decoder built from nothing but what the server advertised for the channel."""
    if channel["encoding"] == "json":
        assert channel["schemaEncoding"] == "jsonschema"
        json.loads(channel["schema"])  # the schema itself is JSON
        return json.loads
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))
    return cls.FromString


@dataclass
class Seen:
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)  # topic -> advertised
    frames: dict[str, list[tuple[int, Any]]] = field(default_factory=dict)  # topic -> decoded
    #: topic -> the client's clock (s) when each frame came
    arrived: dict[str, list[float]] = field(default_factory=dict)


async def _watch(url: str, enough: Callable[[Seen], bool], timeout: float) -> Seen:
    """Connect, subscribe to every advertised channel and decode frames until ``enough``."""
    seen = Seen()
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        by_id: dict[int, dict[str, Any]] = {}
        while set(seen.channels) < set(WANT):
            msg = json.loads(await asyncio.wait_for(ws.recv(), deadline - loop.time()))
            if msg["op"] == "advertise":
                for ch in msg["channels"]:
                    by_id[ch["id"]] = ch
                    seen.channels[ch["topic"]] = ch
        # the scene first, on its own: a run that waits for its viewer starts on it
        order = sorted(by_id, key=lambda cid: by_id[cid]["topic"] != "/fleet/scene")
        subs = [{"id": n, "channelId": cid} for n, cid in enumerate(order)]
        for sub in subs[:1], subs[1:]:
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": sub}))
        sub_topic = {s["id"]: by_id[s["channelId"]]["topic"] for s in subs}
        decoders = {t: _decoder(ch) for t, ch in seen.channels.items()}
        while not enough(seen):
            data = await asyncio.wait_for(ws.recv(), deadline - loop.time())
            if isinstance(data, str):
                continue  # status and the like
            op, sub, log_time = struct.unpack_from("<BIQ", data)
            assert op == 1
            topic = sub_topic[sub]
            seen.frames.setdefault(topic, []).append((log_time, decoders[topic](data[13:])))
            seen.arrived.setdefault(topic, []).append(loop.time())
    return seen


def _scenes(n: int) -> Callable[[Seen], bool]:
    return lambda s: (
        len(s.frames.get("/fleet/scene", [])) >= n
        and len(s.frames.get("/tf", [])) >= 2
        and "/fleet/plot" in s.frames
    )


def _url(proc: Proc) -> str:
    def probe() -> str | None:
        m = URL_RE.search(proc.stdout)
        return m.group(1) if m else None

    def dead() -> str | None:
        rc = proc.poll()
        return None if rc is None else f"it exited {rc}\n{proc.output()}"

    return wait_for(f"{proc.name} to print its live URL", probe, START_S, alive=dead)


def _check(seen: Seen, ids: list[int]) -> None:
    """The advertised channels are Foxglove's; the robots move; times never go back."""
    assert {t: ch["schemaName"] for t, ch in seen.channels.items()} == WANT
    scenes = seen.frames["/fleet/scene"]
    times = [t for t, _ in scenes]
    assert times == sorted(times) and len(set(times)) == len(times)
    first, last = scenes[0][1], scenes[-1][1]
    # each robot is drawn in its own frame, robot_<i>, which /tf moves
    frames = {e.id: e.frame_id for e in first.entities if e.id.startswith("robot/")}
    assert frames == {f"robot/{i}": f"robot_{i}" for i in ids}

    def poses(tf: Any) -> dict[str, tuple[float, float]]:
        return {t.child_frame_id: (t.translation.x, t.translation.y) for t in tf.transforms}

    tfs = seen.frames["/tf"]
    assert set(poses(tfs[0][1])) == set(frames.values())
    moved = [f for f, p in poses(tfs[0][1]).items() if poses(tfs[-1][1])[f] != p]
    assert moved, "no robot moved between the first and the last transforms seen"
    assert [e.id for e in first.entities] == [e.id for e in last.entities]
    for _, doc in seen.frames["/fleet/plot"]:
        assert {f"V_{i}" for i in ids} <= set(doc) and all(
            isinstance(v, float | int) for v in doc.values() if v is not None
        )


def _stop(proc: Proc) -> int:
    """SIGTERM (as Ctrl-C): the run ends in order, its record finished."""
    if proc.poll() is None:
        proc.popen.send_signal(signal.SIGTERM)
    return proc.wait(60)


@pytest.mark.timeout(180)
def test_sim_live_serves_the_scene_paced_and_the_robots_move(procs: Procs, tmp_path: Path) -> None:
    out = tmp_path / "live.mcap"
    sim = procs.fleet("fleet sim --live", "sim", PAPER, "--out", out, "--live", "0", "--quiet")
    url = _url(sim)
    assert int(url.rsplit(":", 1)[1]) > 0  # the real port, not 0
    seen = asyncio.run(_watch(url, _scenes(PACED_SCENES), FRAMES_S))
    # paced to real time: sim time never runs ahead of the wall clock (a load can only slow
    # the run down); unpaced, these 2 s of sim time would come in a few milliseconds
    times, arrived = seen.frames["/fleet/scene"], seen.arrived["/fleet/scene"]
    sim_span = (times[-1][0] - times[0][0]) / 1e9
    wall_span = arrived[-1] - arrived[0]
    assert sim_span >= (PACED_SCENES - 1) / 10 - 1e-9, sim_span  # 10 Hz scenes
    assert sim_span <= wall_span + PACE_SLACK_S, (sim_span, wall_span)
    _check(seen, [1, 2, 3, 4])
    rc = _stop(sim)
    assert rc == 130, sim.output()
    assert "Traceback" not in sim.stderr
    rec = read_record(out)
    assert rec.complete and rec.steps  # the record was finished on the way out
    assert not sim.left_over()


@pytest.mark.timeout(180)
def test_play_serves_a_finished_record(
    procs: Procs, tmp_path: Path, sim_record: Callable[[Path], Any]
) -> None:
    rec = sim_record(PAPER)
    play = procs.fleet("fleet play", "play", rec.path, "--live", "0", "--speed", "4")
    url = _url(play)
    seen = asyncio.run(_watch(url, _scenes(8), FRAMES_S))
    _check(seen, rec.ids)
    # what is served is what the record holds, from its start (play waits for the viewer)
    assert seen.frames["/fleet/scene"][0][0] == 0
    steps = {round(s.t * 1e9): s for s in rec.steps}
    for t, tf in seen.frames["/tf"]:
        robot1 = next(x for x in tf.transforms if x.child_frame_id == "robot_1").translation
        assert (robot1.x, robot1.y) == (steps[t].x[0], steps[t].y[0])
    rc = play.wait(120)  # 16 s of sim time at 4x
    assert rc == 0, play.output()
    assert "played" in play.stdout


@pytest.mark.timeout(180)
def test_play_rebuilds_the_scene_of_a_record_without_one(procs: Procs, tmp_path: Path) -> None:
    """A record with no Foxglove channel (as before record version 4) is served all the same:
    its scene is built from its steps, as the Recorder would have written it."""
    sc = load_scenario(PAPER)
    old = tmp_path / "old.mcap"
    with open_recorder(old, sc, scene=False) as rec:
        rec.finish(reason=run_sim(sc, rec).reason)
    topics = {t for t, _ in iter_messages(old)}
    assert not topics & set(WANT)
    play = procs.fleet("fleet play old", "play", old, "--live", "0", "--speed", "10")
    seen = asyncio.run(_watch(_url(play), _scenes(8), FRAMES_S))
    _check(seen, list(sc.ids))
    assert play.wait(120) == 0, play.output()


@pytest.mark.timeout(120)
def test_play_and_sim_live_refuse_bad_input(procs: Procs, tmp_path: Path) -> None:
    bad = tmp_path / "not.mcap"
    bad.write_text("hello")
    p = procs.fleet("fleet play bad", "play", bad, "--live", "0")
    assert p.wait(60) == 2 and "not an MCAP file" in p.stderr and "Traceback" not in p.stderr
    p = procs.fleet("fleet sim bad speed", "sim", PAPER, "--live", "0", "--speed", "-1")
    assert p.wait(60) == 2 and "--speed" in p.stderr
    p = procs.fleet("fleet sim no record", "sim", PAPER, "--live", "0", "--no-record")
    assert p.wait(60) == 2 and "--no-record" in p.stderr and "Traceback" not in p.stderr


@pytest.mark.timeout(120)
def test_a_busy_live_port_is_bad_input_naming_it(procs: Procs, tmp_path: Path) -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = str(busy.getsockname()[1])
        for name, args in (
            ("sim", ["sim", PAPER, "--out", tmp_path / "s.mcap", "--live", port]),
            ("up", ["up", PAPER, "--out", tmp_path / "u.mcap", "--live", port]),
        ):
            p = procs.fleet(f"fleet {name} busy", *args)
            assert p.wait(60) == 2, p.output()
            assert "--live" in p.stderr and port in p.stderr, p.stderr
            assert "Traceback" not in p.stderr


@pytest.mark.timeout(240)
def test_up_live_serves_the_networked_run(procs: Procs, tmp_path: Path, run_id: str) -> None:
    """``fleet up --live 0`` (realtime, so that there is time to watch): the supervisor serves
    the scene it records; the launcher prints the URL once every process is ready."""
    cfg = config_copy(PAPER, tmp_path / "paper-live.toml", run={"horizon": 8.0})
    out = tmp_path / "up.mcap"
    up = procs.fleet(
        "fleet up --live",
        "up",
        cfg,
        "--out",
        out,
        "--run-id",
        run_id,
        "--clock",
        "realtime",
        "--live",
        "0",
        "--quiet",
    )
    url = _url(up)
    seen = asyncio.run(_watch(url, _scenes(8), FRAMES_S))
    _check(seen, [1, 2, 3, 4])
    rc = up.wait(120)
    assert rc in (0, 1), up.output()  # 8 s: the goals may not all be reached
    rec = read_record(out)
    assert rec.complete and rec.config.mode == "up"
    assert not up.left_over(), f"processes left: {up.left_over()}"
