"""The ``fleet up`` launcher's phases, one at a time, with fake workers.

A fake worker is a tiny real Python process (``python -c``) started by the launcher's own
:meth:`Launch._spawn` (its own session and process group, its output in its log file): one
that hangs, one that crashes with a code, one that ignores SIGTERM, a world that ends on
SIGTERM and an agent that ends once the world has. The state machine (:meth:`Launch.fire`),
:meth:`Launch.plan`, :meth:`Launch._check_exits`, :meth:`Launch._stop_all`,
:meth:`Launch._watch`, :meth:`Launch._pump` and :meth:`Launch._connect` are driven directly;
where Zenoh is involved it is a real session on loopback. Every wait is for a process state,
a file's content or a message, with a deadline; every process a test starts is ended by its
process group at teardown.
"""

from __future__ import annotations

import contextlib
import dataclasses
import queue
import secrets
import signal
import socket
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

import fleet.launcher
from agent.plan import load_plan
from fleet.core.config import dumps_toml
from fleet.core.errors import BadInputError, ConfigError
from fleet.core.wire import Done, Event, FaultAck, FaultReq, Finished, Keys, Progress, encode
from fleet.launcher import (
    ACTIVE,
    TRANSITIONS,
    Failure,
    Launch,
    Phase,
    Trigger,
    Worker,
    _wait_stopped,
    make_launch,
)
from fleet.net.session import ZenohOptions, open_session

#: the longest any one wait of these tests may take (a loaded 2-core machine: generous)
WAIT_S = 10.0

# ---- fake workers: each prints "ready" once it is set up ---------------------------------------

HANG = """
import time
print("ready", flush=True)
time.sleep(600)
"""
CRASH = """
import sys
print("ready", flush=True)
print("boom: the fake worker broke", flush=True)
sys.exit({code})
"""
IGNORE_TERM = """
import signal, time
signal.signal(signal.SIGTERM, lambda *a: print("ignored SIGTERM", flush=True))
print("ready", flush=True)
while True:
    time.sleep(600)
"""
#: a world that ends the run in order when told: it leaves a mark, then exits 0
WORLD_ENDS_ON_TERM = """
import pathlib, signal, sys, time
def end(*a):
    pathlib.Path({mark!r}).write_text("ended")
    sys.exit(0)
signal.signal(signal.SIGTERM, end)
print("ready", flush=True)
while True:
    time.sleep(600)
"""
#: a world whose run ends (exit 0) once the test leaves the file ``mark``
WORLD_ENDS_ON_MARK = """
import pathlib, time
print("ready", flush=True)
while not pathlib.Path({mark!r}).exists():
    time.sleep(0.01)
"""
#: an agent that finishes by itself (exit 0) once the world's mark is there
AGENT_FOLLOWS_WORLD = WORLD_ENDS_ON_MARK


def scenario(tmp_path: Path, agent2: dict[str, Any] | None = None, **network: float) -> Path:
    """Two agents, the second with ``agent2``'s keys replaced; ``[network]`` with ``network``'s."""
    agent = {"radius": 0.2, "k": 1.0, "lambda": 5.0, "proximity": True}
    doc = {
        "run": {"name": "la", "dt": 0.01, "horizon": 1.0},
        "region": {"center": [0.0, 0.0], "R0": 3.0},
        "agents": [
            {"id": 1, "role": "leader", "start": [-1.0, 0.0], "goal": [1.0, 1.0], **agent},
            {
                "id": 2,
                "role": "follower",
                "start": [1.0, 0.0],
                "goal": [-1.0, -1.0],
                **agent,
                **(agent2 or {}),
            },
        ],
        "network": {"ready_timeout": 30.0, **network},
    }
    path = tmp_path / "la.toml"
    path.write_text(dumps_toml(doc), encoding="utf-8")
    return path


@pytest.fixture
def launch(tmp_path: Path, launches: list[Launch]) -> Callable[..., Launch]:
    """``launch(**network)``: a Launch of a two-agent scenario, as ``fleet up`` makes it."""

    def make(**network: float) -> Launch:
        la = make_launch(
            str(scenario(tmp_path, None, **network)),
            out=str(tmp_path / "run.mcap"),
            run_id=f"t-la-{secrets.token_hex(3)}",
            logs=str(tmp_path / "logs"),
            quiet=True,
        )
        launches.append(la)
        return la

    return make


def fake(la: Launch, name: str, script: str, **fmt: Any) -> Worker:
    """Start a fake worker called ``name`` as the launcher starts its own, and wait until it is
    set up (its "ready" line in its log)."""
    w = Worker(
        name,
        [sys.executable, "-c", textwrap.dedent(script).format(**fmt)],
        la.log_dir / f"{name.replace(' ', '-')}.log",
    )
    la.workers.append(w)
    la._spawn(w)
    wait(f"{name} ready", lambda: "ready" in log(w) or w.returncode() is not None)
    return w


def log(w: Worker) -> str:
    return w.log_path.read_text(encoding="utf-8", errors="replace")


def wait(what: str, cond: Callable[[], object], timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.01)  # polling a condition with a deadline, not a fixed sleep


def exited(w: Worker) -> int:
    assert w.proc is not None
    return w.proc.wait(timeout=WAIT_S)


def at(la: Launch, phase: Phase) -> Launch:
    """Bring a new launch to ``phase`` through the state machine's own transitions."""
    path = {
        Phase.STARTING: [],
        Phase.RUNNING: [Trigger.READY],
        Phase.STOPPING: [Trigger.READY, Trigger.WORLD_ENDED],
        Phase.DONE: [Trigger.READY, Trigger.WORLD_ENDED, Trigger.STOPPED],
        Phase.INTERRUPTED: [Trigger.READY, Trigger.INTERRUPT],
        Phase.FAILED: [Trigger.READY, Trigger.FAILED],
    }[phase]
    for t in path:
        la.fire(t)
    assert la.phase == phase
    return la


# ---- the state machine ------------------------------------------------------------------------


def test_the_documented_path_and_every_pair_not_in_the_table_is_a_no_op(
    launch: Callable[..., Launch],
) -> None:
    la = launch()
    assert la.phase == Phase.STARTING
    for trig, phase in [
        (Trigger.STOPPED, Phase.STARTING),  # not listed: nothing happens
        (Trigger.READY, Phase.RUNNING),
        (Trigger.READY, Phase.RUNNING),
        (Trigger.WORLD_ENDED, Phase.STOPPING),
        (Trigger.READY, Phase.STOPPING),
        (Trigger.STOPPED, Phase.DONE),
    ]:
        la.fire(trig)
        assert la.phase == phase, (trig, la.phase)
    # the machine of the module's docstring, pair by pair: anything not listed is a no-op, and
    # the end phases (DONE, FAILED, INTERRUPTED) take nothing
    live = (Phase.STARTING, Phase.RUNNING, Phase.STOPPING)
    machine = {
        (Phase.STARTING, Trigger.READY): Phase.RUNNING,
        (Phase.STARTING, Trigger.WORLD_ENDED): Phase.STOPPING,
        (Phase.RUNNING, Trigger.WORLD_ENDED): Phase.STOPPING,
        (Phase.STOPPING, Trigger.STOPPED): Phase.DONE,
        **{(p, Trigger.FAILED): Phase.FAILED for p in live},
        **{(p, Trigger.INTERRUPT): Phase.INTERRUPTED for p in live},
    }
    for phase in Phase:
        for trig in Trigger:
            probe = dataclasses.replace(la, phase=phase, failure=None)
            probe.fire(trig, Failure("why"))
            assert probe.phase == machine.get((phase, trig), phase), (phase, trig)
            moved = (phase, trig) in machine
            assert (probe.failure is not None) == moved, "a no-op records no failure either"
    assert machine == TRANSITIONS
    assert set(ACTIVE) == {Phase.STARTING, Phase.RUNNING}


def test_the_first_failure_is_the_one_kept(launch: Callable[..., Launch]) -> None:
    la = at(launch(), Phase.RUNNING)
    la.fire(Trigger.FAILED, Failure("agent 2 died", 3))
    la.fire(Trigger.FAILED, Failure("and then the supervisor", 2))
    la.fire(Trigger.INTERRUPT)  # FAILED is an end: an interrupt does not replace it
    assert la.phase == Phase.FAILED
    assert la.failure == Failure("agent 2 died", 3)


# ---- plan -------------------------------------------------------------------------------------


def test_plan_names_every_worker_and_wires_them_as_a_star(launch: Callable[..., Launch]) -> None:
    la = launch()
    la.overrides = {"agent 2": ["python", "fake.py"]}
    la.plan()
    assert [w.name for w in la.workers] == ["world", "supervisor", "agent 1", "agent 2"]
    world, sup, a1, a2 = la.workers
    assert la.endpoint == f"tcp/127.0.0.1:{la.port}"
    # the run's own processes meet at the world's Unix socket (no TCP linger), in a private
    # directory; the port is for others on this host
    assert la.hub.startswith("unixsock-stream/") and la.hub.endswith("/hub.sock")
    common = ["--run-id", la.run_id, "--clock", "lockstep"]
    listen = ["--listen", la.endpoint, "--listen", la.hub]
    assert world.argv[-10:] == [*common, "--mode", "router", *listen]
    assert world.argv[1:4] == ["-m", "fleet.cli", "world"]
    assert sup.argv[3:7] == ["supervisor", str(la.config_path), "--out", str(la.out)]
    assert sup.argv[-4:] == ["--mode", "client", "--connect", la.hub]
    assert a1.argv[1:3] == ["-m", "agent"] and a1.argv[-4:] == sup.argv[-4:]
    plan = Path(a1.argv[a1.argv.index("--plan") + 1])
    assert load_plan(plan).id == 1 and plan.parent == la.log_dir
    assert a2.argv == ["python", "fake.py"], "an override replaces the command line by name"
    assert all(w.proc is None for w in la.workers), "plan starts nothing"
    assert [w.log_path.name for w in la.workers] == [
        "world.log",
        "supervisor.log",
        "agent-1.log",
        "agent-2.log",
    ]


def test_plan_refuses_an_agent_law_that_does_not_load_naming_its_field(
    tmp_path: Path, launches: list[Launch]
) -> None:
    cfg = scenario(tmp_path, {"law": "no_such_law"})
    la = make_launch(str(cfg), out=str(tmp_path / "run.mcap"), quiet=True)  # no --logs
    launches.append(la)
    assert la.log_dir.is_dir() and not la.keep_logs
    with pytest.raises(ConfigError, match=r"agents\[1\]\.law: 'no_such_law'"):
        la.run()
    assert la.phase == Phase.STARTING
    assert all(w.proc is None for w in la.workers), "nothing was started"
    assert not la.log_dir.exists(), "the temporary log folder is removed"
    assert not la.out.exists()


def test_make_launch_refuses_a_scenario_that_cannot_run_and_a_port_in_use(
    tmp_path: Path,
) -> None:
    bad = scenario(tmp_path, {"start": [9.0, 0.0]})
    with pytest.raises(ConfigError, match=r"agents\[1\]\.start.*outside the disc O"):
        make_launch(str(bad), out=str(tmp_path / "a.mcap"), logs=str(tmp_path / "logs"))
    cfg = scenario(tmp_path)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(BadInputError, match=f"--port: cannot listen on 127.0.0.1:{port}"):
            make_launch(str(cfg), out=str(tmp_path / "b.mcap"), port=port, logs=str(tmp_path))


# ---- _check_exits: a worker that ended --------------------------------------------------------


@pytest.mark.parametrize(
    ("phase", "name", "rc", "then", "code"),
    [
        (Phase.STARTING, "agent 2", 7, Phase.FAILED, 3),
        (Phase.STARTING, "agent 2", 2, Phase.FAILED, 2),  # a role that refused its input
        (Phase.STARTING, "supervisor", 5, Phase.FAILED, 3),
        (Phase.RUNNING, "supervisor", 7, Phase.FAILED, 3),  # nothing would record the run
        (Phase.STARTING, "world", 2, Phase.FAILED, 2),
        (Phase.RUNNING, "world", 2, Phase.FAILED, 3),
        (Phase.RUNNING, "world", 0, Phase.STOPPING, None),  # the run's end, in order
        (Phase.STARTING, "world", 0, Phase.STOPPING, None),  # a run shorter than the tokens
        (Phase.STARTING, "agent 1", 0, Phase.STARTING, None),  # ended in order: never a failure
    ],
)
def test_check_exits_on_a_worker_that_ended(
    launch: Callable[..., Launch], phase: Phase, name: str, rc: int, then: Phase, code: int | None
) -> None:
    la = at(launch(), phase)
    hang = fake(la, "agent 9", HANG)
    w = fake(la, name, CRASH, code=rc)
    assert exited(w) == rc
    la._check_exits()
    assert la.phase == then
    assert hang.running(), "nobody else is touched"
    if code is None:
        assert la.failure is None
        return
    assert la.failure is not None and la.failure.code == code
    first = la.failure.message.splitlines()[0]
    assert first.startswith(f"{name} (pid {w.pid}) exited with code {rc}")
    assert "boom: the fake worker broke" in la.failure.message, "with the tail of its log"
    la.failure = None
    la._check_exits()
    assert la.failure is None, "a worker's exit is reported once"


def test_a_world_that_exited_3_with_its_done_lost_leaves_an_unfinished_record_incomplete(
    launch: Callable[..., Launch],
) -> None:
    """The world's Done never reached the launcher (its link to the hub went for a while) and
    the world exited 3: an unfinished record is incomplete, a finished one is not judged."""
    la = at(launch(), Phase.RUNNING)
    w = fake(la, "world", CRASH, code=3)
    assert exited(w) == 3 and la.done is None and la.finished is None
    la._check_exits()
    assert la.phase == Phase.FAILED
    why = la._incomplete(120, finished=False)
    assert why is not None and "120 steps and was never finished" in why, why
    assert "exited 3" in why
    assert la._incomplete(120, finished=True) is None
    w2 = at(launch(), Phase.RUNNING)
    exited(fake(w2, "world", CRASH, code=7))
    w2._check_exits()
    assert w2._incomplete(120, finished=False) is None, "only the world's own exit 3 says so"


def test_a_finished_record_says_where_the_world_ended_when_done_and_finished_were_lost(
    launch: Callable[..., Launch],
) -> None:
    """Neither the world's Done nor the supervisor's Finished reached the launcher (its own
    link to the hub went): the finished record's summary says where the world ended, and the
    record is judged by it."""
    la = at(launch(), Phase.DONE)
    assert la.done is None and la.finished is None
    assert la._incomplete(2501, finished=True) == "the world's end never came"
    assert la._incomplete(2501, finished=True, summary_k=2500) is None
    why = la._incomplete(2400, finished=True, summary_k=2500)
    assert why == "it holds 2400 steps, but the world ran 2501 (0 to 2500)", why
    # an unfinished record has no summary to go by
    assert la._incomplete(2501, finished=False, summary_k=2500) == "the world's end never came"


def test_an_agent_crashing_during_the_run_is_reported_and_the_run_goes_on(
    launch: Callable[..., Launch], capsys: pytest.CaptureFixture[str]
) -> None:
    la = at(launch(), Phase.RUNNING)
    assert la.keep_logs
    la.keep_logs = False
    w = fake(la, "agent 2", CRASH, code=7)
    assert exited(w) == 7
    la._check_exits()
    la._check_exits()
    assert la.phase == Phase.RUNNING and la.failure is None
    assert la._unexpected == [f"agent 2 (pid {w.pid}) exited with code 7"]
    assert la.keep_logs, "its log is kept for the user"
    out = capsys.readouterr().out
    assert out.count(f"agent 2 (pid {w.pid}) exited with code 7 during the run") == 1
    assert str(w.log_path) in out


def test_an_agent_killed_on_purpose_is_no_failure(launch: Callable[..., Launch]) -> None:
    la = at(launch(), Phase.RUNNING)
    w = fake(la, "agent 2", HANG)
    la._killed.add("agent 2")
    w.signal(signal.SIGKILL)
    assert exited(w) == -signal.SIGKILL
    la._check_exits()
    assert la.phase == Phase.RUNNING and la.failure is None and la._unexpected == []


# ---- _stop_all: graceful, then SIGTERM, then SIGKILL ------------------------------------------


def test_stop_all_tells_the_world_first_then_terms_then_kills_a_worker_ignoring_sigterm(
    launch: Callable[..., Launch],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.setattr(fleet.launcher, "GRACE_S", 1.0)
    monkeypatch.setattr(fleet.launcher, "KILL_AFTER_S", 1.0)
    mark = tmp_path / "world-ended"
    # the launcher's grace is the longer of GRACE_S and rejoin_timeout + 5 s (what the others
    # take to see a world gone for good): both short here
    la = at(launch(rejoin_timeout=1.5), Phase.INTERRUPTED)  # Ctrl-C during the run
    world = fake(la, "world", WORLD_ENDS_ON_TERM, mark=str(mark))
    follower = fake(la, "agent 1", AGENT_FOLLOWS_WORLD, mark=str(mark))
    stubborn = fake(la, "agent 2", IGNORE_TERM)
    la._stop_all()
    assert exited(world) == 0, "the world was told (SIGTERM) and ended in order"
    assert exited(follower) == 0, "agent 1 ended by itself once the world had: never signalled"
    assert exited(stubborn) == -signal.SIGKILL
    assert log(stubborn).count("ignored SIGTERM") == 1, "one SIGTERM, after the grace period"
    assert la.phase == Phase.INTERRUPTED and la.failure is None
    err = capsys.readouterr()
    assert f"agent 2 (pid {stubborn.pid}) did not stop; killing it" in err.err
    assert f"agent 2 (pid {stubborn.pid}) exited with code -9 when stopped" in err.out
    assert "world" not in err.err and "agent 1" not in err.err


def test_stop_all_after_the_world_ended_is_done(
    launch: Callable[..., Launch], tmp_path: Path
) -> None:
    mark = tmp_path / "world-ended"
    la = at(launch(), Phase.RUNNING)
    world = fake(la, "world", WORLD_ENDS_ON_MARK, mark=str(mark))
    agent = fake(la, "agent 1", AGENT_FOLLOWS_WORLD, mark=str(mark))
    mark.write_text("")
    assert exited(world) == 0
    la._check_exits()
    assert la.phase == Phase.STOPPING
    la._stop_all()
    assert exited(agent) == 0
    assert la.phase == Phase.DONE and la.failure is None


@pytest.mark.timeout(30)
def test_stop_all_after_a_failure_terms_everyone_at_once_frozen_ones_too(
    launch: Callable[..., Launch], monkeypatch: pytest.MonkeyPatch
) -> None:
    # a grace period no test waits out: ending within the timeout means nobody waited for it
    monkeypatch.setattr(fleet.launcher, "GRACE_S", 120.0)
    monkeypatch.setattr(fleet.launcher, "KILL_AFTER_S", 120.0)
    la = at(launch(), Phase.FAILED)
    ws = [fake(la, name, HANG) for name in ("world", "supervisor", "agent 1", "agent 2")]
    frozen = ws[3]
    frozen.signal(signal.SIGSTOP)
    la._frozen.add(frozen.name)
    assert _wait_stopped(frozen.pid, True)
    la._stop_all()
    # SIGTERM ended each one (a frozen process keeps it pending: SIGCONT came first)
    assert [exited(w) for w in ws] == [-signal.SIGTERM] * 4
    assert la.phase == Phase.FAILED and la._frozen == set()


# ---- _connect: the world must come up ---------------------------------------------------------


def test_connect_to_a_world_that_died_before_listening_fails_naming_it(
    launch: Callable[..., Launch],
) -> None:
    la = launch()  # its port is a free one: nothing listens there
    world = fake(la, "world", CRASH, code=2)
    assert la._connect() is None
    assert la.phase == Phase.FAILED and la.failure is not None
    assert la.failure.message.startswith(f"world (pid {world.pid}) exited with code 2")
    assert la.failure.code == 2, "a world that refused its input, before the run: exit 2"


# ---- with a real Zenoh hub: _watch and _pump --------------------------------------------------


class Hub:
    """The world's end of the launcher's Zenoh session: a router on a free loopback port and
    the launcher's client session to it, subscribed as :meth:`Launch.run` subscribes."""

    def __init__(self, la: Launch, world: Any, client: Any) -> None:
        self.la, self.world, self.client = la, world, client
        self.keys = Keys(la.run_id)
        self.acks: queue.Queue[FaultAck] = queue.Queue()
        self.tokens: list[Any] = []
        la._session = client

    def put(self, key: str, data: bytes) -> None:
        self.world.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)

    def token(self, key: str) -> None:
        self.tokens.append(self.world.liveliness().declare_token(key))

    def pump_until(self, what: str, cond: Callable[[], object]) -> None:
        deadline = time.monotonic() + WAIT_S
        while not cond():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {WAIT_S:g} s waiting for {what}")
            self.la._pump(0.05)


@pytest.fixture
def hub(launch: Callable[..., Launch]) -> Iterator[Callable[..., Hub]]:
    """``hub(**network)``: a launch whose client session is connected to a real router, and
    known (by its token) to be subscribed before the router sends anything."""
    with contextlib.ExitStack() as stack:

        def make(**network: float) -> Hub:
            la = launch(**network)
            world = stack.enter_context(
                open_session(ZenohOptions(mode="router", listen=(la.endpoint,)))
            )
            client = stack.enter_context(
                open_session(
                    ZenohOptions(mode="client", connect=(la.endpoint,), connect_timeout_ms=10000)
                )
            )
            stack.callback(setattr, la, "_session", None)
            h = Hub(la, world, client)
            keys = h.keys
            up = threading.Event()
            marker = f"{keys.root}/test/launcher-up"  # not a token the launcher counts

            def on_up(sample: Any) -> None:
                if str(sample.key_expr) == marker:
                    up.set()

            world.liveliness().declare_subscriber(marker, on_up, history=True)
            world.declare_subscriber(keys.fault_ack, lambda s: h.acks.put(decode_ack(s)))
            client.liveliness().declare_subscriber(keys.alive_all, la._on_alive, history=True)
            for key in (keys.supervisor_all, keys.done, keys.fault_req):
                client.declare_subscriber(key, la._on_sample)
            stack.callback(client.liveliness().declare_token(marker).undeclare)
            assert up.wait(WAIT_S), "the launcher's session did not reach the hub"
            return h

        yield make


def decode_ack(sample: Any) -> FaultAck:
    from fleet.core.wire import decode

    msg = decode(sample.payload.to_bytes())
    assert isinstance(msg, FaultAck)
    return msg


def watch_in_thread(la: Launch) -> threading.Thread:
    t = threading.Thread(target=la._watch, name="watch", daemon=True)
    t.start()
    return t


def test_watch_is_ready_on_every_token_and_stopping_when_the_world_ends(
    hub: Callable[..., Hub], tmp_path: Path
) -> None:
    h = hub()
    la, keys = h.la, h.keys
    mark = tmp_path / "run-over"
    world = fake(la, "world", WORLD_ENDS_ON_MARK, mark=str(mark))
    t = watch_in_thread(la)
    try:
        for key in (keys.alive_world, keys.alive_supervisor, keys.alive_agent(1)):
            h.token(key)
        h.token(keys.alive_agent(2))
        wait("RUNNING", lambda: la.phase != Phase.STARTING)
        assert la.phase == Phase.RUNNING
        mark.write_text("")  # the world's run is over: it exits 0
        t.join(WAIT_S)
        assert not t.is_alive(), "_watch did not return"
    finally:
        if t.is_alive():
            la.fire(Trigger.INTERRUPT)
            t.join(WAIT_S)
    assert exited(world) == 0
    assert la.phase == Phase.STOPPING and la.failure is None


def test_watch_fails_naming_the_tokens_that_never_came(hub: Callable[..., Hub]) -> None:
    h = hub(ready_timeout=0.5)
    la, keys = h.la, h.keys
    h.token(keys.alive_world)
    h.token(keys.alive_agent(1))
    h.pump_until("the tokens", lambda: len(la._seen) == 2)
    la._watch()
    assert la.phase == Phase.FAILED and la.failure is not None
    assert la.failure.message == "not ready after 0.5 s; no liveliness from agent/2, supervisor"
    assert la.failure.code == 3


def test_pump_takes_the_run_s_messages_on_their_own_keys_only(
    hub: Callable[..., Hub], capsys: pytest.CaptureFixture[str]
) -> None:
    h = hub()
    la, keys = h.la, h.keys
    d = Done(k=7, reason="horizon", malformed=0, late=0, wall_s=1.0)
    fin = Finished(path="run.mcap", steps=8, last_k=7, world_k=7, reason="horizon")
    ev = Event(step=3, t=0.3, kind="violation", agents=[1, 2], detail="collision")
    h.put(keys.done, b"\x00 garbage")  # malformed: dropped, never fatal
    h.put(keys.done, encode(d))
    h.pump_until("the Done", lambda: la.done is not None)
    # each key has one subscriber, whose messages come in order: the wrong-key ones are taken
    # in before the event that ends the wait, which comes after them on the same subscriber
    h.put(keys.progress, encode(Done(k=99, reason="forged", malformed=0, late=0, wall_s=0.0)))
    h.put(keys.progress, encode(Progress(k=3, steps=10, t=0.3, rtf=1.0, events={})))
    h.put(keys.finished, encode(fin))
    h.put(keys.event, encode(Finished(path="wrong", steps=0, last_k=0, world_k=0, reason="x")))
    h.put(keys.event, encode(ev))
    said: list[str] = []

    def event_said() -> bool:
        said.append(capsys.readouterr().out)
        return ev.line() in "".join(said)

    h.pump_until("the event", event_said)
    assert la.done == d and la.finished == fin, "a message on another key is not taken"
    assert "".join(said).count(ev.line()) == 1, "each event is said as it comes"


def test_a_fault_request_signals_the_agent_and_is_acked(hub: Callable[..., Hub]) -> None:
    h = hub()
    la, keys = h.la, h.keys
    at(la, Phase.RUNNING)
    agent = fake(la, "agent 2", HANG)

    def fault(action: str, agent_id: int = 2, n: int = 0) -> FaultAck:
        h.put(keys.fault_req, encode(FaultReq(k=5, fault=n, action=action, agent=agent_id)))
        got: list[FaultAck] = []

        def acked() -> bool:
            with contextlib.suppress(queue.Empty):
                got.append(h.acks.get_nowait())
            return bool(got)

        h.pump_until(f"the ack of {action}", acked)
        return got[0]

    assert fault("stop") == FaultAck(fault=0, action="stop", ok=True)
    assert _wait_stopped(agent.pid, True, timeout=0.0) and la._frozen == {"agent 2"}
    assert fault("cont", n=1) == FaultAck(fault=1, action="cont", ok=True)
    assert _wait_stopped(agent.pid, False, timeout=0.0) and la._frozen == set()
    nap = fault("nap", n=2)
    assert (nap.ok, nap.detail) == (False, "unknown fault action 'nap'")
    assert fault("kill", agent_id=9, n=3).detail == "agent 9 is not running"
    assert fault("kill", n=4) == FaultAck(fault=4, action="kill", ok=True)
    assert agent.returncode() == -signal.SIGKILL
    la._check_exits()
    assert la._killed == {"agent 2"}
    assert la.phase == Phase.RUNNING and la.failure is None and la._unexpected == [], (
        "killed on purpose: neither a failure nor an unexpected death"
    )
    assert fault("kill", n=5).detail == "agent 2 is not running"


def test_worker_signal_reaches_only_its_own_group_and_never_raises(
    launch: Callable[..., Launch],
) -> None:
    la = launch()
    never = Worker("agent 3", ["true"], la.log_dir / "never.log")
    never.signal(signal.SIGKILL)  # never started: nothing happens
    assert never.pid is None and never.returncode() is None and never.log_tail() == ""
    w = fake(la, "agent 1", HANG)
    other = fake(la, "agent 2", HANG)
    w.signal(signal.SIGTERM)
    assert exited(w) == -signal.SIGTERM
    w.signal(signal.SIGTERM)  # gone: nothing happens
    assert other.running()
