"""The agent node without a fleet: ``AgentNode.run()`` in a thread, with the test playing the
world (and the supervisor) on a real Zenoh router session on loopback; the agent is a client,
as in ``fleet up``. What it answers is checked against its law computed directly."""

from __future__ import annotations

import logging
import math
import queue
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import msgspec
import pytest
from nodehelp import WAIT_S, client, hub, node_thread

from agent.law import CONTROLLER_ERROR, FAILED
from agent.lbf import PaperLaw
from agent.node import AgentNode
from agent.params import paper_params
from agent.plan import AgentPlan, plan_for
from fleet.core.config import Scenario, loads_scenario
from fleet.core.control import Command
from fleet.core.errors import LaunchError
from fleet.core.wire import Cmd, Codec, End, Keys, Nbr, Obs, Stats, encode
from fleet.net import role
from fleet.net.session import free_tcp_port, open_session

ROOT = Path(__file__).resolve().parents[2]
PAPER = (ROOT / "configs" / "paper.toml").read_text()
RUN = "t-agent"
KEYS = Keys(RUN)
#: agent 3 of configs/paper.toml hears agents 1 and 2
ID = 3
CMD: Codec[Cmd] = Codec(Cmd)
STATS: Codec[Stats] = Codec(Stats)

# agent 3's start pose, and its neighbours' starts
X0, Y0 = -2.0, -2.0
TH0 = math.atan2(0.0 - Y0, -6.0 - X0)
P1, P2 = (-5.0, -1.0), (-2.0, 4.0)


def scenario(extra: str = "") -> Scenario:
    return loads_scenario(PAPER + extra)


def plan(sc: Scenario | None = None, **changes: Any) -> AgentPlan:
    return msgspec.structs.replace(plan_for(sc or scenario(), ID), **changes)


def obs(k: int, t: float, nbrs: list[Nbr], x: float = X0, y: float = Y0) -> Obs:
    return Obs(k=k, t=t, x=x, y=y, theta=TH0, nbrs=nbrs)


class FakeWorld:
    """The test's side of the run, on the router session ``s``: it sends agent 3's
    observations, and reads its commands, its stats and its liveliness (all in one queue,
    with the agent thread's end)."""

    def __init__(self, s: Any, supervisor: bool = True, world_token: bool = True) -> None:
        import zenoh

        self.s = s
        self.q: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._held: list[tuple[str, Any]] = []
        s.declare_subscriber(KEYS.cmd(ID), lambda x: self.q.put(("cmd", x.payload.to_bytes())))
        s.declare_subscriber(KEYS.stats(ID), lambda x: self.q.put(("stats", x.payload.to_bytes())))
        s.liveliness().declare_subscriber(
            KEYS.alive_agent(ID),
            lambda x: self.q.put(("alive", "PUT" in str(x.kind))),
            history=True,
        )
        self.pub = s.declare_publisher(
            KEYS.obs(ID), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.tokens = {}
        if world_token:
            self.tokens["world"] = s.liveliness().declare_token(KEYS.alive_world)
        if supervisor:
            self.tokens["supervisor"] = s.liveliness().declare_token(KEYS.alive_supervisor)

    def send(self, msg: msgspec.Struct | bytes) -> None:
        self.pub.put(msg if isinstance(msg, bytes) else encode(msg))

    def take(self, kind: str) -> Any:
        """The next item of ``kind`` (others seen first are kept, in order)."""
        for n, (k, v) in enumerate(self._held):
            if k == kind:
                del self._held[n]
                return v
        deadline = time.monotonic() + WAIT_S
        while (left := deadline - time.monotonic()) > 0:
            try:
                k, v = self.q.get(timeout=left)
            except queue.Empty:
                break
            if k == kind:
                return v
            if k == "error" and kind != "error":
                raise v
            self._held.append((k, v))
        raise AssertionError(f"no {kind} within {WAIT_S} s (seen: {self._held})")

    def cmd(self) -> Cmd:
        return CMD.decode(self.take("cmd"))

    def stats(self) -> Stats:
        return STATS.decode(self.take("stats"))

    def ready(self) -> None:
        assert self.take("alive") is True

    def held(self, kind: str) -> list[Any]:
        return [v for k, v in self._held if k == kind]


@contextmanager
def running(
    p: AgentPlan, clock: str = "lockstep", expect_supervisor: bool = True, **fake: bool
) -> Iterator[tuple[FakeWorld, AgentNode]]:
    """A fake world on a router, and agent 3 running against it."""
    port = free_tcp_port()
    with open_session(hub(port)) as s:
        w = FakeWorld(s, **fake)
        node = AgentNode(p, KEYS, client(port), clock, expect_supervisor)
        with node_thread(node, w.q, "agent"):
            yield w, node


def exit_reason(caplog: pytest.LogCaptureFixture) -> str:
    (line,) = [r.getMessage() for r in caplog.records if r.getMessage().startswith("exit (")]
    return line.split("(", 1)[1].split(")", 1)[0]


# ---- lockstep ---------------------------------------------------------------------------------


def test_lockstep_answers_each_observation_with_its_laws_command(
    caplog: pytest.LogCaptureFixture,
) -> None:
    sc = scenario()
    law = PaperLaw(paper_params(sc, ID))  # the paper's law, computed here on the same inputs
    p1_1, p2_1 = (-4.99, -1.0), (-2.0, 3.99)
    steps = [
        # (observation, the positions the law must get, their ages in steps)
        (obs(0, 0.0, [Nbr(1, *P1, 0.0), Nbr(2, *P2, 0.0)]), {1: P1, 2: P2}, [0, 0]),
        # only 1 comes: 2's position of step 0 is kept (1 step old)
        (obs(1, 0.01, [Nbr(1, *p1_1, 0.0)], x=-1.99), {1: p1_1, 2: P2}, [0, 1]),
        # 2's position of step 1 comes a step late
        (obs(2, 0.02, [Nbr(2, *p2_1, 0.01)], x=-1.98), {1: p1_1, 2: p2_1}, [1, 1]),
    ]
    with caplog.at_level(logging.INFO, logger=f"agent {ID}"), running(plan(sc)) as (w, node):
        w.ready()
        for o, nbrs, ages in steps:
            w.send(o)
            want = law.step(o.t, o.x, o.y, o.theta, nbrs)
            assert w.cmd() == Cmd(k=o.k, id=ID, cmd=want, heard=[1, 2], age_steps=ages)
        w.send(End(k=2, reason="horizon"))
        assert w.take("rc") == 0
        assert w.stats() == Stats(id=ID, steps=3, received={1: 2, 2: 2}, malformed=0)
    assert exit_reason(caplog) == "horizon"
    assert not node.stopping


def test_lockstep_counts_and_drops_malformed_observations() -> None:
    good0 = obs(0, 0.0, [Nbr(1, *P1, 0.0), Nbr(2, *P2, 0.0)])
    with running(plan()) as (w, _):
        w.ready()
        w.send(b"\x00junk")
        w.send(obs(0, 0.0, [Nbr(4, 0.0, 0.0, 0.0)]))  # agent 3's radio cannot hear 4
        w.send(obs(0, 0.0, [], x=math.nan))
        w.send(Cmd(k=0, id=ID, cmd=FAILED, heard=[]))  # a message of another kind
        w.send(obs(1, 0.01, []))  # a step ahead of the one it waits for
        w.send(good0)
        assert w.cmd().k == 0  # the first command is the good observation's
        w.send(good0)  # a replay
        w.send(obs(1, 0.01, [Nbr(1, *P1, 0.0)]))
        assert w.cmd().k == 1
        w.send(End(k=1, reason="horizon"))
        assert w.take("rc") == 0  # never fatal
        assert w.stats() == Stats(id=ID, steps=2, received={1: 2, 2: 1}, malformed=6)


def test_lockstep_takes_the_jump_over_its_own_freeze_and_no_other() -> None:
    sc = scenario('\n[[faults]]\nkind = "freeze"\nat = 0.02\nagent = 3\nduration = 0.03\n')
    p = plan(sc)
    assert p.freezes == [(2, 5)]  # frozen at steps 2 to 4: the next observation is step 5
    with running(p) as (w, _):
        w.ready()
        got = []
        for k in (0, 1, 3, 5, 6):  # step 3 is no resume: dropped
            w.send(obs(k, k * 0.01, []))
            if k != 3:
                got.append(w.cmd().k)
        w.send(End(k=6, reason="horizon"))
        assert w.take("rc") == 0
        assert got == [0, 1, 5, 6]
        stats = w.stats()
        assert (stats.steps, stats.malformed) == (4, 1)


def test_a_law_that_raises_stops_the_agent_for_good_and_the_run_goes_on(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.syspath_prepend(str(ROOT / "tests" / "system"))  # laws:RaisesLate
    p = plan(law="laws:RaisesLate")  # drives at k = 1.0 (agent 3's), raises from t = 1.0
    with running(p) as (w, _):
        w.ready()
        w.send(obs(0, 0.0, []))
        assert w.cmd().cmd == Command(1.0, 0.0, 0.0, 0.0, 0)
        w.send(obs(1, 1.0, []))
        c = w.cmd()
        assert c.cmd == FAILED and c.cmd.status == CONTROLLER_ERROR
        assert c.error == "ZeroDivisionError: a bug in the user's law"
        w.send(obs(2, 1.01, []))
        c = w.cmd()
        assert (c.k, c.cmd, c.error) == (2, FAILED, None)  # reported once
        w.send(End(k=2, reason="horizon"))
        assert w.take("rc") == 0


# ---- realtime ---------------------------------------------------------------------------------


def test_realtime_answers_the_newest_step_and_keeps_late_positions_for_the_next(
    caplog: pytest.LogCaptureFixture,
) -> None:
    sc = scenario()
    law = PaperLaw(paper_params(sc, ID))
    # no rate limit to speak of (0.1 ms): whatever comes after an answer could be answered
    p = plan(sc, control_rate=10000.0)
    # the most the world's clock moves between two observations while in touch: staleness, a
    # lockstep-like wait and a freeze shorter than the lease (a longer one is a rejoin)
    max_gap = math.ceil((p.stale_after + p.command_timeout + p.lease_ms / 1000) / p.dt) + 1
    o0 = obs(0, 0.0, [Nbr(1, *P1, 0.0), Nbr(2, *P2, 0.0)])
    p1_1, p2_1 = (-4.99, -1.0), (-2.0, 3.99)
    o1 = obs(1, 0.01, [Nbr(1, *p1_1, 0.0)], x=-1.99)
    o2 = obs(2, 0.02, [], x=-1.98)
    log = caplog.at_level(logging.INFO, logger=f"agent {ID}")
    with log, running(p, clock="realtime") as (w, _):
        w.ready()
        w.send(o0)
        assert w.cmd() == Cmd(
            k=0,
            id=ID,
            cmd=law.step(0.0, X0, Y0, TH0, {1: P1, 2: P2}),
            heard=[1, 2],
            age_steps=[0, 0],
        )
        w.send(o1)
        want1 = law.step(0.01, -1.99, Y0, TH0, {1: p1_1, 2: P2})
        assert w.cmd() == Cmd(k=1, id=ID, cmd=want1, heard=[1, 2], age_steps=[0, 1])
        w.send(obs(1, 0.01, [Nbr(2, *p2_1, 0.0)]))  # step 1 again: a delayed position
        w.send(obs(0, 0.0, [Nbr(1, 9.0, 9.0, 0.0)]))  # an older step: ignored
        w.send(obs(1 + max_gap + 1, 10.0, []))  # beyond the world's clock: malformed
        w.send(b"junk")
        w.send(o2)
        # the next command is step 2's, from the delayed position of 2 (1 step old)
        want2 = law.step(0.02, -1.98, Y0, TH0, {1: p1_1, 2: p2_1})
        assert w.cmd() == Cmd(k=2, id=ID, cmd=want2, heard=[1, 2], age_steps=[1, 1])
        w.send(End(k=2, reason="all_reached"))
        assert w.take("rc") == 0
        assert w.stats() == Stats(id=ID, steps=3, received={1: 2, 2: 2}, malformed=2)
        assert w.held("cmd") == []
    assert exit_reason(caplog) == "all_reached"


# ---- the end of a run, either clock ------------------------------------------------------------

CLOCKS = pytest.mark.parametrize("clock", ["lockstep", "realtime"])


def wait_until(what: str, cond: Callable[[], bool]) -> None:
    """Poll the agent's own state from the test's thread until ``cond`` holds (a deadline)."""
    deadline = time.monotonic() + WAIT_S
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {WAIT_S:g} s waiting for {what}")
        time.sleep(0.01)  # polling a condition with a deadline, not a fixed sleep


@CLOCKS
def test_a_world_not_back_within_rejoin_timeout_ends_the_agent(
    clock: str, caplog: pytest.LogCaptureFixture
) -> None:
    p = plan(rejoin_timeout=0.3)
    with caplog.at_level(logging.INFO, logger=f"agent {ID}"), running(p, clock) as (w, _):
        w.ready()
        w.send(obs(0, 0.0, [Nbr(1, *P1, 0.0)]))
        assert w.cmd().k == 0
        w.tokens.pop("world").undeclare()
        assert w.take("rc") == 0
        assert w.stats() == Stats(id=ID, steps=1, received={1: 1, 2: 0}, malformed=0)
    assert exit_reason(caplog) == "world lost"
    assert "the world is out of touch" in caplog.text


@CLOCKS
def test_a_world_back_in_time_is_followed_whatever_its_step(
    clock: str, caplog: pytest.LogCaptureFixture
) -> None:
    """Out of touch (the world's token went and came back, as when this agent's session
    dropped and Zenoh reconnected it), the world's clock moved on: its next observation is
    taken however far ahead, and the agent goes on."""
    p = plan(rejoin_timeout=30.0)
    with caplog.at_level(logging.INFO, logger=f"agent {ID}"), running(p, clock) as (w, node):
        w.ready()
        w.send(obs(0, 0.0, []))
        assert w.cmd().k == 0
        w.tokens.pop("world").undeclare()
        wait_until("the agent to see the world go", lambda: node._world_gone_at is not None)
        w.tokens["world"] = w.s.liveliness().declare_token(KEYS.alive_world)
        wait_until("the agent to see the world back", lambda: node._world_gone_at is None)
        w.send(obs(400, 4.0, []))  # 400 steps on: more than any gap in touch allows
        assert w.cmd().k == 400
        w.send(obs(401, 4.01, []))
        assert w.cmd().k == 401
        w.send(obs(900, 9.0, []))  # a jump once back in touch: not the world's clock
        w.send(End(k=401, reason="horizon"))
        assert w.take("rc") == 0
        assert w.stats() == Stats(id=ID, steps=3, received={1: 0, 2: 0}, malformed=1)
    assert exit_reason(caplog) == "horizon"
    assert "the world is back: going on" in caplog.text


@CLOCKS
def test_an_observation_that_says_rejoined_is_taken_whatever_its_step(clock: str) -> None:
    with running(plan(), clock) as (w, _):
        w.ready()
        w.send(obs(0, 0.0, []))
        assert w.cmd().k == 0
        w.send(Obs(k=700, t=7.0, x=X0, y=Y0, theta=TH0, nbrs=[], rejoined=True))
        assert w.cmd().k == 700
        # beyond the run's horizon (its last step is 6000): never the world's, rejoined or not
        w.send(Obs(k=10**6, t=1e4, x=X0, y=Y0, theta=TH0, nbrs=[], rejoined=True))
        w.send(obs(701, 7.01, []))
        assert w.cmd().k == 701
        w.send(End(k=701, reason="horizon"))
        assert w.take("rc") == 0
        assert w.stats().malformed == 1


@CLOCKS
def test_a_stop_ends_the_agent_with_its_stats(clock: str, caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger=f"agent {ID}"), running(plan(), clock) as (w, node):
        w.ready()
        w.send(obs(0, 0.0, []))
        assert w.cmd().k == 0
        node._on_signal(signal.SIGTERM, None)  # what the SIGTERM handler does
        assert w.take("rc") == 0
        assert node.stopping and node.stop_signal == signal.SIGTERM
        assert w.stats().steps == 1
    assert exit_reason(caplog) == "interrupted"


def test_a_stopped_agent_exits_130() -> None:
    """The role's entry (fleet.net.role.run) on this, the main thread: the stop arrives as
    the SIGTERM handler delivers it; the handlers it installs are put back afterwards."""
    port = free_tcp_port()
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    with open_session(hub(port)) as s:
        w = FakeWorld(s, supervisor=False)
        node = AgentNode(plan(ready_timeout=2.0), KEYS, client(port), "lockstep", False)
        node._on_signal(signal.SIGTERM, None)
        try:
            rc = role.run(node, node.run)
        finally:
            for sig, handler in saved.items():
                signal.signal(sig, handler)
        assert rc == role.EXIT_STOPPED == 130
        assert w.stats().steps == 0


@CLOCKS
def test_no_observation_for_too_long_is_a_launch_error(clock: str) -> None:
    p = plan(ready_timeout=0.3, command_timeout=0.2, rejoin_timeout=0.2)
    with running(p, clock) as (w, _):
        w.ready()
        err = w.take("error")
        assert isinstance(err, LaunchError)
        assert str(err) == f"agent {ID}: no observation from the world for too long"
        assert w.stats().steps == 0  # sent all the same


def test_no_supervisor_is_a_launch_error_before_the_agent_announces() -> None:
    with running(plan(ready_timeout=0.3), supervisor=False) as (w, _):
        err = w.take("error")
        assert isinstance(err, LaunchError)
        assert str(err) == (
            f"agent {ID}: no supervisor after 0.3 s (start one, or pass --no-supervisor)"
        )
        assert w.held("alive") == []
