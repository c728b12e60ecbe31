"""Secure runs: TLS, authentication and the access control, on real Zenoh on 127.0.0.1.

Every role is a real process (``fleet world``/``supervisor``/``agent`` with ``--secure DIR``,
or ``fleet up --secure``) on ``tls/127.0.0.1:<free port>``, with credentials from ``fleet
keys``. The test's own sessions hold a role's credentials (or none) and act as an outsider:

spy run      the roles started by hand, the world the hub enforcing the ACL, agent 4 last, so
             the world cannot take a step before the test has tried, with no credentials, with
             a wrong password, with another fleet's and with agent 2's: to connect, to hear
             agent 1's data, to declare agent 4's token, and then (during the run) to publish
             agent 1's commands and positions, world states and the end. The run must be
             ``fleet sim``'s, every receiver must have dropped nothing (nothing reached it),
             and the record must hold nothing from the intruders.
defence      the same forgeries through ``fleet router --secure`` with no access control (a
             router of one's own): they reach the receivers, which drop every one by its
             origin tag (and count it); the run is still ``fleet sim``'s.
up           ``fleet up --secure`` and an insecure ``fleet up`` of the paper scenario at once:
             the same trajectories.
bad input    credentials missing, expired, another role's, too open, a plain endpoint: exit
             2 naming the file or flag, no traceback.

What a receiver has read is known by the world's progress, never by sleeping: a forged message
sent when agent 2 (whose credentials the spy holds) saw step k has been routed long before the
world's step k + 50 reaches it (the router passes each session's messages on in order, and
every one of those 50 steps went through it both ways).
"""

from __future__ import annotations

import contextlib
import dataclasses
import queue
import secrets
import shutil
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from syshelp import FLEET, PAPER, Proc, Procs, assert_same_run, raw_topic, try_read, wait_for

from fleet.core.config import load_scenario
from fleet.core.control import Command
from fleet.core.errors import FleetError
from fleet.core.geometry import RangeFilter
from fleet.core.wire import Cmd, Codec, Done, Keys, Obs, State, encode
from fleet.net.identity import (
    ACL_FILE,
    KEY_FILE,
    LAUNCHER,
    ROUTER,
    SUPERVISOR,
    Credentials,
    agent_role,
    load_credentials,
)
from fleet.net.pki import make_keys
from fleet.net.session import ZenohOptions, free_tcp_port, make_config
from fleet.record.reader import RecordData, iter_messages, read_record

SC = load_scenario(PAPER)
DT = SC.run.dt
N = len(SC.ids)
LINKS = len(RangeFilter.for_scenario(SC).pairs)
OBS: Codec[Obs] = Codec(Obs)
RUN_DEADLINE_S = 120.0
READY_DEADLINE_S = 60.0
#: how long a refused session keeps trying before its open() gives up
REFUSED_MS = 800
#: steps the world must run after the last forgery before the run may end (see the docstring)
DRAIN_STEPS = 50
#: forgeries sent, one batch a step, from the step agent 2 reaches
FORGE_FROM, FORGE_STEPS = 5, 20


@pytest.fixture(scope="module")
def keys(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``fleet keys configs/paper.toml --out DIR``, the console script."""
    out = tmp_path_factory.mktemp("secure") / "keys"
    res = subprocess.run(
        [*FLEET, "keys", str(PAPER), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert "credentials of 8 roles" in res.stdout, res.stdout
    return out


@pytest.fixture(scope="module")
def other_fleet(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Credentials of the same scenario from another CA."""
    out = tmp_path_factory.mktemp("other") / "keys"
    make_keys(SC, out, days=1)
    return out


# ---- the test's own sessions ---------------------------------------------------------------


class Peer:
    """A client session of the test with some credentials; callbacks only enqueue."""

    def __init__(self, endpoint: str, creds: Credentials) -> None:
        opts = ZenohOptions(
            connect=(endpoint,), mode="client", connect_timeout_ms=30000, secure=creds
        )
        from fleet.net.session import open_session

        self.s = open_session(opts)
        self.q: queue.Queue[tuple[str, str, bytes]] = queue.Queue()
        self._keep: list[Any] = []

    def listen(self, key: str) -> None:
        put = self.q.put
        self._keep.append(
            self.s.declare_subscriber(
                key, lambda s: put(("data", str(s.key_expr), s.payload.to_bytes()))
            )
        )

    def watch(self, key: str) -> None:
        put = self.q.put
        self._keep.append(
            self.s.liveliness().declare_subscriber(
                key,
                lambda s: put(("alive", str(s.key_expr), str(s.kind).encode())),
                history=True,
            )
        )

    def close(self) -> None:
        self.s.close()


def refused(endpoint: str, opts_or_conf: Any) -> str:
    """Open a session that must be refused; the error, or fail if it connected."""
    import zenoh

    conf = opts_or_conf if isinstance(opts_or_conf, zenoh.Config) else make_config(opts_or_conf)
    try:
        s = zenoh.open(conf)
    except Exception as err:
        return str(err)
    try:
        routers = s.info.routers_zid()
    finally:
        s.close()
    raise AssertionError(f"a session connected to {endpoint} (routers {routers})")


def forged_state(k: int) -> bytes:
    """A well-formed state of the run's shape for step k; the poses 1 m off the starts."""
    return encode(
        State(
            k=k,
            t=k * DT,
            x=[a.start[0] + 1.0 for a in SC.agents],
            y=[a.start[1] + 1.0 for a in SC.agents],
            theta=[0.0] * N,
            cmd=[Command(1.0, 1.0, 1.0, 0.0, 0)] * N,
            heard=[[] for _ in range(N)],
            links=[True] * LINKS,
        )
    )


def forgeries(keys: Keys, k: int) -> list[tuple[str, bytes]]:
    """One batch sent when agent 2 saw step k: each would change the run, or be counted by its
    receiver as malformed, if it reached it. The step numbers make them unique."""
    c = Command(0.9, 2.0, 0.0, 0.0, 0)
    return [
        (keys.cmd(1), encode(Cmd(k=k, id=1, cmd=c, heard=[]))),  # agent 1's, this step
        (keys.cmd(1), encode(Cmd(k=k + 1, id=1, cmd=c._replace(omega=-2.0), heard=[]))),
        (keys.obs(1), encode(Obs(k=k + 1, t=(k + 1) * DT, x=9.0, y=9.0, theta=0.0, nbrs=[]))),
        (keys.state, forged_state(k + 1)),
        (keys.done, encode(Done(k=k, reason="all_reached", malformed=0, late=0, wall_s=1.0))),
    ]


@dataclass
class Attack:
    """What the spy sent, and saw, and the run it could not touch."""

    procs: list[Proc]
    run_id: str
    out: Path
    refusals: dict[str, str] = field(default_factory=dict)
    heard: list[tuple[str, str]] = field(default_factory=list)  # what agent 2's listener got
    observed: set[bytes] = field(default_factory=set)  # everything a supervisor could hear
    forged: dict[str, list[bytes]] = field(default_factory=dict)
    k_last_forgery: int = -1
    k_drained: int = -1

    def output(self) -> str:
        return "\n".join(p.output() for p in self.procs)

    @property
    def rec(self) -> RecordData:
        rec = try_read(self.out)
        assert rec is not None and rec.summary is not None, self.output()
        return rec


def _early(procs: list[Proc]) -> Callable[[], str | None]:
    def why() -> str | None:
        for p in procs:
            rc = p.popen.poll()
            if rc is not None:
                return f"{p.name} exited {rc}\n{p.output()}"
        return None

    return why


def _wait_tokens(peer: Peer, want: set[str], procs: list[Proc]) -> set[str]:
    seen: set[str] = set()
    deadline = time.monotonic() + READY_DEADLINE_S
    early = _early(procs)
    while not want <= seen:
        why = early()
        assert why is None, why
        assert time.monotonic() < deadline, f"tokens {sorted(want - seen)} never came"
        try:
            kind, key, what = peer.q.get(timeout=0.25)
        except queue.Empty:
            continue
        if kind == "alive" and b"PUT" in what:
            seen.add(key)
    return seen


class Spy:
    """Agent 2's credentials, twice: ``rx`` only listens (so nothing it hears is its own
    echo), ``tx`` only sends. ``rx`` follows agent 2's own observations: the world's step."""

    def __init__(self, endpoint: str, creds: Credentials, keys: Keys) -> None:
        self.keys = keys
        self.rx = Peer(endpoint, creds)
        self.tx = Peer(endpoint, creds)
        self.k = -1
        self.heard: list[tuple[str, str]] = []
        self._lock = threading.Lock()
        for key in (keys.all, keys.obs(1), keys.state, keys.done, keys.cmd(1), keys.obs(2)):
            self.rx.listen(key)
        self.rx.watch(keys.alive_all)  # agents may not watch every token: denied
        self.rx.watch(keys.alive_world)  # allowed: proves the session is live

    def pump(self, timeout: float) -> None:
        try:
            kind, key, data = self.rx.q.get(timeout=timeout)
        except queue.Empty:
            return
        while True:
            self.heard.append((kind, key))
            if kind == "data" and key == self.keys.obs(2):
                with contextlib.suppress(FleetError):  # (the End is not an Obs)
                    self.k = max(self.k, OBS.decode(data).k)
            try:
                kind, key, data = self.rx.q.get_nowait()
            except queue.Empty:
                return

    def until_step(self, k: int, procs: list[Proc]) -> None:
        deadline = time.monotonic() + RUN_DEADLINE_S
        early = _early(procs)
        while self.k < k:
            why = early()
            assert why is None, f"waiting for step {k}: {why}"
            assert time.monotonic() < deadline, f"the world never reached step {k}"
            self.pump(0.1)

    def send(self, batch: list[tuple[str, bytes]], into: dict[str, list[bytes]]) -> None:
        import zenoh

        for key, payload in batch:
            self.tx.s.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            into.setdefault(key, []).append(payload)

    def close(self) -> None:
        self.rx.close()
        self.tx.close()


@pytest.fixture(scope="module")
def attack(
    keys: Path, other_fleet: Path, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Attack]:
    tmp = tmp_path_factory.mktemp("spy")
    procs = Procs(tmp / "procs")
    run_id = f"t-spy-{secrets.token_hex(3)}"
    k = Keys(run_id)
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    out = tmp / "spy.mcap"
    common = ["--run-id", run_id, "--secure", str(keys)]
    client = ["--mode", "client", "--connect", ep]
    world = procs.fleet("world", "world", PAPER, *common, "--mode", "router", "--listen", ep)
    att = Attack(procs=[world], run_id=run_id, out=out)
    peers: list[Peer] = []
    spy: Spy | None = None
    try:
        wait_for(
            "the world to listen",
            lambda: "waiting for" in world.stderr,
            60.0,
            0.05,
            _early([world]),
        )
        observer = Peer(ep, load_credentials(keys, SUPERVISOR))
        peers.append(observer)
        observer.listen(k.all)
        observer.watch(k.alive_all)
        att.procs.append(
            procs.fleet("supervisor", "supervisor", PAPER, "--out", out, *common, *client)
        )
        for i in (1, 2, 3):
            att.procs.append(
                procs.fleet(f"agent {i}", "agent", PAPER, "--id", str(i), *common, *client)
            )
        _wait_tokens(
            observer,
            {k.alive_world, k.alive_supervisor, *(k.alive_agent(i) for i in (1, 2, 3))},
            att.procs,
        )

        # no credentials, a wrong password, another fleet's: no connection at all
        agent1 = load_credentials(keys, agent_role(1))
        plain = ZenohOptions(
            connect=(ep.replace("tls/", "tcp/"),), mode="client", connect_timeout_ms=REFUSED_MS
        )
        att.refusals["plain tcp"] = refused(ep, plain)
        tls = dataclasses.replace(plain, connect=(ep,), secure=agent1)
        conf = make_config(tls)  # TLS with the fleet's CA, but no client certificate
        conf.insert_json5("transport/link/tls/enable_mtls", "false")
        conf.insert_json5("transport/link/tls/connect_certificate", "null")
        conf.insert_json5("transport/link/tls/connect_private_key", "null")
        att.refusals["no certificate"] = refused(ep, conf)
        att.refusals["wrong password"] = refused(
            ep, dataclasses.replace(tls, secure=dataclasses.replace(agent1, password="guess"))
        )
        att.refusals["another CA"] = refused(
            ep,
            dataclasses.replace(tls, secure=load_credentials(other_fleet, agent_role(1))),
        )

        # agent 2's credentials: a token for agent 4 (the world would start without it), and
        # before the run forgeries for step 0
        spy = Spy(ep, load_credentials(keys, agent_role(2)), k)
        token = spy.tx.s.liveliness().declare_token(k.alive_agent(4))
        spy.send(forgeries(k, 0), att.forged)
        att.procs.append(procs.fleet("agent 4", "agent", PAPER, "--id", "4", *common, *client))
        # during the run: a batch every step agent 2 sees, then let the world run on
        spy.until_step(FORGE_FROM, att.procs)
        last = -1
        for _ in range(FORGE_STEPS):
            spy.until_step(last + 1, att.procs)
            last = spy.k
            spy.send(forgeries(k, last), att.forged)
        att.k_last_forgery = last
        spy.until_step(last + DRAIN_STEPS, att.procs)
        att.k_drained = spy.k
        token.undeclare()
        for p in att.procs:
            assert p.wait(RUN_DEADLINE_S) == 0, att.output()
        spy.pump(0.0)
        att.heard = list(spy.heard)
        while True:
            try:
                kind, _key, data = observer.q.get_nowait()
            except queue.Empty:
                break
            if kind == "data":
                att.observed.add(data)
        yield att
    finally:
        if spy is not None:
            spy.close()
        for p in peers:
            p.close()
        procs.cleanup()


def test_no_credentials_no_connection(attack: Attack) -> None:
    assert set(attack.refusals) == {"plain tcp", "no certificate", "wrong password", "another CA"}
    for why in attack.refusals.values():
        assert "Unable to connect" in why or "Timeout" in why, attack.refusals


def test_the_run_is_untouched_and_nothing_forged_reached_anyone(
    attack: Attack, sim_record: Callable[[Path], RecordData]
) -> None:
    rec = attack.rec
    assert rec.complete, attack.output()
    assert_same_run(rec, sim_record(PAPER))  # agent 4 was waited for; no forged command taken
    assert rec.steps[0].stopped == []
    assert attack.k_drained >= attack.k_last_forgery + DRAIN_STEPS
    assert len(rec.steps) > attack.k_drained, "the run ended before the forgeries drained"
    m = rec.summary.malformed if rec.summary else None
    assert m == {"supervisor": 0, "world": 0, "agents": {str(i): 0 for i in SC.ids}}, m


def test_the_record_holds_nothing_from_the_spy(attack: Attack) -> None:
    forged = {p for ps in attack.forged.values() for p in ps}
    assert len(forged) == (FORGE_STEPS + 1) * 5
    raw: dict[str, list[bytes]] = {}
    for topic, msg in iter_messages(attack.out):
        raw.setdefault(topic, []).append(msg.data)
    steps = len(attack.rec.steps)
    for key in ("agent/1/cmd", "agent/1/obs", "world/state", "world/done"):
        got = raw.get(raw_topic(attack.run_id, key), [])
        assert got and not forged & set(got), key
    # exactly the world's states and agent 1's commands, one a step
    assert len(raw[raw_topic(attack.run_id, "world/state")]) == steps
    assert len(raw[raw_topic(attack.run_id, "agent/1/cmd")]) == steps
    assert len(raw[raw_topic(attack.run_id, "world/done")]) == 1
    # a session with a supervisor's credentials, which hears all, heard none of it either
    assert attack.observed, "the observer heard nothing at all"
    assert not forged & attack.observed


def test_agent_2_hears_only_what_is_sent_to_agent_2(attack: Attack) -> None:
    k = Keys(attack.run_id)
    data = {key for kind, key in attack.heard if kind == "data"}
    assert data == {k.obs(2)}, data  # its own observations, nothing of agent 1's or the world's
    n_obs = sum(1 for kind, key in attack.heard if kind == "data")
    assert n_obs >= attack.k_drained
    alive = {key for kind, key in attack.heard if kind == "alive"}
    assert alive == {k.alive_world}, alive  # watching every token was denied


# ---- defence in depth: a router without the access control ---------------------------------


@pytest.mark.timeout(240)
def test_origin_tags_drop_forgeries_a_router_lets_through(
    keys: Path,
    tmp_path: Path,
    procs: Procs,
    run_id: str,
    sim_record: Callable[[Path], RecordData],
) -> None:
    d = tmp_path / "keys"
    shutil.copytree(keys, d)
    (d / ROUTER / ACL_FILE).write_text('{"access_control": {"enabled": false}}\n')
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    router = procs.fleet("router", "router", "--secure", d, "--listen", ep)
    wait_for("the router", lambda: "routing on" in router.stdout, 60.0, 0.05, _early_one(router))
    common = ["--run-id", run_id, "--secure", str(d), "--mode", "client", "--connect", ep]
    out = tmp_path / "defence.mcap"
    roles = [
        procs.fleet("world", "world", PAPER, *common),
        procs.fleet("supervisor", "supervisor", PAPER, "--out", out, *common),
    ]
    k = Keys(run_id)
    spy = Spy(ep, load_credentials(d, agent_role(2)), k)
    forged: dict[str, list[bytes]] = {}
    try:
        roles += [
            procs.fleet(f"agent {i}", "agent", PAPER, "--id", str(i), *common) for i in SC.ids
        ]
        spy.until_step(FORGE_FROM, roles)
        last = -1
        for _ in range(FORGE_STEPS):
            spy.until_step(last + 1, roles)
            last = spy.k
            spy.send(forgeries(k, last), forged)
        spy.until_step(last + DRAIN_STEPS, roles)
        for p in roles:
            assert p.wait(RUN_DEADLINE_S) == 0, "\n".join(r.output() for r in roles)
        # with no access control the spy heard what it liked: the hub did not stop it
        assert {key for kind, key in spy.heard if kind == "data"} > {k.obs(2)}
    finally:
        spy.close()
    router.popen.terminate()
    assert router.wait(30.0) == 0, router.output()
    rec = read_record(out)
    assert rec.complete
    assert_same_run(rec, sim_record(PAPER))
    # every forgery reached its receiver, which dropped it for its tag and counted it
    m = rec.summary.malformed if rec.summary else None
    assert m is not None
    assert m["world"] == len(forged[k.cmd(1)]) == 2 * FORGE_STEPS
    assert m["agents"] == {"1": FORGE_STEPS, "2": 0, "3": 0, "4": 0}, m
    assert m["supervisor"] == len(forged[k.state]) + len(forged[k.done]) == 2 * FORGE_STEPS
    states = [
        msg.data for topic, msg in iter_messages(out) if topic == raw_topic(run_id, "world/state")
    ]
    assert len(states) == len(rec.steps) and not set(forged[k.state]) & set(states)


def _early_one(p: Proc) -> Callable[[], str | None]:
    return lambda: None if p.poll() is None else f"{p.name} exited {p.poll()}\n{p.output()}"


# ---- fleet up --secure -----------------------------------------------------------------------


@pytest.mark.timeout(240)
def test_fleet_up_secure_gives_the_insecure_runs_trajectories(
    tmp_path: Path, procs: Procs, run_id: str
) -> None:
    secure = procs.fleet(
        "fleet up --secure", "up", PAPER, "--secure", "--out", tmp_path / "secure.mcap",
        "--run-id", f"{run_id}-s", "--quiet",
    )  # fmt: skip
    plain = procs.fleet(
        "fleet up", "up", PAPER, "--out", tmp_path / "plain.mcap", "--run-id", f"{run_id}-p",
        "--quiet",
    )  # fmt: skip
    assert secure.wait(RUN_DEADLINE_S) == 0, secure.output()
    assert plain.wait(RUN_DEADLINE_S) == 0, plain.output()
    s, p = read_record(tmp_path / "secure.mcap"), read_record(tmp_path / "plain.mcap")
    assert s.complete and p.complete
    assert_same_run(s, p)
    assert s.summary is not None and p.summary is not None
    assert s.summary.malformed == p.summary.malformed
    # the run's own credentials went with it
    assert not list(Path(tempfile.gettempdir()).glob(f"fleet-keys-{run_id}-s-*"))


# ---- bad credentials: exit 2, naming the file --------------------------------------------------


def test_bad_credentials_exit_2_naming_the_file(keys: Path, tmp_path: Path, procs: Procs) -> None:
    import datetime as dt

    now = dt.datetime.now(dt.UTC)
    old = tmp_path / "old"
    make_keys(SC, old, not_before=now - dt.timedelta(days=9), not_after=now - dt.timedelta(hours=1))
    loose = tmp_path / "loose"
    shutil.copytree(keys, loose)
    (loose / agent_role(3) / KEY_FILE).chmod(0o644)
    ep = f"tls/127.0.0.1:{free_tcp_port()}"
    client = ["--mode", "client", "--connect", ep]
    cases: list[tuple[list[str | Path], str]] = [
        (
            ["agent", PAPER, "--id", "1", *client, "--secure", tmp_path / "none"],
            "no such directory",
        ),
        (
            ["world", PAPER, "--mode", "router", "--listen", ep, "--secure", old],
            f"{old / 'world' / 'cert.pem'}': the certificate expired on",
        ),
        (
            ["agent", PAPER, "--id", "2", *client, "--secure", keys / agent_role(1)],
            "agent-1's credentials, not agent-2's",
        ),
        (
            [
                "supervisor",
                PAPER,
                "--out",
                tmp_path / "x.mcap",
                "--mode",
                "client",
                "--connect",
                "tcp/127.0.0.1:7447",
                "--secure",
                keys,
            ],
            "--connect: 'tcp/127.0.0.1:7447' is not a TLS endpoint",
        ),
        (["agent", PAPER, "--id", "1", "--mode", "peer", "--secure", keys], "a peer has no router"),
        (
            ["up", PAPER, "--secure", loose, "--out", tmp_path / "up.mcap", "--quiet"],
            f"{loose / 'agent-3' / 'key.pem'}': permissions 0644 are too open",
        ),
        (["router", "--listen", ep, "--secure", keys / LAUNCHER], "launcher's credentials"),
    ]
    started = [(procs.fleet(f"case {n}", *argv), want) for n, (argv, want) in enumerate(cases)]
    for p, want in started:
        assert p.wait(60.0) == 2, p.output()
        assert want in p.stderr, p.output()
        assert "Traceback" not in p.stderr, p.output()
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "up.mcap").exists()
