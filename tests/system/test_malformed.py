"""Malformed input on the wire changes nothing and is counted.

While a lockstep ``fleet up configs/paper.toml`` runs, a separate Zenoh peer session of the
test (connected to the world's endpoint, listening on tcp/127.0.0.1:0, multicast off)
publishes garbage bytes, wrong-version maps, wrong field types and wrong message types on the
run's own keys: agent/<i>/pose, agent/<i>/from/<j>, agent/<i>/cmd, world/state (and a little
on world/done and agent/<i>/stats). The run must make the very run ``fleet sim`` makes, and
the record's summary must count what each receiver dropped.

One run serves every test of this module.
"""

from __future__ import annotations

import queue
import secrets
import subprocess
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import pytest
from syshelp import FLEET, PAPER, Proc, Procs, assert_same_run, try_read, wait_for

from fleet.core.config import load_scenario
from fleet.core.record import RecordData
from fleet.core.transport import ZenohOptions, free_tcp_port, open_session
from fleet.core.wire import (
    Cmd,
    Done,
    End,
    Keys,
    Pose,
    Position,
    State,
    Stats,
    WireError,
    decode,
    encode,
)

RUN_DEADLINE_S = 120.0
READY_DEADLINE_S = 60.0

# ---- the garbage ---------------------------------------------------------------------------

BYTES: list[bytes] = [
    b"",  # empty
    b"\xc1",  # the one byte msgpack never uses
    b"not msgpack at all",  # a fixint, then extra data
    bytes(range(256)),
    b"\x92\x01",  # an array cut short
    b"\xdf\xff\xff\xff\xff",  # a map claiming 4 G entries
    msgpack.packb([1, 2, 3]),  # msgpack, not a map
    msgpack.packb("pose"),
    msgpack.packb(None),
]


def _pack(d: dict[str, Any]) -> bytes:
    return bytes(msgpack.packb(d, use_bin_type=True))


def _edit(msg: Any, **changes: Any) -> bytes:
    """``msg`` encoded, then its map edited (a value of None removes the key)."""
    d = msgpack.unpackb(encode(msg), raw=False, strict_map_key=False)
    for k, v in changes.items():
        if v is None:
            d.pop(k, None)
        else:
            d[k] = v
    return _pack(d)


def _versions(msg: Any) -> list[bytes]:
    """``msg`` as it would be valid, but with a wrong or missing wire version."""
    return [_edit(msg, v=2), _edit(msg, v=0), _edit(msg, v="1"), _edit(msg, v=None)]


def pose_garbage(i: int) -> list[bytes]:
    p = Pose(3, 0.03, 1.0, 2.0, 0.5, ())
    return [
        *BYTES,
        *_versions(p),
        *_versions(End(3, "all_reached")),  # an End of the wrong version must not end agent i
        _edit(p, k="3"),
        _edit(p, k=True),
        _edit(p, k=3.0),
        _edit(p, x=None),
        _edit(p, x="1"),
        _edit(p, n=[1, "2"]),
        _edit(p, n="all"),
        _edit(p, ty="Pose"),
        _edit(p, ty=None),
        encode(Position(3, 0.03, i, 1.0, 2.0)),  # the wrong message types for this key
        encode(Cmd(3, i, 0.1, 0.2, 0.3, 0.4, 0, ())),
        encode(Stats(i, 3, {}, 0)),
        encode(Done(3, "horizon", 0, 0, 1.0)),
        _pack({"v": 1, "ty": "nope", "k": 3}),
    ]


def from_garbage(i: int, j: int) -> list[bytes]:
    q = Position(3, 0.03, j, 1.0, 2.0)
    return [
        *BYTES,
        *_versions(q),
        _edit(q, id=str(j)),
        _edit(q, id=99),
        _edit(q, id=i),
        _edit(q, x="far"),
        _edit(q, k=[3]),
        _edit(q, t=None),
        encode(Pose(3, 0.03, 1.0, 2.0, 0.5, (j,))),  # the wrong message types for this key
        encode(End(3, "all_reached")),
        encode(Cmd(3, j, 0.1, 0.2, 0.3, 0.4, 0, ())),
    ]


def cmd_garbage(i: int) -> list[bytes]:
    c = Cmd(3, i, 0.1, 0.2, 0.3, 0.4, 0, ())
    return [
        *BYTES,
        *_versions(c),
        _edit(c, u="fast"),
        _edit(c, w=None),
        _edit(c, h="all"),
        _edit(c, h=[1.5]),
        _edit(c, st=1.5),
        _edit(c, id=True),
        _edit(c, k="3"),
        _edit(c, u=float("nan")),
        _edit(c, w=float("inf")),
        _edit(c, V=float("-inf")),
        _edit(c, id=99),  # no such agent
        encode(Pose(3, 0.03, 1.0, 2.0, 0.5, ())),  # the wrong message types for this key
        encode(Position(3, 0.03, i, 1.0, 2.0)),
        encode(End(3, "horizon")),
    ]


def state_garbage(n: int) -> list[bytes]:
    z = tuple(0.0 for _ in range(n))
    s = State(
        10**6,
        1e4,
        z,
        z,
        z,
        z,
        z,
        z,
        z,
        tuple(0 for _ in range(n)),
        tuple(() for _ in range(n)),
        (),
        (),
        1.0,
        0,
    )
    short = State(
        10**6,
        1e4,
        z[:-1],
        z[:-1],
        z[:-1],
        z[:-1],
        z[:-1],
        z[:-1],
        z[:-1],
        tuple(0 for _ in range(n - 1)),
        tuple(() for _ in range(n - 1)),
        (),
        (),
        1.0,
        0,
    )
    return [
        *BYTES,
        *_versions(s),  # a far-future step: accepted, it would corrupt the record
        encode(short),  # the wrong number of agents
        _edit(s, y=[0.0]),
        _edit(s, h=[]),
        _edit(s, st=[0.5] * n),
        _edit(s, k=None),
        _edit(s, x=["0"] * n),
        _edit(s, rtf="fast"),
        encode(Cmd(3, 1, 0.1, 0.2, 0.3, 0.4, 0, ())),  # the wrong message types for this key
        encode(Pose(3, 0.03, 1.0, 2.0, 0.5, ())),
        encode(Done(3, "horizon", 0, 0, 1.0)),
    ]


def done_garbage() -> list[bytes]:
    d = Done(5, "all_reached", 0, 0, 1.0)
    return [
        b"\xc1",
        *_versions(d),
        _edit(d, k="5"),
        encode(State(5, 0.05, (), (), (), (), (), (), (), (), (), (), (), 1.0, 0)),
    ]


def stats_garbage(i: int) -> list[bytes]:
    st = Stats(i, 10, {1: 10}, 0)
    return [
        b"\xc1",
        *_versions(st),
        _edit(st, recv={"1": 10}),
        _edit(st, recv=[1]),
        encode(Pose(3, 0.03, 1.0, 2.0, 0.5, ())),
    ]


def test_every_piece_of_garbage_is_refused_by_the_decoder() -> None:
    """Sanity of the test itself: each payload we send is one decode() refuses, or one the
    receiver must refuse for its key (wrong type, wrong id)."""
    for payload in [*BYTES, *pose_garbage(2)[len(BYTES) : len(BYTES) + 8]]:
        with pytest.raises(WireError):
            decode(payload)


# ---- the run -------------------------------------------------------------------------------


@dataclass
class GarbageRun:
    rc: int
    proc: Proc
    record: RecordData | None
    run_id: str
    sent: dict[str, int] = field(default_factory=dict)  # receiver -> garbage sent to it
    spoofed: int = 0  # well-formed commands for agent 1 sent on agent 3's key


def _wait(
    q: queue.SimpleQueue[Any],
    what: str,
    until: Callable[[Any], bool],
    deadline_s: float,
    proc: Proc,
) -> None:
    wait_for(
        what,
        lambda: _drain_until(q, until),
        deadline_s,
        interval=0.02,
        alive=lambda: (
            None
            if proc.popen.poll() is None
            else f"fleet up exited {proc.popen.returncode}\n{proc.output()}"
        ),
    )


def _drain_until(q: queue.SimpleQueue[Any], until: Callable[[Any], bool]) -> bool:
    while True:
        try:
            item = q.get_nowait()
        except queue.Empty:
            return False
        if until(item):
            return True


@pytest.fixture(scope="module")
def garbage_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[GarbageRun]:
    import zenoh

    tmp = tmp_path_factory.mktemp("garbage")
    procs = Procs(tmp / "procs")
    run_id = f"t-garbage-{secrets.token_hex(3)}"
    keys = Keys(run_id)
    sc = load_scenario(PAPER)
    port = free_tcp_port()
    out = tmp / "garbage.mcap"
    try:
        up = procs.fleet(
            "fleet up",
            "up",
            PAPER,
            "--out",
            out,
            "--run-id",
            run_id,
            "--port",
            str(port),
            "--logs",
            tmp / "logs",
            "--quiet",
        )
        opts = ZenohOptions(
            connect=(f"tcp/127.0.0.1:{port}",), listen=("tcp/127.0.0.1:0",), mode="peer"
        )
        sent: dict[str, int] = {}
        spoofed = 0
        with open_session(opts) as s:
            alive: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
            states: queue.SimpleQueue[int] = queue.SimpleQueue()
            # callbacks only enqueue
            liv = s.liveliness().declare_subscriber(
                keys.alive_all,
                lambda smp: alive.put((str(smp.kind), str(smp.key_expr))),
                history=True,
            )
            want = {keys.alive_world, keys.alive_supervisor} | {keys.alive_agent(i) for i in sc.ids}
            seen: set[str] = set()

            def all_alive(item: tuple[str, str]) -> bool:
                if "PUT" in item[0]:
                    seen.add(item[1])
                return want <= seen

            _wait(alive, "every process's liveliness token", all_alive, READY_DEADLINE_S, up)
            # a direct link to every process of the run (peers do not forward for each other):
            # world, supervisor, the agents and the launcher's own session
            wait_for(
                "links to every process of the run",
                lambda: len(s.info.peers_zid()) >= len(sc.ids) + 3,
                READY_DEADLINE_S,
                alive=lambda: (
                    None
                    if up.popen.poll() is None
                    else f"fleet up exited {up.popen.returncode}\n{up.output()}"
                ),
            )
            sub = s.declare_subscriber(keys.state, lambda smp: states.put(1))
            # the world's loop is running once a state is out: now it counts what it drops
            _wait(states, "the first world/state", lambda _: True, READY_DEADLINE_S, up)
            sub.undeclare()
            liv.undeclare()

            block = zenoh.CongestionControl.BLOCK

            def send(receiver: str, key: str, payloads: list[bytes]) -> None:
                for p in payloads:
                    s.put(key, p, congestion_control=block)
                sent[receiver] = sent.get(receiver, 0) + len(payloads)

            send("agent 2", keys.pose(2), pose_garbage(2))
            send("agent 2", keys.heard_from(2, 1), from_garbage(2, 1))
            send("agent 4", keys.pose(4), pose_garbage(4))
            send("agent 4", keys.heard_from(4, 3), from_garbage(4, 3))
            send("world", keys.cmd(1), cmd_garbage(1))
            send("world", keys.cmd(3), cmd_garbage(3))
            send("supervisor", keys.state, state_garbage(len(sc.ids)))
            send("supervisor", keys.done, done_garbage())
            send("supervisor", keys.stats(2), stats_garbage(2))
            # well-formed, but for agent 1 on agent 3's key, for a step long past
            s.put(
                keys.cmd(3), encode(Cmd(0, 1, 0.1, 0.2, 0.3, 0.4, 0, ())), congestion_control=block
            )
            spoofed += 1
        rc = up.wait(RUN_DEADLINE_S)
        yield GarbageRun(rc, up, try_read(out), run_id, sent, spoofed)
    finally:
        procs.cleanup()


def _summary(run: GarbageRun) -> dict[str, Any]:
    assert run.record is not None, run.proc.output()
    assert run.record.summary is not None, "the record has no summary"
    return run.record.summary


@pytest.mark.timeout(240)
def test_garbage_changes_nothing(
    garbage_run: GarbageRun, sim_record: Callable[[Path], RecordData]
) -> None:
    assert garbage_run.rc == 0, f"fleet up exited {garbage_run.rc}\n{garbage_run.proc.output()}"
    rec = garbage_run.record
    assert rec is not None and rec.complete
    assert _summary(garbage_run)["reason"] == "all_reached"
    assert_same_run(rec, sim_record(PAPER))
    rep = subprocess.run(
        [*FLEET, "report", str(rec.path)], capture_output=True, text=True, timeout=60, check=False
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr


@pytest.mark.timeout(240)
def test_garbage_is_counted_where_it_was_sent(garbage_run: GarbageRun) -> None:
    bad = _summary(garbage_run)["malformed"]
    assert bad["supervisor"] > 0, bad
    assert bad["world"] is not None and bad["world"] > 0, bad
    assert bad["agents"].get("2", 0) > 0, bad
    assert bad["agents"].get("4", 0) > 0, bad
    # agents that got no garbage counted none
    assert bad["agents"].get("1") == 0 and bad["agents"].get("3") == 0, bad


@pytest.mark.timeout(240)
def test_garbage_counts_are_exact(garbage_run: GarbageRun) -> None:
    """Every message sent is dropped and counted once by the one receiver it was sent to."""
    bad = _summary(garbage_run)["malformed"]
    sent = garbage_run.sent
    assert bad["supervisor"] == sent["supervisor"], (bad, sent)
    assert bad["agents"].get("2") == sent["agent 2"], (bad, sent)
    assert bad["agents"].get("4") == sent["agent 4"], (bad, sent)
    assert bad["world"] >= sent["world"], (bad, sent)
    # agent 2's count of positions received from 1 holds only the real ones
    rec = garbage_run.record
    assert rec is not None
    assert _summary(garbage_run)["received"]["2"] == {"1": len(rec.steps)}


@pytest.mark.timeout(240)
def test_command_on_another_agents_key_is_malformed(garbage_run: GarbageRun) -> None:
    """A command claiming to be agent 1's on agent 3's key (agent/3/cmd) is not agent 1's
    command: the world must drop it as malformed (an ACL on keys is what keeps agents from
    speaking for each other), not take it as agent 1's, late or not."""
    summary = _summary(garbage_run)
    assert summary["late"] == 0, (
        f"the world took the spoofed command as a late command of agent 1 "
        f"(late = {summary['late']})"
    )
    assert summary["malformed"]["world"] == garbage_run.sent["world"] + garbage_run.spoofed, (
        summary["malformed"],
        garbage_run.sent,
    )
