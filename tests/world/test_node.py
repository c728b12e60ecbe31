"""The world node without a fleet: its bookkeeping driven with inbox events, and whole small runs
of ``WorldNode.run()`` in a thread against fake agents (and a fake supervisor) played by the test
over real Zenoh sessions on loopback (the world is the hub, a router; the test is a client)."""

from __future__ import annotations

import json
import logging
import queue
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from nodehelp import WAIT_S, client, hub, node_thread

import world.node as world_node
from fleet.core.config import Scenario, load_scenario, loads_scenario
from fleet.core.control import STOP, Command
from fleet.core.errors import ConfigError, LaunchError
from fleet.core.wire import (
    Ack,
    Cmd,
    Done,
    End,
    Exited,
    FaultAck,
    FaultReq,
    Keys,
    LinkCount,
    Nbr,
    Obs,
    Pose,
    State,
    decode,
    encode,
)
from fleet.net.role import Liveliness, Sample, StopRequested
from fleet.net.session import ZenohOptions, free_tcp_port, open_session
from world.kinematics import step_all
from world.node import EXIT_UNCONFIRMED, WorldNode, _Collector, _Interrupted, _StepAnswered

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"
RUN = "t-world"
KEYS = Keys(RUN)

# Three agents. The wireless range is 2 R0 = 10. Agent 1 hears 2 (in range) and 3 (out of
# range); agent 2 is in range of 1 but hears no one; agent 3 hears 1, out of range. Agent 3
# starts outside the disc O: not a feasible scenario, which the world does not check.
BASE = """
[run]
name = "t-world"
dt = {dt}
horizon = {horizon}
stop_when_done = false

[region]
center = [0.0, 0.0]
R0 = 5.0

[[agents]]
id = 1
role = "leader"
start = [0.0, 0.0]
heading = 0.0
goal = [-4.0, 0.0]
k = 1.0
lambda = 5.0
hears = [2, 3]

[[agents]]
id = 2
start = [1.0, 0.0]
heading = 0.0
goal = [-4.0, 2.0]
k = 1.0
lambda = 5.0
hears = []

[[agents]]
id = 3
start = [20.0, 0.0]
heading = 0.0
goal = [-4.0, -2.0]
k = 1.0
lambda = 5.0
hears = [1]
"""
IDS = (1, 2, 3)


def scenario(faults: str = "", dt: float = 0.1, horizon: float = 0.5, **network: Any) -> Scenario:
    """BASE with ``[network]`` values (short waits unless told) and extra tables."""
    net = {"command_timeout": 2.0, "ready_timeout": 5.0, "end_timeout": 5.0, **network}
    lines = "\n".join(f"{k} = {json.dumps(v)}" for k, v in net.items())
    base = BASE.format(dt=dt, horizon=horizon)
    return loads_scenario(f"{base}\n[network]\n{lines}\n{faults}", feasible=False)


def world(
    sc: Scenario | None = None,
    clock: str = "lockstep",
    expect_supervisor: bool = True,
    opts: ZenohOptions | None = None,
) -> WorldNode:
    return WorldNode(sc or scenario(), KEYS, opts or ZenohOptions(), clock, expect_supervisor)


def command(u: float = 0.0, omega: float = 0.0, v: float = 0.0) -> Command:
    return Command(u, omega, v, 0.0, 0)


def cmd_bytes(k: int, i: int, c: Command | None = None) -> bytes:
    return encode(Cmd(k=k, id=i, cmd=c or command(), heard=[]))


def sample(key: str, payload: bytes) -> Sample:
    return Sample(key, payload, time.time_ns())


def up(i: int | None, is_up: bool = True, role: str = "agent") -> Liveliness:
    return Liveliness(role, i, is_up)


def fill(node: WorldNode, *events: Any) -> None:
    for ev in events:
        node.inbox.put(ev)


def capture(puts: list[tuple[str, bytes]]) -> list[Any]:
    """Real Zenoh samples of these puts (in order), as a subscriber's callback gets them."""
    got: queue.Queue[Any] = queue.Queue()
    with open_session(ZenohOptions()) as s:
        s.declare_subscriber(KEYS.cmd_all, got.put)
        for key, data in puts:
            s.put(key, data)
        return [got.get(timeout=WAIT_S) for _ in puts]


# ---- _handle -------------------------------------------------------------------------------


def test_liveliness_tracks_the_agents_and_the_supervisor() -> None:
    w = world()
    for ev in (up(1), up(2), up(99), up(None, role="world")):
        assert w._handle(ev) is None
    assert w.alive == {1, 2} and w.dead == set()  # 99 is no agent of this run
    w._handle(up(2, False))
    assert w.alive == {1} and set(w.away) == {2} and w.dead == set()  # out of touch
    w._handle(up(3, False))  # never seen: neither away nor dead
    assert set(w.away) == {2} and w.dead == set()
    w._handle(up(2))  # back before the run began: simply up
    assert w.alive == {1, 2} and w.away == {} and w.dead == set()
    assert not w.supervisor_up
    w._handle(up(None, role="supervisor"))
    assert w.supervisor_up
    w._handle(up(None, False, role="supervisor"))
    assert not w.supervisor_up


def test_an_agent_out_of_touch_mid_run_is_taken_back_at_the_next_step_or_lost(
    caplog: pytest.LogCaptureFixture,
) -> None:
    w = world(scenario(lease_ms=100, rejoin_timeout=0.3))
    w.alive, w.running = {1, 2, 3}, True
    w._handle(up(2, False))
    w._handle(up(3, False))
    assert w.alive == {1} and set(w.away) == {2, 3} and w._off() == {2, 3}
    w._handle(up(2))  # back: taken back at the start of the next step, not mid-step
    assert w.returning == {2} and 2 not in w.alive
    with caplog.at_level(logging.WARNING, logger="world"):
        w._roll_call(4)
    assert w.alive == {1, 2} and set(w.away) == {3} and w._rejoined == {2}
    assert "step 4: agent 2 is back after" in caplog.text
    w.away[3] -= 0.3  # its rejoin_timeout has run out
    w._roll_call(5)
    assert w.dead == {3} and w.away == {} and 3 not in w.alive
    assert w._lost_why == {
        3: "did not come back within network.rejoin_timeout = 0.3 s of its liveliness token going"
    }
    w._handle(up(3))  # too late: lost for good
    assert w.dead == {3} and 3 not in w.alive and w.returning == set()


def test_an_agent_whose_process_ended_is_lost_at_once() -> None:
    w = world()
    w.alive, w.running = {1, 2, 3}, True
    w._handle(up(2, False))
    w._handle(sample(KEYS.exited, encode(Exited(agent=2, code=-9))))
    w._handle(sample(KEYS.exited, encode(Exited(agent=9, code=1))))  # no such agent
    w._handle(sample(KEYS.exited, b"junk"))
    assert w.dead == {2} and w.away == {} and w.malformed == 1
    assert w._lost_why == {2: "ended (its process exited with code -9, seen by fleet up)"}


def test_a_command_counts_only_on_its_own_key_and_anything_else_is_malformed() -> None:
    w = world()
    good = w._handle(sample(KEYS.cmd(2), cmd_bytes(4, 2, command(u=0.5))))
    assert isinstance(good, Cmd) and (good.k, good.id, good.cmd.u) == (4, 2, 0.5)
    assert w.malformed == 0
    bad = [
        sample(KEYS.cmd(2), cmd_bytes(4, 1)),  # names agent 1 on agent 2's key
        sample(KEYS.cmd(9), cmd_bytes(4, 9)),  # no agent 9 in this run
        sample(KEYS.cmd(2), b"\x93not a command"),
        sample(KEYS.cmd(2), encode(Ack(k=4))),  # well formed, but no command
    ]
    for n, ev in enumerate(bad, 1):
        assert w._handle(ev) is None
        assert w.malformed == n


def test_acks_raise_the_confirmed_step_and_fault_acks_are_kept() -> None:
    w = world()
    assert w.acked == -2
    w._handle(sample(KEYS.ack, encode(Ack(k=4))))
    w._handle(sample(KEYS.ack, encode(Ack(k=2))))  # an older one arriving late
    assert w.acked == 4
    w._handle(sample(KEYS.ack, b"junk"))
    assert (w.acked, w.malformed) == (4, 1)
    fa = FaultAck(fault=1, action="stop", ok=False, detail="no such process")
    w._handle(sample(KEYS.fault_ack, encode(fa)))
    assert w._fault_acks == {(1, "stop"): fa}


def test_a_stop_request_interrupts_the_world() -> None:
    with pytest.raises(_Interrupted):
        world()._handle(StopRequested(signal.SIGTERM))


# ---- the lockstep collector -----------------------------------------------------------------


def test_the_collector_sorts_commands_and_wakes_the_world_once_all_have_answered() -> None:
    inbox: queue.Queue[Any] = queue.Queue()
    col = _Collector({KEYS.cmd(i): i for i in IDS}, inbox)
    samples = capture(
        [
            (KEYS.cmd(1), cmd_bytes(4, 1)),  # late: an answer to the step before
            (KEYS.cmd(1), cmd_bytes(6, 1)),  # the future: not from this run
            (KEYS.cmd(2), cmd_bytes(5, 1)),  # agent 1's command on agent 2's key
            (KEYS.cmd(3), b"garbage"),
            (KEYS.cmd(1), cmd_bytes(5, 1, command(u=1.0))),
            (KEYS.cmd(2), cmd_bytes(5, 2, command(u=2.0))),  # the last one wanted
            (KEYS.cmd(2), cmd_bytes(5, 2, command(u=3.0))),  # again
            (KEYS.cmd(3), cmd_bytes(5, 3)),  # not waited for, kept all the same
        ]
    )
    col.begin(5, {1, 2})
    for s in samples[:5]:
        col.on_sample(s)
    assert (col.late, col.malformed) == (1, 3)
    assert inbox.empty()  # agent 2 has not answered yet
    col.on_sample(samples[5])
    assert inbox.get_nowait() == _StepAnswered(5)
    for s in samples[6:]:
        col.on_sample(s)
    assert inbox.empty()  # woken once a step
    got = col.take()
    assert sorted(got) == [1, 2, 3]
    assert (got[1].cmd.u, got[2].cmd.u) == (1.0, 3.0)  # the newest of a step's answers
    col.begin(6, {1})
    assert col.take() == {}  # a new step starts empty


def test_the_collector_retargets_and_a_taken_step_wakes_no_one() -> None:
    inbox: queue.Queue[Any] = queue.Queue()
    col = _Collector({KEYS.cmd(i): i for i in IDS}, inbox)
    s1, s2, s1_next = capture(
        [
            (KEYS.cmd(1), cmd_bytes(0, 1)),
            (KEYS.cmd(2), cmd_bytes(0, 2)),
            (KEYS.cmd(1), cmd_bytes(1, 1)),
        ]
    )
    col.begin(0, {1, 2, 3})
    col.on_sample(s1)
    col.on_sample(s2)
    assert inbox.empty()
    assert not col.retarget({1, 2, 3})
    assert col.retarget({1, 2})  # agent 3 is gone: the step is answered
    col.begin(1, {1})
    col.take()  # the world gave up on the step (its deadline)
    col.on_sample(s1_next)
    assert inbox.empty()


# ---- readiness and the end handshake ----------------------------------------------------------


def test_the_world_waits_for_every_agent_and_the_supervisor() -> None:
    w = world()
    fill(w, up(1), sample(KEYS.cmd(1), cmd_bytes(0, 1)), up(2), up(3), up(None, role="supervisor"))
    w._wait_ready()  # ready_timeout is 5 s: it returns on the events, or raises
    assert w.alive == set(IDS) and w.supervisor_up and w.malformed == 0


@pytest.mark.parametrize("expect_supervisor", [True, False])
def test_not_ready_in_time_is_a_launch_error_naming_who_is_missing(
    expect_supervisor: bool,
) -> None:
    w = world(scenario(ready_timeout=0.3), expect_supervisor=expect_supervisor)
    fill(w, up(1), up(3), up(3, False))  # agent 3 came and went
    with pytest.raises(LaunchError) as err:
        w._wait_ready()
    who = "agent 2, agent 3" + (", the supervisor" if expect_supervisor else "")
    assert str(err.value) == f"world: not ready after 0.3 s: waiting for {who}"


def test_the_end_is_confirmed_by_the_supervisors_ack() -> None:
    w = world()
    w.supervisor_up = True
    # a stop at the end does not cut the handshake short
    fill(w, StopRequested(signal.SIGTERM), sample(KEYS.ack, encode(Ack(k=3))))
    fill(w, sample(KEYS.ack, encode(Ack(k=5))))
    assert w._await_ack(5)
    assert w.acked == 5


def test_an_ack_sent_before_the_supervisor_went_still_counts() -> None:
    w = world()  # supervisor_up is False: gone, with ACK_GRACE_S for its Ack to be read
    fill(w, sample(KEYS.ack, encode(Ack(k=5))))
    assert w._await_ack(5)


def test_no_ack_within_end_timeout_is_unconfirmed(caplog: pytest.LogCaptureFixture) -> None:
    w = world(scenario(end_timeout=0.3))
    w.supervisor_up = True
    fill(w, sample(KEYS.ack, encode(Ack(k=4))))  # one step short
    with caplog.at_level(logging.ERROR, logger="world"):
        assert not w._await_ack(5)
    assert "did not confirm step 5 within end_timeout = 0.3 s" in caplog.text


def test_a_supervisor_gone_without_its_ack_is_unconfirmed(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(world_node, "ACK_GRACE_S", 0.2)
    # gone, and not back within rejoin_timeout (the longer of the two graces)
    w = world(scenario(end_timeout=5.0, lease_ms=100, rejoin_timeout=0.3))
    w.supervisor_up = True
    fill(w, up(None, False, role="supervisor"))
    with caplog.at_level(logging.ERROR, logger="world"):
        assert not w._await_ack(5)
    assert "the supervisor is gone before it confirmed step 5" in caplog.text


def test_without_a_supervisor_there_is_nothing_to_confirm() -> None:
    assert world(expect_supervisor=False)._await_ack(5)


# ---- lockstep collection, realtime commands ---------------------------------------------------


def test_collect_waits_no_longer_for_an_agent_that_leaves(caplog: pytest.LogCaptureFixture) -> None:
    w = world(scenario(command_timeout=5.0))
    w.alive = {1, 2}
    (s1,) = capture([(KEYS.cmd(1), cmd_bytes(0, 1, command(u=0.7)))])
    w.collector.begin(0, w.alive)
    w.collector.on_sample(s1)
    fill(w, _StepAnswered(7), up(2, False))  # a wake-up of another step is no answer
    with caplog.at_level(logging.WARNING, logger="world"):
        got = w._collect(0)
    assert list(got) == [1] and got[1].cmd.u == 0.7
    assert set(w.away) == {2} and w.dead == set()  # out of touch, and not waited for
    assert "no command" not in caplog.text  # it did not wait for its deadline


def test_collect_gives_up_at_the_command_timeout_naming_the_silent(
    caplog: pytest.LogCaptureFixture,
) -> None:
    w = world(scenario(command_timeout=0.3))
    w.alive = {1, 2}
    (s1,) = capture([(KEYS.cmd(1), cmd_bytes(3, 1))])
    w.collector.begin(3, w.alive)
    w.collector.on_sample(s1)
    fill(w, _StepAnswered(2))
    with caplog.at_level(logging.WARNING, logger="world"):
        got = w._collect(3)
    assert list(got) == [1]
    assert "step 3: no command from agent(s) [2] within 0.3 s" in caplog.text


def test_realtime_keeps_each_agents_newest_command_and_counts_late_and_future() -> None:
    w = world(clock="realtime")
    latest: dict[int, Cmd] = {}

    def take(k: int, key_id: int, i: int, u: float = 0.0) -> None:
        w._take(latest, 5, sample(KEYS.cmd(key_id), cmd_bytes(k, i, command(u=u))))

    take(5, 1, 1, u=1.0)
    take(4, 1, 1, u=2.0)  # older, but not late (one step behind)
    assert (latest[1].k, latest[1].cmd.u, w.late, w.malformed) == (5, 1.0, 0, 0)
    take(2, 1, 1)
    assert (latest[1].k, w.late) == (5, 1)
    take(6, 1, 1)  # an answer to an observation not sent yet
    take(5, 2, 1)  # on another agent's key
    assert (latest[1].k, w.malformed) == (5, 2)
    take(3, 2, 2, u=4.0)
    assert sorted(latest) == [1, 2] and latest[2].cmd.u == 4.0


# ---- process faults ----------------------------------------------------------------------------

FAULTS = """
[[faults]]
kind = "kill"
at = 0.1
agent = 2

[[faults]]
kind = "freeze"
at = 0.1
agent = 3
duration = 0.2
"""


SENTINEL = b"sentinel"


@contextmanager
def publishing(w: WorldNode) -> Iterator[Callable[[int], list[tuple[str, Any]]]]:
    """A session for the world node's publishers (as run() declares them), and a reader of
    what it sends on the fault and observation keys: ``read(n)`` waits for the next ``n``."""
    got: queue.Queue[tuple[str, bytes]] = queue.Queue()

    def read(n: int) -> list[tuple[str, Any]]:
        out = []
        for _ in range(n):
            key, data = got.get(timeout=WAIT_S)
            out.append((key, data if data == SENTINEL else decode(data)))
        return out

    with open_session(ZenohOptions()) as s:
        for key in (KEYS.fault_req, f"{KEYS.root}/agent/*/obs"):
            s.declare_subscriber(key, lambda x: got.put((str(x.key_expr), x.payload.to_bytes())))
        w._pub_fault = s.declare_publisher(KEYS.fault_req)
        w._pub_obs = {i: s.declare_publisher(KEYS.obs(i)) for i in IDS}
        yield read


def test_observations_go_to_the_live_agents_only_and_carry_no_dead_position() -> None:
    w = world()
    w.alive, w.dead = {1, 3}, {2}  # agent 2's process is gone
    with publishing(w) as read:
        links = w._publish_obs(0, 0.0, w._pub_obs)
        w._pub_obs[2].put(SENTINEL)  # after anything the world sent
        msgs = read(3)
    assert links == [True, False, False]  # the range says nothing of who is alive
    assert [key for key, _ in msgs] == [KEYS.obs(1), KEYS.obs(3), KEYS.obs(2)]
    (_, o1), (_, o3), (_, last) = msgs
    assert isinstance(o1, Obs) and (o1.k, o1.x, o1.y, o1.nbrs) == (0, 0.0, 0.0, [])
    assert isinstance(o3, Obs) and (o3.x, o3.nbrs) == (20.0, [])
    assert last == SENTINEL


def test_process_faults_ask_the_launcher_and_stop_the_agent(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    w = world(scenario(FAULTS))
    w.alive = set(IDS)
    with publishing(w) as read:
        # step 1: kill agent 2 (faults[0]) and freeze agent 3 (faults[1]), which fails
        no = FaultAck(fault=1, action="stop", ok=False, detail="no such process")
        fill(w, sample(KEYS.fault_ack, encode(FaultAck(fault=0, action="kill", ok=True))))
        fill(w, sample(KEYS.fault_ack, encode(no)))
        with caplog.at_level(logging.WARNING, logger="world"):
            w._process_faults(1, lockstep=True)
        msgs = read(3)
        reqs = [m for _, m in msgs if isinstance(m, FaultReq)]
        assert [(r.k, r.fault, r.action, r.agent) for r in reqs] == [
            (1, 0, "kill", 2),
            (1, 1, "stop", 3),
        ]
        assert (KEYS.obs(2), End(k=1, reason="killed ([[faults]])")) in msgs
        assert (w.alive, w.dead, w.frozen) == ({1, 3}, {2}, {3})
        assert "faults[1] (stop): the launcher could not: no such process" in caplog.text
        # the step's observations: none to the killed and the frozen
        w.model.step = 1
        w._publish_obs(1, 0.1, w._pub_obs)
        w._pub_obs[3].put(SENTINEL)
        assert [key for key, _ in read(2)] == [KEYS.obs(1), KEYS.obs(3)]
        # step 3: agent 3 thaws; no launcher confirms, and the world goes on all the same
        monkeypatch.setattr(world_node, "FAULT_ACK_S", 0.2)
        with caplog.at_level(logging.WARNING, logger="world"):
            w._process_faults(3, lockstep=True)
        ((_, req),) = read(1)
        assert isinstance(req, FaultReq) and (req.k, req.action, req.agent) == (3, "cont", 3)
        assert w.frozen == set() and w.dead == {2}
        assert "faults[1] (cont): no launcher confirmed the signal" in caplog.text


# ---- whole runs against fake agents ------------------------------------------------------------


@dataclass
class Seen:
    """What the fake agents and the fake supervisor got from one run."""

    obs: dict[int, list[Obs]] = field(default_factory=lambda: {i: [] for i in IDS})
    ends: dict[int, End] = field(default_factory=dict)
    states: list[State] = field(default_factory=list)
    done: Done | None = None
    rc: int | None = None


#: a fake agent's answer to an observation: the (key, payload) puts it makes
Answer = Callable[[int, Obs], list[tuple[str, bytes]]]


def play(
    node: WorldNode,
    port: int,
    answer: Answer,
    ack: bool = True,
    supervisor: bool = True,
    leave: Callable[[int, Obs], int | None] | None = None,
    back: Callable[[State], int | None] | None = None,
    exited: dict[int, int] | None = None,
) -> Seen:
    """Run ``node`` against the test's fake agents (and supervisor), until the world has
    returned and everything it sent has come: each observation is answered with ``answer``;
    ``leave`` may name an agent whose liveliness token goes instead of its answer (and then,
    with ``exited``, the launcher says its process ended with that code), and ``back``, at a
    state, one whose token comes back."""
    q: queue.Queue[Any] = queue.Queue()
    seen = Seen()
    with node_thread(node, q, "world"), open_session(client(port)) as s:

        def on_msg(x: Any) -> None:
            q.put(("msg", str(x.key_expr), x.payload.to_bytes()))

        for key in (f"{KEYS.root}/agent/*/obs", KEYS.state, KEYS.done):
            s.declare_subscriber(key, on_msg)
        pubs: dict[str, Any] = {}
        tokens = {i: s.liveliness().declare_token(KEYS.alive_agent(i)) for i in IDS}
        _sup = s.liveliness().declare_token(KEYS.alive_supervisor) if supervisor else None
        finished = False
        deadline = time.monotonic() + WAIT_S
        while not (
            finished
            and seen.done is not None
            and len(seen.ends) == len(IDS)
            and len(seen.states) == seen.done.k + 1
        ):
            left = deadline - time.monotonic()
            assert left > 0, f"the run did not finish: {seen}"
            try:
                item = q.get(timeout=left)
            except queue.Empty:
                continue
            if item[0] == "error":
                raise item[1]
            if item[0] == "rc":
                seen.rc, finished = item[1], True
                continue
            key, msg = item[1], decode(item[2])
            if isinstance(msg, Obs):
                i = int(key.split("/")[-2])
                seen.obs[i].append(msg)
                gone = leave(i, msg) if leave is not None else None
                if gone is not None:
                    tokens.pop(gone).undeclare()
                    if exited is not None and gone in exited:
                        s.put(KEYS.exited, encode(Exited(agent=gone, code=exited[gone])))
                    continue
                for k, data in answer(i, msg):
                    if k not in pubs:
                        pubs[k] = s.declare_publisher(k)
                    pubs[k].put(data)
            elif isinstance(msg, End):
                seen.ends[int(key.split("/")[-2])] = msg
            elif isinstance(msg, State):
                seen.states.append(msg)
                returns = back(msg) if back is not None else None
                if returns is not None and returns not in tokens:
                    tokens[returns] = s.liveliness().declare_token(KEYS.alive_agent(returns))
            elif isinstance(msg, Done):
                seen.done = msg
                if ack:
                    s.put(KEYS.ack, encode(Ack(k=msg.k)))
    return seen


#: the commands of the fake agents in the lockstep run: 1 stands, 2 drives, 3 turns
COMMANDS = {1: command(), 2: command(u=1.0), 3: command(u=0.5, omega=0.2)}


def test_a_lockstep_run_against_fake_agents() -> None:
    port = free_tcp_port()
    node = world(opts=hub(port))

    def answer(i: int, obs: Obs) -> list[tuple[str, bytes]]:
        puts = []
        if i == 3 and obs.k == 0:  # three malformed commands, each counted
            puts += [(KEYS.cmd(3), b"garbage"), (KEYS.cmd(3), cmd_bytes(0, 1))]
            puts += [(KEYS.cmd(9), cmd_bytes(0, 9))]
        if i == 2 and obs.k == 1:  # step 0's command again: late
            puts += [(KEYS.cmd(2), cmd_bytes(0, 2, COMMANDS[2]))]
        return [*puts, (KEYS.cmd(i), cmd_bytes(obs.k, i, COMMANDS[i]))]

    seen = play(node, port, answer)
    assert seen.rc == 0  # the supervisor confirmed the last step
    last = 5
    # every agent saw every step, its own pose: the start, then as its commands drove it
    sc = node.sc
    poses = [(a.start[0], a.start[1], a.start_heading()) for a in sc.agents]
    cmds = [COMMANDS[i] for i in IDS]
    for k in range(last + 1):
        for n, i in enumerate(IDS):
            o = seen.obs[i][k]
            assert (o.k, o.t) == (k, k * 0.1)
            assert (o.x, o.y, o.theta) == pytest.approx(poses[n], rel=1e-12, abs=1e-12)
        # the radio: agent 1 hears 2 (3 is out of range); 2 hears no one; 3 is out of range
        assert seen.obs[1][k].nbrs == [Nbr(2, poses[1][0], poses[1][1], 0.0)]
        assert seen.obs[2][k].nbrs == [] and seen.obs[3][k].nbrs == []
        poses = step_all(poses, cmds, sc.run.dt)
    assert all(len(seen.obs[i]) == last + 1 for i in IDS)
    assert seen.ends == {i: End(k=last, reason="horizon") for i in IDS}
    assert [st.k for st in seen.states] == list(range(last + 1))
    for st in seen.states:
        assert st.cmd == cmds and st.stopped == [] and st.dead == []
        assert st.links == [True, False, False]  # (1, 2), (1, 3), (3, 1)
        assert st.late == (0 if st.k == 0 else 1)
    done = seen.done
    assert done is not None
    assert (done.k, done.reason, done.malformed, done.late) == (last, "horizon", 3, 1)
    assert done.links == [LinkCount(6, 6, 0, 0), LinkCount(0, 0, 0, 0), LinkCount(0, 0, 0, 0)]


def leaves_at_step_2(i: int, o: Obs) -> int | None:
    """Agent 3's token goes when it gets step 2's observation, instead of its answer."""
    return 3 if (i, o.k) == (3, 2) else None


def answer_all(i: int, obs: Obs) -> list[tuple[str, bytes]]:
    return [(KEYS.cmd(i), cmd_bytes(obs.k, i, COMMANDS[i]))]


def test_a_lockstep_world_waits_for_an_agent_out_of_touch_and_takes_it_back(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_tcp_port()
    # command_timeout 30 s: a world that waited for a command of the agent away would not end
    node = world(scenario(command_timeout=30.0), opts=hub(port))
    with caplog.at_level(logging.WARNING, logger="world"):
        seen = play(
            node,
            port,
            answer_all,
            leave=leaves_at_step_2,
            back=lambda st: 3 if st.k == 2 else None,  # back once step 2 is over
        )
    assert seen.rc == 0
    assert "agent 3 is out of touch" in caplog.text
    assert "step 3: waiting up to 10 s for agent(s) [3] to come back" in caplog.text
    assert "step 3: agent 3 is back after" in caplog.text
    # it missed only the step it left at: the world waited for it at step 3
    assert [(o.k, o.rejoined) for o in seen.obs[3]] == [
        (0, False), (1, False), (2, False), (3, True), (4, False), (5, False),
    ]  # fmt: skip
    for st in seen.states:
        if st.k == 2:
            assert st.stopped == [3] and st.away == [3] and st.cmd[2] == STOP
        else:
            assert st.stopped == [] and st.away == [] and st.cmd[2] == COMMANDS[3]
        assert st.dead == [] and st.lost == []
    assert seen.done is not None and (seen.done.k, seen.done.reason) == (5, "horizon")


def test_an_agent_not_back_within_rejoin_timeout_is_lost_and_the_run_goes_on(
    caplog: pytest.LogCaptureFixture,
) -> None:
    port = free_tcp_port()
    sc = scenario(end_timeout=0.3, command_timeout=30.0, lease_ms=100, rejoin_timeout=0.3)
    node = world(sc, opts=hub(port))
    with caplog.at_level(logging.WARNING, logger="world"):
        seen = play(node, port, answer_all, ack=False, leave=leaves_at_step_2)
    assert seen.rc == EXIT_UNCONFIRMED  # no Ack came
    assert "did not confirm step 5" in caplog.text
    assert [o.k for o in seen.obs[3]] == [0, 1, 2]  # nothing for it after it went
    why = "did not come back within network.rejoin_timeout = 0.3 s of its liveliness token going"
    for st in seen.states:
        if st.k < 2:
            assert st.stopped == [] and st.away == [] and st.dead == []
        elif st.k == 2:  # away from the step it left at
            assert st.stopped == [3] and st.away == [3] and st.dead == []
        else:  # the world waited rejoin_timeout at step 3, then lost it for good
            assert st.stopped == [3] and st.away == [] and st.dead == [3]
            assert st.cmd[2] == STOP and st.lost == ([(3, why)] if st.k == 3 else [])
    assert seen.done is not None and (seen.done.k, seen.done.reason) == (5, "horizon")


def test_an_agent_whose_process_ended_is_not_waited_for() -> None:
    port = free_tcp_port()
    # rejoin_timeout 60 s, command_timeout 30 s: a world that waited would not end in time
    node = world(scenario(command_timeout=30.0, rejoin_timeout=60.0), opts=hub(port))
    seen = play(node, port, answer_all, leave=leaves_at_step_2, exited={3: -9})
    assert seen.rc == 0
    why = "ended (its process exited with code -9, seen by fleet up)"
    lost = [(st.k, st.lost) for st in seen.states if st.lost]
    assert lost == [(lost[0][0], [(3, why)])] and lost[0][0] in (2, 3)
    assert all(3 in st.dead for st in seen.states[lost[0][0] :])


def test_realtime_stops_an_agent_whose_command_is_stale() -> None:
    port = free_tcp_port()
    # dt 0.02, stale_after 0.1: a command of step c is applied up to step c + 5
    sc = scenario(dt=0.02, horizon=0.4, clock="realtime", stale_after=0.1)
    node = world(sc, clock="realtime", expect_supervisor=False, opts=hub(port))
    stale_steps, last_answered, marker = 5, 5, -1.0

    def answer(i: int, obs: Obs) -> list[tuple[str, bytes]]:
        if i != 1 or obs.k > last_answered:
            return []  # agents 2 and 3 never answer; agent 1 falls silent after step 5
        puts = []
        if obs.k == 0:  # an answer to an observation not sent yet: malformed
            puts.append((KEYS.cmd(1), cmd_bytes(10**6, 1)))
        if obs.k == last_answered:  # step 0's command, now: late, and never applied
            puts.append((KEYS.cmd(1), cmd_bytes(0, 1, command(v=marker))))
        # the command carries its step in V, to tell which one the world applied
        return [*puts, (KEYS.cmd(1), cmd_bytes(obs.k, 1, command(v=float(obs.k))))]

    seen = play(node, port, answer, supervisor=False)
    assert seen.rc == 0
    states = seen.states
    assert [st.k for st in states] == list(range(21))
    applied = [st for st in states if 1 not in st.stopped]
    assert applied, "no command of agent 1 was ever applied"
    for st in states:
        assert 2 in st.stopped and 3 in st.stopped and st.cmd[1] == st.cmd[2] == STOP
        if st in applied:
            used = st.cmd[0].V
            assert used != marker and 0 <= st.k - used <= stale_steps, (st.k, used)
        else:
            assert st.cmd[0] == STOP
        if st.k > last_answered + stale_steps:
            assert st not in applied
    done = seen.done
    assert done is not None and (done.k, done.reason, done.malformed) == (20, "horizon", 1)
    assert done.late >= 1
    assert seen.ends == {i: End(k=20, reason="horizon") for i in IDS}


def test_run_raises_a_launch_error_when_an_agent_never_comes() -> None:
    port = free_tcp_port()
    node = world(scenario(ready_timeout=0.5), expect_supervisor=False, opts=hub(port))
    q: queue.Queue[Any] = queue.Queue()
    done: queue.Queue[bytes] = queue.Queue()
    with node_thread(node, q, "world"), open_session(client(port)) as s:
        s.declare_subscriber(KEYS.done, lambda x: done.put(x.payload.to_bytes()))
        _tokens = [s.liveliness().declare_token(KEYS.alive_agent(i)) for i in (1, 2)]
        kind, what = q.get(timeout=WAIT_S)
        end = decode(done.get(timeout=WAIT_S))
    assert kind == "error" and isinstance(what, LaunchError)
    assert "waiting for agent 3" in str(what)
    # the others are told the run failed before it began (not that someone stopped it)
    assert isinstance(end, Done) and (end.k, end.reason) == (-1, "failed")


# ---- the slow put report ---------------------------------------------------------------------


def node() -> WorldNode:
    return WorldNode(load_scenario(PAPER), Keys("t-slow-put"), ZenohOptions(), "realtime")


def test_a_put_held_past_the_limit_is_reported_with_its_key(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    w = node()
    key = w.keys.obs(2)
    with open_session(ZenohOptions()) as s:
        pub = s.declare_publisher(key)
        w._send(pub, "agent-2", key, b"fast")
        assert w.slow_puts == 0
        monkeypatch.setattr(world_node, "SLOW_PUT_S", -1.0)  # every put is "held" now
        with caplog.at_level(logging.WARNING, logger="world"):
            w._send(pub, "agent-2", key, b"slow")
    assert w.slow_puts == 1
    (rec,) = [r for r in caplog.records if "held" in r.getMessage()]
    assert key in rec.getMessage() and "agent-2" in rec.getMessage()


# ---- external robots (external = true) -----------------------------------------------------


def external_world(**network: Any) -> WorldNode:
    """BASE with agent 3 a real robot in the loop, in real time."""
    base = BASE.format(dt=0.1, horizon=0.5).replace(
        "hears = [1]\n", "hears = [1]\nexternal = true\n"
    )
    net = "\n".join(f"{k} = {json.dumps(v)}" for k, v in network.items())
    sc = loads_scenario(f"{base}\n[network]\n{net}\n", feasible=False)
    return world(sc, clock="realtime")


def pose_sample(i: int, stamp: float, x: float, key_of: int | None = None) -> Sample:
    data = encode(Pose(id=i, stamp=stamp, x=x, y=1.0, theta=0.5))
    return sample(KEYS.pose(i if key_of is None else key_of), data)


def test_an_external_robots_newest_pose_is_kept_and_a_wrong_one_is_malformed() -> None:
    w = external_world()
    assert w._handle(pose_sample(3, 10.0, 4.0)) is None
    w._handle(pose_sample(3, 9.0, 5.0))  # older (by the robot's stamp): out of order, dropped
    assert w._poses[3][1].x == 4.0 and w.malformed == 0
    w._handle(pose_sample(3, 11.0, 6.0, key_of=1))  # agent 1 is no robot: not a pose key
    w._handle(pose_sample(2, 12.0, 6.0, key_of=3))  # agent 2's pose on agent 3's key
    w._handle(sample(KEYS.pose(3), b"junk"))
    assert w._poses[3][1].x == 4.0 and w.malformed == 3
    w._handle(pose_sample(3, 12.0, 7.0))
    assert w._poses[3][1].x == 7.0


def test_an_external_robot_is_placed_held_taken_back_and_lost_by_its_poses(
    caplog: pytest.LogCaptureFixture,
) -> None:
    w = external_world(pose_timeout=0.2, rejoin_timeout=5.0)
    w.alive, w.running = {1, 2, 3}, True
    n = w.index[3]
    w._handle(pose_sample(3, 1.0, 4.0))
    w._place_external(0)
    assert w.model.poses[n] == (4.0, 1.0, 0.5) and w.held == {}
    w.model.advance([command(1.0, 0.0)] * 3)  # the world never integrates it
    assert w.model.poses[n] == (4.0, 1.0, 0.5) and w.model.poses[0] != (0.0, 0.0, 0.0)
    w._poses[3] = (w._poses[3][0] - 0.3, w._poses[3][1])  # its pose is older than 0.2 s
    with caplog.at_level(logging.WARNING, logger="world"):
        w._place_external(1)
    assert set(w.held) == {3} and 3 in w._off() and "external robot 3 sent no pose" in caplog.text
    w._handle(pose_sample(3, 2.0, 5.0))
    w._place_external(2)
    assert w.held == {} and w._rejoined == {3} and w.model.poses[n] == (5.0, 1.0, 0.5)
    w._poses[3] = (w._poses[3][0] - 0.3, w._poses[3][1])
    w._place_external(3)
    w.held[3] -= 5.0  # held for its rejoin_timeout
    with publishing(w) as read:
        w._place_external(4)
        ((key, end),) = read(1)
    assert w.dead == {3} and w.held == {} and 3 not in w.alive
    assert key == KEYS.obs(3) and isinstance(end, End) and "sent no pose" in end.reason
    assert w._lost_why == {3: "sent no pose within network.rejoin_timeout = 5 s"}


def test_the_world_waits_for_an_external_robots_first_pose(
    caplog: pytest.LogCaptureFixture,
) -> None:
    w = external_world(ready_timeout=0.3)
    w.alive, w.supervisor_up = {1, 2, 3}, True
    with pytest.raises(LaunchError, match=r"external robot 3's pose on fleet/t-world/agent/3/pose"):
        w._wait_ready()
    w._handle(pose_sample(3, 1.0, 4.0))
    w._wait_ready()  # returns at once


def test_an_external_robot_runs_in_real_time_only() -> None:
    w = external_world()
    with pytest.raises(ConfigError) as err:
        w.sc.require_realtime("lockstep", "a lockstep world")
    assert err.value.problems[0][0] == "agents[2].external"
    w.sc.require_realtime("realtime", "a realtime world")
