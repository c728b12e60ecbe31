"""The supervisor node, run in a thread of the test on a real Zenoh session, against a fake world.

The test process plays the world: it opens the hub (a Zenoh router on a free loopback port),
declares the world's liveliness token and publishes ``State``, ``Done`` and the agents'
``Stats`` on the run's keys, as the world node does. The :class:`Supervisor` under test is the
real one, a client of that hub, writing a real MCAP record to ``tmp_path``; the test reads it
back with :func:`read_record` and listens to what the supervisor says on
``supervisor/{event,progress,ack,finished}``. Every wait has a deadline and is for a signal:
a message received, the supervisor's token, or its own state (the agents it has seen, the
stats it holds) read from the test's thread. Nothing is mocked.
"""

from __future__ import annotations

import contextlib
import queue
import secrets
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import pytest
import zenoh

import fleet.supervisor.node as sup_node
from fleet.core.config import Scenario, dumps_toml, loads_scenario
from fleet.core.control import Command
from fleet.core.errors import LaunchError
from fleet.core.wire import (
    Ack,
    Done,
    Event,
    Finished,
    Keys,
    LinkCount,
    Progress,
    State,
    Stats,
    WireMessage,
    decode,
    encode,
)
from fleet.net.session import ZenohOptions, free_tcp_port, open_session
from fleet.record.format import RAW_PREFIX
from fleet.record.reader import RecordData, read_record
from fleet.supervisor.node import Supervisor

M = TypeVar("M")
#: the longest any one wait of these tests may take (a loaded 2-core machine: generous)
WAIT_S = 10.0
DT = 0.1
#: where the two agents sit on an ordinary step: 2 m apart, in range (2 R0 = 4)
HOME = ((-1.0, 0.0), (1.0, 0.0))


def scenario_doc(**network: float) -> dict[str, Any]:
    """Two agents that hear each other (links (1, 2) and (2, 1)), no obstacles; they do not
    try to stay in O, so the fake world may put them out of range without a region violation."""
    agent = {"radius": 0.2, "k": 1.0, "lambda": 5.0, "proximity": False}
    return {
        "run": {"name": "sup", "dt": DT, "horizon": 1.0, "stop_when_done": False},
        "region": {"center": [0.0, 0.0], "R0": 2.0},
        "agents": [
            {
                "id": 1,
                "role": "leader",
                "start": [-1.0, 0.0],
                "goal": [0.0, 1.5],
                "hears": [2],
                **agent,
            },
            {
                "id": 2,
                "role": "follower",
                "start": [1.0, 0.0],
                "goal": [0.0, -1.5],
                "hears": [1],
                **agent,
            },
        ],
        "network": {"clock": "lockstep", "end_timeout": 1.0, **network},
    }


def state(
    k: int,
    pos: tuple[tuple[float, float], tuple[float, float]] = HOME,
    *,
    links: Sequence[bool] = (True, True),
    **kw: Any,
) -> State:
    """Step k of the fake world: the agents at ``pos``, each hearing the other while in range."""
    heard = [[2], [1]] if all(links) else [[], []]
    fields: dict[str, Any] = {
        "k": k,
        "t": k * DT,  # as the world stamps it: exactly k * dt
        "x": [p[0] for p in pos],
        "y": [p[1] for p in pos],
        "theta": [0.0, 0.0],
        "cmd": [Command(0.1, 0.0, 1.0, 0.0, 0)] * 2,
        "heard": heard,
        "links": list(links),
        "age_steps": [[0] * len(h) for h in heard],
    }
    fields.update(kw)
    return State(**fields)


def done(k: int, reason: str = "horizon", **kw: Any) -> Done:
    fields: dict[str, Any] = {
        "k": k,
        "reason": reason,
        "malformed": 0,
        "late": 0,
        "wall_s": 0.5,
        "links": [LinkCount(k + 1, k + 1, 0, 0)] * 2,
    }
    fields.update(kw)
    return Done(**fields)


def wait_until(what: str, cond: Callable[[], bool]) -> None:
    """Poll a condition (the supervisor's own state, read from the test's thread) until it
    holds, or fail at the deadline."""
    deadline = time.monotonic() + WAIT_S
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {WAIT_S:g} s waiting for {what}")
        time.sleep(0.01)  # polling a condition with a deadline, not a fixed sleep


@dataclass
class Said:
    """Everything the supervisor said over Zenoh, in the order it came."""

    inbox: queue.Queue[tuple[str, WireMessage]] = field(default_factory=queue.Queue)
    seen: list[tuple[str, WireMessage]] = field(default_factory=list)

    def wait(self, kind: type[M], pred: Callable[[M], bool] = lambda m: True) -> M:
        """The first message of type ``kind`` satisfying ``pred`` (earlier ones included)."""
        for _, m in self.seen:
            if isinstance(m, kind) and pred(m):
                return m
        deadline = time.monotonic() + WAIT_S
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"no {kind.__name__} from the supervisor within {WAIT_S:g} s; "
                    f"it said {[m for _, m in self.seen]}"
                )
            try:
                key, m = self.inbox.get(timeout=left)
            except queue.Empty:
                continue
            self.seen.append((key, m))
            if isinstance(m, kind) and pred(m):
                return m

    def all(self, kind: type[M]) -> list[M]:
        while True:  # what has come so far, without waiting
            try:
                self.seen.append(self.inbox.get_nowait())
            except queue.Empty:
                break
        return [m for _, m in self.seen if isinstance(m, kind)]


class FakeWorld:
    """The hub and the world's side of a run, with the real supervisor running in a thread."""

    def __init__(self, tmp_path: Path, doc: dict[str, Any], run_id: str) -> None:
        self.toml = dumps_toml(doc)
        self.sc: Scenario = loads_scenario(self.toml)
        self.keys = Keys(run_id)
        self.out = tmp_path / "run.mcap"
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.said = Said()
        self._tokens: dict[str, Any] = {}
        self._sup_up = threading.Event()
        self.sup: Supervisor | None = None
        self.result: int | None = None
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None

    # ---- Zenoh callbacks: enqueue only ----
    def _on_said(self, sample: Any) -> None:
        self.said.inbox.put((str(sample.key_expr), decode(sample.payload.to_bytes())))

    def _on_alive(self, sample: Any) -> None:
        if str(sample.key_expr) == self.keys.alive_supervisor and "PUT" in str(sample.kind):
            self._sup_up.set()

    def open(self, session: Any) -> None:
        self.s = session
        block = zenoh.CongestionControl.BLOCK
        self._pubs = {
            k: session.declare_publisher(k, congestion_control=block)
            for k in (self.keys.state, self.keys.done, *(self.keys.stats(i) for i in (1, 2)))
        }
        session.declare_subscriber(self.keys.supervisor_all, self._on_said)
        session.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive, history=True)

    def token(self, key: str) -> None:
        self._tokens[key] = self.s.liveliness().declare_token(key)

    def drop_token(self, key: str) -> None:
        self._tokens.pop(key).undeclare()

    # ---- the supervisor ----
    def start(self, progress_every: int = 1) -> Supervisor:
        opts = ZenohOptions(mode="client", connect=(self.endpoint,), connect_timeout_ms=10000)
        self.sup = Supervisor(
            self.sc,
            self.keys,
            opts,
            self.out,
            "lockstep",
            toml_text=self.toml,
            progress_every=progress_every,
        )
        self._thread = threading.Thread(target=self._run, name="supervisor", daemon=True)
        self._thread.start()
        return self.sup

    def _run(self) -> None:
        assert self.sup is not None
        try:
            self.result = self.sup.run()
        except BaseException as err:  # handed to the test
            self.error = err

    def wait_ready(self) -> None:
        """The supervisor's token is up: its subscribers were declared before it."""
        if not self._sup_up.wait(WAIT_S):
            raise AssertionError(f"the supervisor's token did not appear within {WAIT_S:g} s")

    def agents_up(self, *ids: int) -> None:
        """Declare these agents' tokens and wait until the supervisor has taken them in (it
        waits at the end for the stats of the agents it saw): polled, with a deadline."""
        assert self.sup is not None
        for i in ids:
            self.token(self.keys.alive_agent(i))
        sup = self.sup
        wait_until(f"the supervisor to see agents {ids}", lambda: sup.alive >= set(ids))

    def join(self) -> None:
        assert self._thread is not None
        self._thread.join(WAIT_S)
        assert not self._thread.is_alive(), "the supervisor did not end"

    def stop(self) -> None:
        """Teardown: a supervisor still running is asked to stop (as SIGTERM does)."""
        if self._thread is not None and self._thread.is_alive() and self.sup is not None:
            self.sup._on_signal(signal.SIGTERM, None)
            self._thread.join(WAIT_S)
            assert not self._thread.is_alive(), "the supervisor did not stop when asked"

    # ---- the world's side ----
    def put(self, key: str, msg: Any) -> None:
        data = msg if isinstance(msg, bytes) else encode(msg)
        pub = self._pubs.get(key)
        if pub is not None:
            pub.put(data)
        else:
            self.s.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)

    def steps(self, ks: range, **kw: Any) -> None:
        for k in ks:
            self.put(self.keys.state, state(k, **kw))

    def record(self) -> RecordData:
        return read_record(self.out)


@pytest.fixture
def run_id() -> str:
    return f"t-sup-{secrets.token_hex(4)}"


@pytest.fixture
def start(tmp_path: Path, run_id: str) -> Iterator[Callable[..., FakeWorld]]:
    """``start(**network)``: a fake world on a hub of its own, its token up, and the supervisor
    started and ready, on a scenario with those ``[network]`` values. Teardown stops a
    supervisor still running, joins its thread and closes the hub."""
    with contextlib.ExitStack() as stack:

        def make(**network: float) -> FakeWorld:
            w = FakeWorld(tmp_path, scenario_doc(**network), run_id)
            w.open(
                stack.enter_context(open_session(ZenohOptions(mode="router", listen=(w.endpoint,))))
            )
            w.token(w.keys.alive_world)
            stack.callback(w.stop)
            w.start()
            w.wait_ready()
            return w

        yield make


def finished(w: FakeWorld) -> Finished:
    """The supervisor's Finished, once its thread has ended without an error."""
    fin = w.said.wait(Finished)
    w.join()
    assert w.error is None, repr(w.error)
    assert w.result == 0
    return fin


# ---- a whole run ---------------------------------------------------------------------------


def test_a_whole_run_is_recorded_step_by_step_acked_and_finished(
    start: Callable[..., FakeWorld],
) -> None:
    # a long end_timeout (its stats wait, 15 s, is past WAIT_S): the Ack comes of the stats
    w, n = start(end_timeout=30.0), 10
    keys, sup = w.keys, w.sup
    assert sup is not None
    w.agents_up(1, 2)
    w.steps(range(n + 1))
    w.put(keys.done, done(n, malformed=3, late=2))
    # the agents' last word comes after the world's Done: the Ack waits for both
    w.put(keys.stats(1), Stats(id=1, steps=n + 1, received={2: n + 1}, malformed=0))
    wait_until("agent 1's stats", lambda: 1 in sup.stats)
    assert not sup.acked, "acked with agent 2's stats still to come"
    w.put(keys.stats(2), Stats(id=2, steps=n + 1, received={1: n}, malformed=1))
    ack = w.said.wait(Ack)
    assert ack.k == n
    fin = finished(w)
    assert fin == Finished(path=str(w.out), steps=n + 1, last_k=n, world_k=n, reason="horizon")
    progress = w.said.all(Progress)
    assert [p.k for p in progress] == list(range(n + 1)), "progress_every = 1: one per step"
    assert progress[-1].steps == w.sc.steps and progress[-1].t == pytest.approx(n * DT)

    rec = w.record()
    assert rec.complete
    assert rec.config.mode == "up" and rec.config.run_id == keys.run_id
    assert rec.config.toml == w.toml and rec.config.clock == "lockstep"
    assert [s.k for s in rec.steps] == list(range(n + 1))
    assert all((s.x, s.y) == ([-1.0, 1.0], [0.0, 0.0]) for s in rec.steps)
    c = pytest.approx(2.0**2 - 0.4**2)  # the one pair's c: each agent's least
    assert all(s.min_c_agents == [c, c] for s in rec.steps)
    assert [e.kind for e in rec.events if e.kind != "goal_reached"] == []
    sm = rec.summary
    assert sm is not None
    assert (sm.steps, sm.reason, sm.world_k, sm.wall_s) == (n + 1, "horizon", n, 0.5)
    assert sm.malformed == {"supervisor": 0, "world": 3, "agents": {"1": 0, "2": 1}}
    assert sm.received == {"1": {"2": n + 1}, "2": {"1": n}}
    assert sm.agents_lost == []
    assert sm.link_stats is not None
    assert [(ls.link, ls.sent, ls.delivered) for ls in sm.link_stats] == [
        ((1, 2), n + 1, n + 1),
        ((2, 1), n + 1, n + 1),
    ]
    # every wire message from the run is on its raw channel; the supervisor's own are not
    assert rec.raw_counts == {
        RAW_PREFIX + keys.state: n + 1,
        RAW_PREFIX + keys.done: 1,
        RAW_PREFIX + keys.stats(1): 1,
        RAW_PREFIX + keys.stats(2): 1,
    }


# ---- events ----------------------------------------------------------------------------------


def test_two_agents_overlapping_is_one_violation_sent_and_recorded(
    start: Callable[..., FakeWorld],
) -> None:
    w = start()
    keys = w.keys
    overlap = ((-0.1, 0.0), (0.1, 0.0))  # 0.2 apart, radii 0.2 each: c_12 = 0.04 - 0.16 < 0
    w.steps(range(3))
    w.steps(range(3, 5), pos=overlap)  # two steps in overlap: one violation, when it starts
    w.steps(range(5, 7))
    w.put(keys.done, done(6))
    ev = w.said.wait(Event, lambda e: e.kind == "violation")
    assert (ev.step, ev.agents, ev.data) == (3, [1, 2], "fresh")
    assert ev.t == pytest.approx(0.3) and ev.value == pytest.approx(-0.12)
    assert ev.hearing is not None and all(h.allowed and h.used for h in ev.hearing)
    finished(w)
    rec = w.record()
    recorded = [e for e in rec.events if e.kind == "violation"]
    assert recorded == [ev], "the event on the wire is the event in the record"
    assert [s.k for s in rec.steps if s.min_c_agents[0] < 0] == [3, 4]
    assert [s.k for s in rec.steps if s.near and s.near[0][2] < 0] == [3, 4]
    assert rec.summary is not None and rec.summary.reason == "horizon"


def test_a_link_out_of_range_is_a_link_drop_and_its_return_a_restore(
    start: Callable[..., FakeWorld],
) -> None:
    w = start()
    keys = w.keys
    apart = ((-2.5, 0.0), (2.5, 0.0))  # 5 m apart, beyond 2 R0 = 4: the radio has no link
    w.steps(range(2))
    w.steps(range(2, 4), pos=apart, links=(False, False))
    w.steps(range(4, 6))
    w.put(keys.done, done(5))
    back = w.said.wait(Event, lambda e: e.kind == "link_restored" and e.agents == [2, 1])
    assert back.step == 4
    fin = finished(w)
    assert fin.reason == "horizon" and fin.steps == 6
    drops = [e for e in w.said.all(Event) if e.kind == "link_drop"]
    assert [(e.step, e.agents, e.cause) for e in drops] == [
        (2, [1, 2], "range"),
        (2, [2, 1], "range"),
    ]
    assert all(e.value == pytest.approx(5.0) for e in drops)
    rec = w.record()
    kinds = [(e.kind, e.step, e.agents) for e in rec.events if e.kind.startswith("link")]
    assert kinds == [
        ("link_drop", 2, [1, 2]),
        ("link_drop", 2, [2, 1]),
        ("link_restored", 4, [1, 2]),
        ("link_restored", 4, [2, 1]),
    ]


def test_an_agent_the_world_reports_dead_is_lost_and_not_waited_for(
    start: Callable[..., FakeWorld],
) -> None:
    # a long end_timeout (its stats wait, 15 s, is past WAIT_S): an Ack means the supervisor
    # did not wait for the stats of agent 2, which the world reported dead
    w = start(end_timeout=30.0)
    keys = w.keys
    w.agents_up(1, 2)
    w.steps(range(3))
    w.steps(range(3, 6), dead=[2], stopped=[2])
    w.put(keys.done, done(5))
    w.put(keys.stats(1), Stats(id=1, steps=6, received={2: 3}, malformed=0))
    lost = w.said.wait(Event, lambda e: e.kind == "agent_lost")
    assert (lost.step, lost.agents) == (3, [2])
    assert w.said.wait(Ack).k == 5
    finished(w)
    rec = w.record()
    assert rec.summary is not None and rec.summary.agents_lost == [2]
    assert rec.summary.received == {"1": {"2": 3}}
    assert [e.step for e in rec.events if e.kind == "agent_lost"] == [3]


def test_an_agent_whose_stats_never_come_delays_the_ack_only_so_long(
    start: Callable[..., FakeWorld],
) -> None:
    w = start(end_timeout=1.0)
    keys = w.keys
    w.agents_up(1, 2)
    w.steps(range(4))
    w.put(keys.stats(1), Stats(id=1, steps=4, received={2: 4}, malformed=0))
    w.put(keys.done, done(3))
    assert w.said.wait(Ack).k == 3  # after end_timeout / 2, without agent 2's stats
    fin = finished(w)
    assert fin.reason == "horizon" and fin.world_k == 3
    sm = w.record().summary
    assert sm is not None and sm.received == {"1": {"2": 4}}
    assert sm.malformed is not None and sm.malformed["agents"] == {"1": 0}


# ---- what is not the run's truth -------------------------------------------------------------


def test_malformed_messages_are_counted_and_dropped_and_the_run_goes_on(
    start: Callable[..., FakeWorld],
) -> None:
    w = start()
    keys = w.keys
    bad_states: list[bytes | State] = [
        b"\x00 not msgpack",
        encode(done(0)),  # a Done on the state key: another type
        state(1, t=0.5),  # not stamped k * dt
        state(1, x=[0.0]),  # one x for two agents
        state(1, dead=[9]),  # an agent the run does not have
        state(1, heard=[[7], [1]]),  # heard an agent the run does not have
        state(1, links=[True]),  # one link flag for two links
        state(0),  # a replay of step 0
        state(5),  # a step from the future
    ]
    w.steps(range(1))
    for bad in bad_states:
        w.put(keys.state, bad)
    w.steps(range(1, 4))
    w.put(keys.stats(1), Stats(id=2, steps=4, received={}, malformed=0))  # 2's, on 1's key
    w.put(keys.stats(2), b"\xc1")  # never valid msgpack
    w.put(keys.done, b"\x93\x01\x02")  # a msgpack array, not a Done
    w.put(keys.cmd(1), b"junk")  # not the supervisor's to judge: recorded raw, not counted
    w.put(keys.done, done(3))
    assert w.said.wait(Ack).k == 3
    fin = finished(w)
    assert (fin.steps, fin.last_k, fin.reason) == (4, 3, "horizon")
    rec = w.record()
    assert rec.complete and rec.skipped == 0
    assert [s.k for s in rec.steps] == [0, 1, 2, 3]
    # no malformed state got in, in place of a good one
    got = [(s.k, s.t, s.x, s.heard, s.oldest) for s in rec.steps]
    assert got == [(k, k * DT, [-1.0, 1.0], [1, 1], [0, 0]) for k in range(4)]
    assert [e for e in rec.events if e.kind != "goal_reached"] == []
    assert rec.summary is not None and rec.summary.agents_lost == []
    assert rec.summary is not None and rec.summary.malformed is not None
    assert rec.summary.malformed["supervisor"] == len(bad_states) + 3
    assert rec.summary.malformed["agents"] == {}
    # each was recorded as it came, on its raw channel
    assert rec.raw_counts[RAW_PREFIX + keys.state] == 4 + len(bad_states)
    assert rec.raw_counts[RAW_PREFIX + keys.done] == 2
    assert rec.raw_counts[RAW_PREFIX + keys.cmd(1)] == 1
    assert w.sup is not None and w.sup.malformed == len(bad_states) + 3


def test_a_missing_step_makes_the_record_incomplete_and_is_never_acked(
    start: Callable[..., FakeWorld],
) -> None:
    w = start(end_timeout=0.6)
    keys = w.keys
    w.steps(range(2))
    w.steps(range(3, 5))  # step 2 never comes: 3 and 4 are not the run's next step
    w.put(keys.done, done(4))
    fin = finished(w)  # after end_timeout, waiting for steps 2 to 4
    assert (fin.steps, fin.last_k, fin.world_k, fin.reason) == (2, 1, 4, "incomplete")
    assert w.said.all(Ack) == [], "an incomplete record must not be confirmed"
    assert w.sup is not None and not w.sup.acked
    rec = w.record()
    assert rec.complete, "the record of an incomplete run is still a finished file"
    assert [s.k for s in rec.steps] == [0, 1]
    sm = rec.summary
    assert sm is not None
    assert (sm.reason, sm.world_k, sm.steps) == ("incomplete", 4, 2)
    assert sm.malformed is not None and sm.malformed["supervisor"] == 2


def test_the_world_vanishing_mid_run_ends_the_record_as_world_lost(
    start: Callable[..., FakeWorld], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(sup_node, "WORLD_QUIET_S", 0.3)
    w = start(lease_ms=100, rejoin_timeout=0.5)  # not back within 0.5 s: lost
    keys = w.keys
    w.steps(range(3))
    assert w.said.wait(Progress, lambda p: p.k == 2)
    w.drop_token(keys.alive_world)  # and no Done: the world is gone
    fin = finished(w)
    assert (fin.steps, fin.last_k, fin.world_k, fin.reason) == (3, 2, None, "world lost")
    assert w.said.all(Ack) == []
    rec = w.record()
    assert rec.complete and [s.k for s in rec.steps] == [0, 1, 2]
    sm = rec.summary
    assert sm is not None and (sm.reason, sm.world_k) == ("world lost", None)
    assert sm.malformed is not None and sm.malformed["world"] is None


def test_the_world_token_going_while_its_data_still_flows_is_not_a_loss(
    start: Callable[..., FakeWorld], monkeypatch: pytest.MonkeyPatch
) -> None:
    # data can lag the token under load: only quiet on the data path says the world is gone
    monkeypatch.setattr(sup_node, "WORLD_QUIET_S", 2.0)
    w = start()
    keys = w.keys
    w.steps(range(2))
    w.drop_token(keys.alive_world)
    w.steps(range(2, 5))
    w.put(keys.done, done(4))
    assert w.said.wait(Ack).k == 4
    fin = finished(w)
    assert (fin.steps, fin.reason) == (5, "horizon")


def lose_touch(w: FakeWorld) -> None:
    """The supervisor's view of its session dropping and coming back: the world's token goes
    (as Zenoh says when a link closes) and comes back (as when the client reconnects), each
    seen by the supervisor before the next."""
    sup = w.sup
    assert sup is not None
    w.drop_token(w.keys.alive_world)
    wait_until("the supervisor to see the world go", lambda: sup.world_gone)
    w.token(w.keys.alive_world)
    wait_until("the supervisor to see the world back", lambda: not sup.world_gone)


def test_steps_missed_out_of_touch_are_an_event_the_summary_and_the_ack_say(
    start: Callable[..., FakeWorld],
) -> None:
    w = start()
    keys = w.keys
    w.steps(range(3))
    assert w.said.wait(Progress, lambda p: p.k == 2)
    lose_touch(w)
    w.steps(range(6, 9))  # steps 3 to 5 went while it was out of touch
    w.put(keys.done, done(8))
    ack = w.said.wait(Ack)
    assert (ack.k, ack.missing) == (8, [(3, 5)])
    gap = w.said.wait(Event, lambda e: e.kind == "steps_missed")
    assert (gap.step, gap.value, gap.agents) == (6, 3, [])
    assert gap.detail.startswith("steps 3 to 5 (3 steps) are not in the record")
    fin = finished(w)
    assert (fin.steps, fin.last_k, fin.world_k, fin.reason) == (6, 8, 8, "horizon")
    rec = w.record()
    assert rec.complete and [s.k for s in rec.steps] == [0, 1, 2, 6, 7, 8]
    assert [e for e in rec.events if e.kind == "steps_missed"] == [gap]
    sm = rec.summary
    assert sm is not None and sm.missing_steps == [(3, 5)] and sm.reason == "horizon"
    assert sm.malformed is not None and sm.malformed["supervisor"] == 0


def test_out_of_touch_when_the_run_ends_the_last_steps_are_missing(
    start: Callable[..., FakeWorld],
) -> None:
    w = start()
    keys = w.keys
    w.steps(range(3))
    assert w.said.wait(Progress, lambda p: p.k == 2)
    lose_touch(w)
    w.put(keys.done, done(5))  # the world ended while it was out of touch
    ack = w.said.wait(Ack)
    assert (ack.k, ack.missing) == (5, [(3, 5)])
    fin = finished(w)
    assert (fin.steps, fin.last_k, fin.world_k, fin.reason) == (3, 5, 5, "horizon")
    rec = w.record()
    (gap,) = [e for e in rec.events if e.kind == "steps_missed"]
    assert gap.step == 5 and gap.value == 3
    assert rec.summary is not None and rec.summary.missing_steps == [(3, 5)]


def test_a_step_skipped_with_no_loss_of_touch_is_not_the_runs(
    start: Callable[..., FakeWorld], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A state that skips steps while the world's token never went is held a moment (the
    token's going may be on its way), then dropped: it cannot open a gap in the record."""
    monkeypatch.setattr(sup_node, "HOLD_S", 0.2)
    w = start()
    keys = w.keys
    sup = w.sup
    assert sup is not None
    w.steps(range(2))
    w.put(keys.state, state(7))  # the future, with the world in touch all along
    wait_until("the skipping state to be dropped", lambda: sup.malformed == 1)
    w.steps(range(2, 4))
    w.put(keys.done, done(3))
    assert w.said.wait(Ack) == Ack(k=3, missing=[])
    finished(w)
    rec = w.record()
    assert [s.k for s in rec.steps] == [0, 1, 2, 3]
    assert rec.summary is not None and rec.summary.missing_steps is None
    assert [e for e in rec.events if e.kind == "steps_missed"] == []


def test_a_stop_request_ends_the_record_as_interrupted(start: Callable[..., FakeWorld]) -> None:
    w = start()
    w.steps(range(3))
    assert w.said.wait(Progress, lambda p: p.k == 2)
    assert w.sup is not None
    w.sup._on_signal(signal.SIGTERM, None)  # what the role's SIGTERM handler does
    fin = finished(w)
    assert (fin.steps, fin.last_k, fin.world_k, fin.reason) == (3, 2, None, "interrupted")
    assert w.sup.stopping and w.sup.stop_signal == signal.SIGTERM
    assert w.said.all(Ack) == []
    rec = w.record()
    assert rec.complete and [s.k for s in rec.steps] == [0, 1, 2]
    assert rec.summary is not None and rec.summary.reason == "interrupted"


def test_a_run_that_never_shows_up_is_a_launch_error_and_still_a_readable_record(
    tmp_path: Path, run_id: str
) -> None:
    # no world token, nothing on the run's keys: after ready_timeout + 2 command_timeout
    doc = scenario_doc(ready_timeout=0.4, command_timeout=0.1, lease_ms=100, rejoin_timeout=0.2)
    w = FakeWorld(tmp_path, doc, run_id)
    with open_session(ZenohOptions(mode="router", listen=(w.endpoint,))) as s:
        w.open(s)
        try:
            w.start()
            w.wait_ready()
            fin = w.said.wait(Finished)
            w.join()
        finally:
            w.stop()
    assert isinstance(w.error, LaunchError), repr(w.error)
    assert f"nothing from run {run_id} for 0.8 s (the world never appeared)" in str(w.error)
    # a failure, said as one (not "interrupted", which is a stop someone asked for)
    assert (fin.steps, fin.last_k, fin.world_k, fin.reason) == (0, -1, None, "failed")
    rec = read_record(w.out)
    assert rec.complete and len(rec.steps) == 0 and rec.summary is not None
    assert rec.summary.steps == 0 and rec.summary.world_k is None
    assert rec.summary.reason == "failed"
