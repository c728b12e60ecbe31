"""Malformed and forged input on the wire changes nothing, and each receiver counts what it drops.

Three lockstep runs of configs/paper.toml, each of real processes on real Zenoh on 127.0.0.1 in
``fleet up``'s star (the world is a router, every other process a client of it). The test joins
each run with two client sessions of its own (a :class:`Tap`): ``tx`` sends, ``rx`` listens.

garbage run  ``fleet up``. Garbage bytes and wrongly typed or wrongly valued messages go to
             every receiver's keys: agent 2's and 4's ``obs``, the world's ``cmd`` keys, the
             supervisor's ``world/state``, ``world/done`` and ``agent/<i>/stats``; and commands
             that are well formed but come on another agent's key. The record must be the very
             run ``fleet sim`` makes, and each receiver must have counted exactly what it got.
forged run   the same processes, started by hand with the argv ``fleet up`` gives them, agent 4
             last: until agent 4 is up the world cannot take step 0, so states forged for step
             0 provably reach the supervisor before the real one. Well-formed states that are
             not the run's next step (step 0 at the wrong time, a step ahead, wrong array
             lengths, unknown agents; mid-run, a repeated step and a far-future one) must all
             be refused and counted, the record unchanged.
agents run   ``fleet up``. A far-future observation for agent 2, a replayed one for agent 3
             and a Stats for agent 1 on agent 3's key must change nothing.

Ordering, not sleeping, says when a message has arrived. The router passes on what one session
sends in order, so once ``rx`` receives a marker that ``tx`` sent last, the router has queued
everything ``tx`` sent before it for its receivers (:meth:`Tap.sync`). If ``rx`` had seen step
``m`` by then, the world's observations of step ``m + 2`` were published after that, so by the
world's state of step ``m + 2`` every agent has read what was sent to it (:meth:`Tap.delivered`).
"""

from __future__ import annotations

import itertools
import math
import os
import queue
import secrets
import signal
import subprocess
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import msgspec
import pytest
from syshelp import FLEET, PAPER, Proc, Procs, assert_same_run, raw_topic, try_read

from fleet.core.config import load_scenario
from fleet.core.control import Command
from fleet.core.errors import WireError
from fleet.core.geometry import RangeFilter
from fleet.core.wire import (
    WIRE_VERSION,
    Ack,
    Cmd,
    Codec,
    Done,
    End,
    Event,
    Finished,
    Keys,
    Nbr,
    Obs,
    Progress,
    State,
    Stats,
    decode,
    encode,
)
from fleet.net.session import ZenohOptions, free_tcp_port, open_session
from fleet.record.reader import RecordData

RUN_DEADLINE_S = 120.0
READY_DEADLINE_S = 60.0
FAR = 10**6  # steps ahead of a far-future message: beyond any run's horizon
SC = load_scenario(PAPER)
DT = SC.run.dt
N = len(SC.ids)
LINKS = len(RangeFilter.for_scenario(SC).pairs)
STATE: Codec[State] = Codec(State)
DONE: Codec[Done] = Codec(Done)

# ---- the garbage ---------------------------------------------------------------------------

BYTES: list[bytes] = [
    b"",  # empty
    b"\xc1",  # the one byte msgpack never uses
    b"not msgpack at all",  # a fixint, then extra data
    bytes(range(256)),
    b"\x92\x01",  # an array cut short
    b"\xdf\xff\xff\xff\xff",  # a map claiming 4 G entries
    msgpack.packb([1, 2, 3]),  # msgpack, not a map
    msgpack.packb("obs"),
    msgpack.packb(None),
    msgpack.packb({}),
]


def _pack(d: dict[str, Any]) -> bytes:
    return bytes(msgpack.packb(d, use_bin_type=True))


def _edit(msg: msgspec.Struct, **changes: Any) -> bytes:
    """``msg`` encoded, then its map edited (the value ``...`` removes the entry)."""
    d = msgpack.unpackb(encode(msg), raw=False, strict_map_key=False)
    for k, v in changes.items():
        if v is ...:
            d.pop(k, None)
        else:
            d[k] = v
    return _pack(d)


def _versions(msg: msgspec.Struct) -> list[bytes]:
    """``msg`` as it would be valid, but of another wire version. (A map with no ``v`` at all is
    taken as this version: it is not garbage, so it is not sent.)"""
    return [
        _edit(msg, v=v) for v in (WIRE_VERSION - 1, WIRE_VERSION + 1, str(WIRE_VERSION), True, 2.5)
    ]


def _others(*skip: type[msgspec.Struct]) -> list[bytes]:
    """One well-formed message of every wire type but ``skip``: the wrong types for a key."""
    c = Command(0.1, 0.2, 0.3, 0.4, 0)
    every: list[msgspec.Struct] = [
        Obs(k=3, t=0.03, x=1.0, y=2.0, theta=0.5, nbrs=[]),
        End(k=3, reason="all_reached"),
        Cmd(k=3, id=1, cmd=c, heard=[]),
        _state(k=FAR),
        Done(k=3, reason="horizon", malformed=0, late=0, wall_s=1.0),
        Stats(id=1, steps=3, received={}, malformed=0),
        Ack(k=3),
        Progress(k=3, steps=10, t=0.03, rtf=1.0, events={}),
        Event(step=3, t=0.03, kind="goal_reached", agents=[1]),
        Finished(path="x.mcap", steps=3, last_k=3, world_k=3, reason="horizon"),
    ]
    return [encode(m) for m in every if not isinstance(m, skip)]


def _state(k: int, **over: Any) -> State:
    """A well-formed state of this scenario's shape for step ``k``; the poses are not the real
    ones (the starts moved 1 m), so a state of these taken for the truth changes the record."""
    fields: dict[str, Any] = {
        "k": k,
        "t": k * DT,
        "x": [a.start[0] + 1.0 for a in SC.agents],
        "y": [a.start[1] + 1.0 for a in SC.agents],
        "theta": [0.0] * N,
        "cmd": [Command(1.0, 1.0, 1.0, 0.0, 0)] * N,
        "heard": [[] for _ in range(N)],
        "links": [True] * LINKS,
        "stopped": [],
        "dead": [],
        "rtf": 1.0,
        "late": 0,
    }
    fields.update(over)
    return State(**fields)


def obs_garbage(i: int, unheard: int) -> list[bytes]:
    """For agent i's obs key; ``unheard`` is an agent i's radio never delivers."""
    o = Obs(k=3, t=0.03, x=1.0, y=2.0, theta=0.5, nbrs=[])
    return [
        *BYTES,
        *_versions(o),
        *_versions(End(k=3, reason="all_reached")),  # an End of another version ends nothing
        _edit(o, k="3"),
        _edit(o, k=True),
        _edit(o, k=3.0),
        _edit(o, k=-1),
        _edit(o, x=...),
        _edit(o, x="1"),
        _edit(o, x=math.nan),
        _edit(o, theta=math.inf),
        _edit(o, t=-math.inf),
        _edit(o, t=-0.5),
        _edit(o, nbrs=[[unheard, 0.0, 0.0]]),  # a neighbour of 3 fields
        _edit(o, nbrs=[[unheard, math.nan, 0.0, 0.0]]),
        _edit(o, nbrs=[[True, 0.0, 0.0, 0.0]]),
        _edit(o, nbrs="all"),
        _edit(o, ty="Obs"),
        _edit(o, ty=...),
        _edit(End(k=3, reason="horizon"), reason=None),
        # well formed, but naming a neighbour this agent's radio cannot hear
        encode(Obs(k=3, t=0.03, x=1.0, y=2.0, theta=0.5, nbrs=[Nbr(unheard, 0.0, 0.0, 0.0)])),
        *_others(Obs, End),
    ]


def cmd_garbage(i: int) -> list[bytes]:
    """For the world, on agent i's cmd key."""
    c = Cmd(k=3, id=i, cmd=Command(0.1, 0.2, 0.3, 0.4, 0), heard=[])
    return [
        *BYTES,
        *_versions(c),
        _edit(c, k="3"),
        _edit(c, k=-1),
        _edit(c, id=True),
        _edit(c, id=-1),
        _edit(c, id=str(i)),
        _edit(c, cmd=[0.1, 0.2, 0.3, 0.4]),  # a command of 4
        _edit(c, cmd=[0.1, 0.2, 0.3, 0.4, 0, 0]),  # and of 6
        _edit(c, cmd=[math.nan, 0.2, 0.3, 0.4, 0]),
        _edit(c, cmd=[0.1, math.inf, 0.3, 0.4, 0]),
        _edit(c, cmd=[0.1, 0.2, -math.inf, 0.4, 0]),
        _edit(c, cmd=[0.1, 0.2, 0.3, math.nan, 0]),
        _edit(c, cmd=[0.1, 0.2, 0.3, 0.4, 0.5]),  # a float status
        _edit(c, cmd=["fast", 0.2, 0.3, 0.4, 0]),
        _edit(c, cmd=...),
        _edit(c, cmd=..., u=0.1, w=0.2, V=0.3, phi=0.4, st=0),  # the old flat command
        _edit(c, heard="all"),
        _edit(c, heard=[1.5]),
        _edit(c, heard=[-1]),
        _edit(c, ty="command"),
        *_others(Cmd),
    ]


def state_garbage() -> list[bytes]:
    s = _state(k=FAR)
    return [
        *BYTES,
        *_versions(s),
        _edit(s, k=-1),
        _edit(s, k="5"),
        _edit(s, t=-1.0),
        _edit(s, x=["0"] * N),
        _edit(s, y=None),
        _edit(s, cmd=[[0.0, 0.0, 0.0, 0.0]] * N),
        _edit(s, heard=[[-1]] * N),
        _edit(s, links=[1] * LINKS),
        _edit(s, stopped="all"),
        _edit(s, rtf="fast"),
        _edit(s, ty="step"),
        *_others(State),
    ]


def done_garbage() -> list[bytes]:
    d = Done(k=5, reason="all_reached", malformed=0, late=0, wall_s=1.0)
    return [
        *BYTES[:3],
        *_versions(d),
        _edit(d, k="5"),
        _edit(d, malformed=-1),
        _edit(d, wall_s=math.nan),
        _edit(d, reason=None),
        _edit(d, late=True),
        *_others(Done),
    ]


def stats_garbage(i: int) -> list[bytes]:
    st = Stats(id=i, steps=10, received={1: 10}, malformed=0)
    return [
        *BYTES[:3],
        *_versions(st),
        _edit(st, received={"1": 10}),
        _edit(st, received=[1]),
        _edit(st, id=True),
        _edit(st, steps=-1),
        _edit(st, malformed="0"),
        encode(Stats(id=99, steps=10, received={}, malformed=0)),  # no such agent
        *_others(Stats),
    ]


def _refused(codec: Codec[Any], payload: bytes, why: Callable[[Any], bool] | None = None) -> bool:
    """Does the receiver with this codec drop the payload: undecodable, or (``why``) well formed
    but refused for what it says?"""
    try:
        msg = codec.decode(payload)
    except WireError:
        return True
    return why is not None and why(msg)


def test_every_piece_of_garbage_is_refused_by_its_receivers_decoder() -> None:
    """Sanity of the test itself: the receiver drops each payload the garbage run sends it."""
    agent: Codec[Obs | End] = Codec(Obs | End)
    for i, j in {2: 3, 4: 4}.items():
        hears = set(SC.hears(i))

        def names_unheard(m: Any, hears: set[int] = hears) -> bool:
            return isinstance(m, Obs) and any(n.id not in hears for n in m.nbrs)

        for p in obs_garbage(i, unheard=j):
            assert _refused(agent, p, names_unheard), msgpack.unpackb(p)
    for i in (1, 3, 99):
        for p in cmd_garbage(i):
            assert _refused(Codec(Cmd), p), msgpack.unpackb(p)
    for p in state_garbage():
        assert _refused(STATE, p, lambda m: m.k >= FAR), msgpack.unpackb(p)
    for p in done_garbage():
        assert _refused(DONE, p), msgpack.unpackb(p)
    for i in (2, 99):
        for p in stats_garbage(i):
            assert _refused(Codec(Stats), p, lambda m: m.id not in SC.ids), msgpack.unpackb(p)
    for p in BYTES:
        with pytest.raises(WireError):
            decode(p)


# ---- the test's own sessions ---------------------------------------------------------------


class Tap:
    """The test's two client sessions on the run's router: ``tx`` sends, ``rx`` listens.

    Zenoh callbacks only enqueue; the test thread reads the queue with deadlines. ``rx`` follows
    the liveliness tokens, the world's states (not those ``tx`` sent: they are told apart by
    their bytes) and its Done.
    """

    def __init__(self, endpoint: str, keys: Keys, procs: list[Proc]) -> None:
        self.keys = keys
        self.procs = procs
        opts = ZenohOptions(connect=(endpoint,), mode="client")
        self.q: queue.Queue[tuple[str, Any]] = queue.Queue()
        self.tokens: set[str] = set()
        self.last: State | None = None  # the world's latest state
        self.stopped: dict[int, list[int]] = {}  # step -> agents the world stopped in it
        self.done = False
        self.ours: set[bytes] = set()  # what tx sent on world/state and world/done
        self.markers: dict[bytes, int] = {}  # marker -> the world's step when it came
        self._marker_key = f"fleet-test/{keys.run_id}/marker"
        self._n = itertools.count()
        self.tx = open_session(opts)
        self.rx = open_session(opts)
        put = self.q.put
        self._subs = [
            self.rx.declare_subscriber(keys.state, lambda s: put(("state", s.payload.to_bytes()))),
            self.rx.declare_subscriber(keys.done, lambda s: put(("done", s.payload.to_bytes()))),
            self.rx.declare_subscriber(
                self._marker_key, lambda s: put(("marker", s.payload.to_bytes()))
            ),
            self.rx.liveliness().declare_subscriber(
                keys.alive_all,
                lambda s: put(("alive", ("PUT" in str(s.kind), str(s.key_expr)))),
                history=True,
            ),
        ]

    def close(self) -> None:
        for s in (self.tx, self.rx):
            s.close()

    @property
    def k(self) -> int:
        return -1 if self.last is None else self.last.k

    def _apply(self, kind: str, data: Any) -> None:
        if kind == "alive":
            up, key = data
            (self.tokens.add if up else self.tokens.discard)(key)
        elif kind == "marker":
            self.markers[data] = self.k
        elif data in self.ours:
            return
        elif kind == "state":
            st = STATE.decode(data)
            self.last = st
            self.stopped[st.k] = list(st.stopped)
        elif kind == "done":
            self.done = True

    def _why_not(self) -> str | None:
        for p in self.procs:
            rc = p.popen.poll()
            if rc is not None:
                return f"{p.name} exited {rc}\n{p.output()}"
        return None

    def _wait(self, what: str, cond: Callable[[], bool], timeout: float) -> bool:
        """Read what ``rx`` gets until ``cond()`` holds (True) or ``timeout`` passes (False);
        fail at once when a process of the run has exited."""
        deadline = time.monotonic() + timeout
        while not cond():
            why = self._why_not()
            if why:
                raise AssertionError(f"gave up waiting for {what}: {why}")
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                self._apply(*self.q.get(timeout=min(left, 0.25)))
            except queue.Empty:
                continue
        return True

    def until(self, what: str, cond: Callable[[], bool], timeout: float) -> None:
        if not self._wait(what, cond, timeout):
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")

    def ready(self, want: set[str]) -> None:
        """Every token in ``want`` is up, and the router routes tx's markers to rx."""
        self.until(f"the tokens {sorted(want)}", lambda: want <= self.tokens, READY_DEADLINE_S)
        # a marker proves something only once the router knows rx's subscription to it: send
        # probes until one comes back
        probe = b"probe"
        deadline = time.monotonic() + READY_DEADLINE_S
        while True:
            self.tx.put(self._marker_key, probe)
            if self._wait("a probe", lambda: probe in self.markers, 0.2):
                return
            assert time.monotonic() < deadline, "the test's own probes never came back"

    def send(self, key: str, payloads: list[bytes]) -> int:
        import zenoh

        for p in payloads:
            if key in (self.keys.state, self.keys.done):
                self.ours.add(p)
            self.tx.put(key, p, congestion_control=zenoh.CongestionControl.BLOCK)
        return len(payloads)

    def sync(self) -> int:
        """Return once the router has queued, for its receivers, everything tx sent before;
        the world's step ``rx`` had seen by then."""
        token = f"sync-{next(self._n)}".encode()
        self.tx.put(self._marker_key, token)
        self.until("the test's marker", lambda: token in self.markers, READY_DEADLINE_S)
        return self.markers[token]

    def delivered(self) -> int:
        """Return once every process of the run has read everything tx sent before (see the
        module docstring); the world's step by then."""
        m = self.sync()
        self.until(
            f"the world's step {m + 2}",
            lambda: self.k >= m + 2 or self.done,
            RUN_DEADLINE_S,
        )
        assert self.k >= m + 2, f"the run ended at step {self.k}, before what it was sent arrived"
        return self.k


def _client(endpoint: str) -> list[str]:
    return ["--mode", "client", "--connect", endpoint]


def _all_tokens(keys: Keys, ids: Iterable[int]) -> set[str]:
    return {keys.alive_world, keys.alive_supervisor} | {keys.alive_agent(i) for i in ids}


@dataclass
class Run:
    rc: int
    procs: list[Proc]
    record: RecordData | None
    run_id: str
    sent: dict[str, int] = field(default_factory=dict)  # receiver -> what was sent to it
    notes: dict[str, Any] = field(default_factory=dict)

    def output(self) -> str:
        return "\n".join(p.output() for p in self.procs)

    @property
    def rec(self) -> RecordData:
        assert self.record is not None, self.output()
        assert self.record.summary is not None, "the record has no summary\n" + self.output()
        return self.record

    @property
    def malformed(self) -> dict[str, Any]:
        m = self.rec.summary.malformed if self.rec.summary else None
        assert m is not None
        return m


def _up(procs: Procs, tmp: Path, run_id: str, port: int) -> Proc:
    return procs.fleet(
        "fleet up",
        "up",
        PAPER,
        "--out",
        tmp / "run.mcap",
        "--run-id",
        run_id,
        "--port",
        str(port),
        "--logs",
        tmp / "logs",
        "--quiet",
    )


# ---- the garbage run -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def garbage_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    tmp = tmp_path_factory.mktemp("garbage")
    procs = Procs(tmp / "procs")
    run_id = f"t-garbage-{secrets.token_hex(3)}"
    keys = Keys(run_id)
    port = free_tcp_port()
    try:
        up = _up(procs, tmp, run_id, port)
        tap = Tap(f"tcp/127.0.0.1:{port}", keys, [up])
        sent: dict[str, int] = {}
        try:
            tap.ready(_all_tokens(keys, SC.ids))
            # every receiver is in its loop once the world has published a state
            tap.until("the first world/state", lambda: tap.k >= 0, READY_DEADLINE_S)

            def send(receiver: str, key: str, payloads: list[bytes]) -> None:
                sent[receiver] = sent.get(receiver, 0) + tap.send(key, payloads)

            send("agent 2", keys.obs(2), obs_garbage(2, unheard=3))
            send("agent 4", keys.obs(4), obs_garbage(4, unheard=4))
            send("world", keys.cmd(1), cmd_garbage(1))
            send("world", keys.cmd(3), cmd_garbage(3))
            send("supervisor", keys.state, state_garbage())
            send("supervisor", keys.done, done_garbage())
            send("supervisor", keys.stats(2), stats_garbage(2))
            send("supervisor", keys.stats(99), stats_garbage(99)[:4])
            # well formed, but not the sender's own key: agent 1's command on agent 3's key
            # for a step long past (taken as agent 1's, it would count as late), agent 3's on
            # agent 1's key for the step now under way, and one from an agent that does not
            # exist
            now = tap.k + 1
            spoofs = [
                (keys.cmd(3), Cmd(k=0, id=1, cmd=Command(9.0, 9.0, 9.0, 9.0, 0), heard=[])),
                (keys.cmd(1), Cmd(k=now, id=3, cmd=Command(9.0, 9.0, 9.0, 9.0, 0), heard=[1])),
                (keys.cmd(99), Cmd(k=now, id=99, cmd=Command(0.0, 0.0, 0.0, 0.0, 0), heard=[])),
            ]
            for key, c in spoofs:
                send("spoofed", key, [encode(c)])
            tap.delivered()
        finally:
            tap.close()
        rc = up.wait(RUN_DEADLINE_S)
        yield Run(rc, [up], try_read(tmp / "run.mcap"), run_id, sent)
    finally:
        procs.cleanup()


@pytest.mark.timeout(240)
def test_garbage_changes_nothing(
    garbage_run: Run, sim_record: Callable[[Path], RecordData]
) -> None:
    assert garbage_run.rc == 0, f"fleet up exited {garbage_run.rc}\n{garbage_run.output()}"
    rec = garbage_run.rec
    assert rec.complete
    assert rec.summary is not None and rec.summary.reason == "all_reached"
    assert rec.summary.late == 0
    assert_same_run(rec, sim_record(PAPER))
    rep = subprocess.run(
        [*FLEET, "report", str(rec.path)], capture_output=True, text=True, timeout=60, check=False
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr


@pytest.mark.timeout(240)
def test_garbage_is_counted_exactly_where_it_was_sent(garbage_run: Run) -> None:
    """Each message sent is dropped and counted once, by the one receiver it was sent to."""
    bad, sent = garbage_run.malformed, garbage_run.sent
    assert bad["supervisor"] == sent["supervisor"], (bad, sent)
    assert bad["agents"] == {"1": 0, "2": sent["agent 2"], "3": 0, "4": sent["agent 4"]}, (
        bad,
        sent,
    )
    assert bad["world"] == sent["world"] + sent["spoofed"], (bad, sent)


@pytest.mark.timeout(240)
def test_garbage_does_not_count_as_positions_received(garbage_run: Run) -> None:
    rec = garbage_run.rec
    assert rec.summary is not None and rec.summary.received is not None
    steps = len(rec.steps)  # one observation per step, each with every neighbour in range
    want = {str(i): {str(j): steps for j in SC.hears(i)} for i in SC.ids}
    assert rec.summary.received == want


@pytest.mark.timeout(240)
def test_a_command_on_another_agents_key_is_malformed(garbage_run: Run) -> None:
    """The key, not the payload, says who sent a command: the world must count a command for
    agent 1 on agent 3's key as malformed, not take it as agent 1's, late or not."""
    rec = garbage_run.rec
    assert rec.summary is not None
    assert rec.summary.late == 0, f"a spoofed command was taken as late ({rec.summary.late})"
    bad = garbage_run.malformed["world"]
    assert bad == garbage_run.sent["world"] + garbage_run.sent["spoofed"], bad
    # nothing of the spoofed commands (9.0 everywhere) reached the record
    assert all(c.u != 9.0 for s in rec.steps for c in s.cmd)


# ---- the forged run: states that are well formed but not the run's next step ----------------


def forged_before_step_0() -> dict[str, State]:
    """States for the supervisor before any step came (its next step is 0): each but for one
    thing the state of step 0."""
    out: dict[str, State] = {
        "step 0 at t = dt": _state(0, t=DT),
        "step 0 at the smallest t > 0": _state(0, t=math.nextafter(0.0, 1.0)),
        "step 1 first": _state(1),
        "a far-future step": _state(FAR),
        "dead: no such agent": _state(0, dead=[99]),
        "stopped: no such agent": _state(0, stopped=[99]),
        "heard: no such agent": _state(0, heard=[[99]] + [[] for _ in range(N - 1)]),
        f"{LINKS - 1} links": _state(0, links=[True] * (LINKS - 1)),
        f"{LINKS + 1} links": _state(0, links=[True] * (LINKS + 1)),
    }
    base = _state(0)
    for name in ("x", "y", "theta", "cmd", "heard"):
        value = getattr(base, name)
        out[f"{N - 1} {name}"] = msgspec.structs.replace(base, **{name: value[:-1]})
        out[f"{N + 1} {name}"] = msgspec.structs.replace(base, **{name: [*value, value[0]]})
    return out


def forged_mid_run(last: State) -> dict[str, State]:
    """States for the supervisor once it has recorded step ``last.k``."""
    moved = [v + 1.0 for v in last.x]
    return {
        "the last step again, moved": msgspec.structs.replace(last, x=moved),
        "an earlier step again": _state(last.k - 1),
        "step 0 again": _state(0),
        "a far-future step": msgspec.structs.replace(last, k=last.k + FAR, t=(last.k + FAR) * DT),
    }


@pytest.fixture(scope="module")
def forged_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    tmp = tmp_path_factory.mktemp("forged")
    procs = Procs(tmp / "procs")
    run_id = f"t-forged-{secrets.token_hex(3)}"
    keys = Keys(run_id)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    common = ["--run-id", run_id, "--clock", "lockstep"]
    *first, held = SC.ids
    try:
        started = [
            procs.fleet("world", "world", PAPER, *common, "--mode", "router", "--listen", endpoint),
            procs.fleet(
                "supervisor", "supervisor", PAPER, "--out", tmp / "run.mcap", *common,
                *_client(endpoint),
            ),
        ]  # fmt: skip
        started += [
            procs.fleet(f"agent {i}", "agent", PAPER, "--id", str(i), *common, *_client(endpoint))
            for i in first
        ]
        tap = Tap(endpoint, keys, started)
        forged: dict[str, State] = {}
        try:
            tap.ready(_all_tokens(keys, first))
            assert tap.k == -1, f"the world took a step without agent {held}"
            forged |= {f"before step 0: {n}": s for n, s in forged_before_step_0().items()}
            tap.send(keys.state, [encode(s) for s in forged.values()])
            tap.sync()  # all of it is queued for the supervisor: now step 0 may come
            started.append(
                procs.fleet(
                    f"agent {held}", "agent", PAPER, "--id", str(held), *common,
                    *_client(endpoint),
                )
            )  # fmt: skip
            tap.until("the world's step 10", lambda: tap.k >= 10, READY_DEADLINE_S)
            assert tap.last is not None
            mid = {f"mid-run: {n}": s for n, s in forged_mid_run(tap.last).items()}
            tap.send(keys.state, [encode(s) for s in mid.values()])
            forged |= mid
            tap.delivered()
        finally:
            tap.close()
        codes = {p.name: p.wait(RUN_DEADLINE_S) for p in started}
        rc = max(codes.values())
        run = Run(rc, started, try_read(tmp / "run.mcap"), run_id, {"supervisor": len(forged)})
        run.notes["codes"] = codes
        run.notes["forged"] = sorted(forged)
        yield run
    finally:
        procs.cleanup()


@pytest.mark.timeout(240)
def test_forged_states_change_nothing(
    forged_run: Run, sim_record: Callable[[Path], RecordData]
) -> None:
    codes = forged_run.notes["codes"]
    assert codes == dict.fromkeys(codes, 0), f"{codes}\n{forged_run.output()}"
    rec = forged_run.rec
    assert rec.complete
    assert rec.summary is not None and rec.summary.reason == "all_reached"
    assert_same_run(rec, sim_record(PAPER))
    assert rec.skipped == 0


@pytest.mark.timeout(240)
def test_forged_states_are_counted_by_the_supervisor_alone(forged_run: Run) -> None:
    bad = forged_run.malformed
    assert bad["supervisor"] == forged_run.sent["supervisor"], (bad, forged_run.notes["forged"])
    assert bad["world"] == 0 and set(bad["agents"].values()) == {0}, bad
    # they did reach it: its raw channel holds the real states and the forged ones
    rec = forged_run.rec
    raw = rec.raw_counts.get(raw_topic(forged_run.run_id, "world/state"))
    assert raw == len(rec.steps) + forged_run.sent["supervisor"], raw


# ---- the agents run: forged observations and statistics ----------------------------------------


@pytest.fixture(scope="module")
def agents_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Run]:
    tmp = tmp_path_factory.mktemp("agents")
    procs = Procs(tmp / "procs")
    run_id = f"t-agents-{secrets.token_hex(3)}"
    keys = Keys(run_id)
    port = free_tcp_port()
    try:
        up = _up(procs, tmp, run_id, port)
        tap = Tap(f"tcp/127.0.0.1:{port}", keys, [up])
        notes: dict[str, Any] = {"stalled": None}
        try:
            tap.ready(_all_tokens(keys, SC.ids))
            tap.until("the world's step 5", lambda: tap.k >= 5, READY_DEADLINE_S)
            assert tap.last is not None
            m, last = tap.k, tap.last
            a1 = (last.x[0], last.y[0])
            n = SC.ids.index(2)
            k_far = m + FAR
            # agent 2 (hears 1): a far-future step, its pose and neighbour as they are now
            far = Obs(
                k=k_far,
                t=k_far * DT,
                x=last.x[n],
                y=last.y[n],
                theta=last.theta[n],
                nbrs=[Nbr(1, *a1, 0.0)],
            )
            tap.send(keys.obs(2), [encode(far)])
            # agent 3 (hears 1, 2): step m again (it has answered it), with other poses
            replay = Obs(
                k=m,
                t=m * DT,
                x=9.0,
                y=9.0,
                theta=0.0,
                nbrs=[Nbr(1, 9.0, 9.0, 0.0), Nbr(2, 8.0, 8.0, 0.0)],
            )
            tap.send(keys.obs(3), [encode(replay)])
            # agent 1's statistics, on agent 3's key
            tap.send(keys.stats(3), [encode(Stats(id=1, steps=1, received={}, malformed=777))])
            k = tap.delivered()

            def stalled() -> list[tuple[int, list[int]]]:
                return [(s, a) for s, a in tap.stopped.items() if a]

            # an agent that took the far-future step answers nothing after it: the world stops
            # it at its next deadline (command_timeout), which a state then says
            tap.until(
                "20 more steps, or an agent stopped",
                lambda: tap.k >= k + 20 or tap.done or bool(stalled()),
                RUN_DEADLINE_S,
            )
            if stalled():
                notes["stalled"] = stalled()[:3]
                os.kill(up.pid, signal.SIGINT)  # end the run now: fleet up finishes the record
        finally:
            tap.close()
        rc = up.wait(RUN_DEADLINE_S)
        run = Run(rc, [up], try_read(tmp / "run.mcap"), run_id, {"agent 2": 1})
        run.notes = notes
        yield run
    finally:
        procs.cleanup()


@pytest.mark.timeout(240)
def test_a_far_future_observation_changes_nothing(
    agents_run: Run, sim_record: Callable[[Path], RecordData]
) -> None:
    """An observation for step k + 10**6 must not make agent 2 take every real step after it
    for a replay: the world would stop agent 2 every step from then on."""
    assert agents_run.notes["stalled"] is None, (
        f"agent 2 took the far-future observation and answered nothing after it; "
        f"(step, agents the world stopped): {agents_run.notes['stalled']}"
    )
    assert agents_run.rc == 0, agents_run.output()
    assert_same_run(agents_run.rec, sim_record(PAPER))


@pytest.mark.timeout(240)
def test_a_far_future_observation_is_counted(agents_run: Run) -> None:
    bad = agents_run.malformed["agents"]
    assert bad["2"] == 1, bad
    # a replay changes nothing; the agent may drop it silently or count it, but only once
    assert bad["3"] in (0, 1), bad
    assert bad["1"] == 0 and bad["4"] == 0, bad


@pytest.mark.timeout(240)
def test_forged_observations_do_not_count_as_positions_received(agents_run: Run) -> None:
    """An agent's ``received`` counts the positions it used: neither the far-future
    observation's neighbour nor the replayed ones."""
    rec = agents_run.rec
    assert rec.summary is not None
    steps = len(rec.steps)
    want = {str(i): {str(j): steps for j in SC.hears(i)} for i in SC.ids}
    assert rec.summary.received == want


@pytest.mark.timeout(240)
def test_statistics_on_another_agents_key_are_malformed(agents_run: Run) -> None:
    """Stats for agent 1 on agent 3's key are not agent 1's: the supervisor must count them as
    malformed and keep agent 1's own."""
    bad = agents_run.malformed
    assert bad["agents"]["1"] == 0, bad
    assert bad["supervisor"] == 1, bad
