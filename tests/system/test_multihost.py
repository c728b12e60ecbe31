"""The roles on separate hosts: Linux network namespaces joined by a bridge.

Five namespaces per test, named with the test process's pid and random hex so that parallel
runs never clash (see ``netns.py``): ``world`` (10.77.0.1), ``supervisor`` (.2), ``agents-a``
(.3: agents 1 and 2 of the paper, or 1-50 of ``configs/fleet100.toml``), ``agents-b`` (.4:
agents 3 and 4, or 51-100), and one holding only the bridge. No
address outside them is ever used (the hosts have no default route). Each role is started with
``ip netns exec <ns> fleet <role> ...``, the multi-host commands of docs/command-line.md: the
world a router listening on ``tcp/10.77.0.1:7447``, everyone else a client connecting to it,
once the world has announced itself. The namespaces are deleted at teardown, whatever
happened; a machine that cannot make them (not root, no ``ip``, ``ip netns add`` refused)
skips these tests, saying why.

* Lockstep: the paper scenario across the four hosts records every step, every process exits
  0, and the trajectories are ``fleet sim``'s, float for float; so do 100 agent processes,
  fifty a host, for 100 steps.
* Realtime, one agent host cut off for good (its only interface taken down): once their
  lease runs out the world holds that host's agents out of touch, and once
  ``[network] rejoin_timeout`` (2 s here) has passed without them it loses exactly them
  (``agent_lost`` for 3 and 4, stopped from then on) and runs on to its horizon with the
  others; the world and the supervisor finish with code 0 and a complete record; nothing the
  test started is left; the cut-off agents wait as long for the world, then exit by themselves
  (code 0, "world lost"); the healthy host's agents keep being driven and their stats reach
  the record.
* Realtime, the same host cut off for 3 s, then back (its interface up again): Zenoh's
  clients reconnect by themselves, the world takes its agents back (``agent_rejoined``, no
  ``agent_lost``), drives them again to the end, and every process ends in order with a
  complete record: the paper's two agents at 100 Hz, and fifty of 100 agents at 20 Hz.

If the healthy host's agents stop being driven after the cut (the hub stalled, whatever the
cause: Zenoh's TCP linger on closing links, eclipse-zenoh/zenoh#1101, is one that the world's
receive threads, one per possible client and more, are there to keep off;
tests/system/test_zenoh_runtime.py checks Zenoh gets them), the test fails: that is a fault
to fix, not an expectation.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from syshelp import (
    CONFIGS,
    FLEET,
    PAPER,
    Proc,
    Procs,
    all_gone,
    assert_same_run,
    config_copy,
    events,
    raw_topic,
    wait_for,
    world_k,
)

from bench import netns
from bench.netns import NetnsUnavailable, Network
from fleet.core.config import load_scenario
from fleet.record.reader import RecordData, read_record

#: the emulated hosts, in address order (10.77.0.1, .2, ...)
HOSTS = ("world", "supervisor", "agents-a", "agents-b")
AgentHosts = Mapping[str, tuple[int, ...]]
#: which agents run on which host (configs/paper.toml has agents 1-4)
AGENT_HOSTS: AgentHosts = {"agents-a": (1, 2), "agents-b": (3, 4)}
#: the host the realtime test cuts off, and the one that stays
CUT_HOST, KEPT_HOST = "agents-b", "agents-a"
PORT = 7447
FLEET100 = CONFIGS / "fleet100.toml"
#: a whole paper run, lockstep, on a busy 2-core machine (about 3 s idle), or 100 agents
#: starting and running HUNDRED_LOCKSTEP_S of sim time
RUN_DEADLINE_S = 300.0
HUNDRED_LOCKSTEP_S = 1.0
#: the realtime run: horizon (s of sim = wall time) and the world's step before the cut
RT_HORIZON_S = 8.0
CUT_AFTER_STEPS = 50
#: the cut-for-good run's rejoin_timeout (s): short, so that the loss comes well before the end
RT_REJOIN_S = 2.0
#: the cut-and-restore run: the link is down this long (at least until the world has seen both
#: agents go), and the horizon leaves time to be driven again after their return
DOWN_S = 3.0
RESTORE_HORIZON_S = 20.0
#: the healthy agents must still be driven this near the end (0.5 s): a hub that stalls after
#: the cut and does not recover fails, while a step or two of load-made staleness does not
LAST_STEPS = 50


@pytest.fixture
def net(procs: Procs) -> Iterator[Network]:
    """The emulated hosts; deleted at teardown, after every process started in them ended."""
    try:
        n = netns.build(HOSTS)
    except NetnsUnavailable as err:
        pytest.skip(f"no network namespaces here: {err}")
    made = set(n.namespaces)
    try:
        yield n
    finally:
        try:
            procs.cleanup()  # nothing of a run may outlive its hosts (by process group)
        finally:
            failed = n.delete()
        assert not failed, f"namespaces not deleted: {failed}"
        assert not made & netns.existing(), f"namespaces left: {made & netns.existing()}"


def start_roles(
    net: Network,
    procs: Procs,
    cfg: Path,
    run_id: str,
    out: Path,
    *extra: str,
    agent_hosts: AgentHosts = AGENT_HOSTS,
) -> dict[str, Proc]:
    """The world, the supervisor and the agents, each on its host, by the role commands."""
    endpoint = f"tcp/{net['world'].addr}:{PORT}"
    common = ["--run-id", run_id, *extra]
    client = ["--mode", "client", "--connect", endpoint]

    def role(host: str, name: str, *args: str) -> Proc:
        return procs.start(name, net.argv(host, [*FLEET, *args]))

    world = role(
        "world", "world", "world", str(cfg), *common, "--mode", "router", "--listen", endpoint
    )
    # the world's host is up first, as on a real deployment: the others join a world that has
    # announced itself (it logs this line once its liveliness token is declared)
    wait_for(
        "the world to announce itself",
        lambda: "waiting for" in world.stderr,
        60.0,
        alive=early_exit({"world": world}),
    )
    started = {
        "world": world,
        "supervisor": role(
            "supervisor", "supervisor", "supervisor", str(cfg), "--out", str(out), *common, *client
        ),
    }
    for host, ids in agent_hosts.items():
        for i in ids:
            started[f"agent {i}"] = role(
                host, f"agent {i}", "agent", str(cfg), "--id", str(i), *common, *client
            )
    return started


def host_of(name: str, agent_hosts: AgentHosts = AGENT_HOSTS) -> str:
    if not name.startswith("agent "):
        return name
    i = int(name.split()[1])
    return next(h for h, ids in agent_hosts.items() if i in ids)


def outputs(started: Mapping[str, Proc]) -> str:
    return "\n".join(p.output() for p in started.values())


def early_exit(started: Mapping[str, Proc]) -> Callable[[], str | None]:
    """For :func:`wait_for`: a reason to stop waiting once any role has exited."""

    def why() -> str | None:
        codes = {n: p.popen.poll() for n, p in started.items()}
        gone = {n: rc for n, rc in codes.items() if rc is not None}
        return f"exited early: {gone}\n{outputs(started)}" if gone else None

    return why


def assert_on_their_hosts(
    net: Network, started: Mapping[str, Proc], agent_hosts: AgentHosts = AGENT_HOSTS
) -> None:
    """Every role runs in its own host's namespace (``ip netns exec`` execs: same pid)."""
    for name, p in started.items():
        want = host_of(name, agent_hosts)

        def there(pid: int = p.pid, want: str = want) -> bool:
            return net.host_of(pid) == want

        wait_for(f"{name} (pid {p.pid}) in {net[want].ns}", there, 10.0, alive=early_exit(started))


def wait_exits(started: Mapping[str, Proc], timeout: float) -> dict[str, tuple[int, float]]:
    """Each role's exit code and the (monotonic) time its exit was seen; fails at the
    deadline naming what still runs, with the outputs."""
    deadline = time.monotonic() + timeout
    done: dict[str, tuple[int, float]] = {}
    while True:
        for name, p in started.items():
            if name not in done and (rc := p.poll()) is not None:
                done[name] = (rc, time.monotonic())
        if len(done) == len(started):
            return done
        if time.monotonic() >= deadline:
            running = [p for n, p in started.items() if n not in done]
            names = ", ".join(f"{p.name} (pid {p.pid})" for p in running)
            raise AssertionError(
                f"still running {timeout:g} s on: {names}; exited: {done}\n{outputs(started)}"
            )
        time.sleep(0.02)  # polling the exits, with a deadline


def assert_nothing_left(net: Network, started: Mapping[str, Proc]) -> None:
    """No process the test started, nor any descendant of one, nor anything in its hosts."""
    seen: dict[int, int] = {}
    for p in started.values():
        assert p.popen.returncode is not None, f"{p.name} was not reaped"
        seen.update(p.seen)
    assert all_gone(seen.items()) == [], all_gone(seen.items())
    assert net.pids() == {}, f"processes left in the hosts: {net.pids()}"


@dataclass(frozen=True)
class Fleet:
    """A scenario spread over the two agent hosts, cut to ``run`` (and ``network``) for the
    test: the paper's 4 agents, two a host, or 100 agent processes, fifty a host."""

    config: Path
    agent_hosts: AgentHosts
    network: Mapping[str, float] = field(default_factory=dict)
    #: the realtime run's own [run] values (beside its horizon)
    realtime_run: Mapping[str, float] = field(default_factory=dict)


PAPER_FLEET = Fleet(PAPER, AGENT_HOSTS)
#: 100 agent processes starting on two busy cores (each validates the scenario itself, as
#: ``fleet agent CONFIG`` does) may take longer than the default ready_timeout (30 s)
HUNDRED = Fleet(
    FLEET100,
    {"agents-a": tuple(range(1, 51)), "agents-b": tuple(range(51, 101))},
    {"ready_timeout": 180.0},
    {"dt": 0.05},  # 20 Hz, the rate issue 19 holds 100 agents to in real time
)
FLEETS = [pytest.param(PAPER_FLEET, id="paper"), pytest.param(HUNDRED, id="hundred")]


@pytest.mark.timeout(400)
@pytest.mark.parametrize("fleet", FLEETS)
def test_a_lockstep_run_across_four_hosts_is_the_run_fleet_sim_makes(
    tmp_path: Path,
    net: Network,
    procs: Procs,
    run_id: str,
    sim_record: Callable[[Path], RecordData],
    fleet: Fleet,
) -> None:
    if fleet is PAPER_FLEET:  # the whole paper run, to its goals
        cfg, reason = PAPER, "all_reached"
    else:  # 100 steps of 100 agents: a run cut at its horizon
        cfg = config_copy(
            fleet.config,
            tmp_path / "hundred.toml",
            run={"horizon": HUNDRED_LOCKSTEP_S, "stop_when_done": False},
            network=fleet.network,
        )
        reason = "horizon"
    sc = load_scenario(cfg)
    out = tmp_path / "multihost.mcap"
    started = start_roles(net, procs, cfg, run_id, out, agent_hosts=fleet.agent_hosts)
    assert set(started) == {"world", "supervisor", *(f"agent {i}" for i in sc.ids)}
    assert_on_their_hosts(net, started, fleet.agent_hosts)
    exits = wait_exits(started, RUN_DEADLINE_S)
    codes = {n: rc for n, (rc, _) in exits.items()}
    assert codes == dict.fromkeys(started, 0), f"{codes}\n{outputs(started)}"
    rec = read_record(out)
    assert rec.complete and rec.summary is not None
    assert rec.config.run_id == run_id and rec.config.clock == "lockstep"
    assert rec.summary.reason == reason, rec.summary
    assert rec.summary.world_k is not None
    assert [s.k for s in rec.steps] == list(range(rec.summary.world_k + 1)), "a step is missing"
    assert_same_run(rec, sim_record(cfg))
    # every message crossed the bridge: per agent one observation a step (and the End), one
    # command a step and its final stats; one state a step and the world's Done
    steps = len(rec.steps)
    want = {raw_topic(run_id, "world/state"): steps, raw_topic(run_id, "world/done"): 1}
    for i in sc.ids:
        want[raw_topic(run_id, f"agent/{i}/obs")] = steps + 1
        want[raw_topic(run_id, f"agent/{i}/cmd")] = steps
        want[raw_topic(run_id, f"agent/{i}/stats")] = 1
    assert rec.raw_counts == want
    assert rec.summary.received == {str(i): {str(j): steps for j in sc.hears(i)} for i in sc.ids}
    assert rec.summary.malformed == {
        "supervisor": 0,
        "world": 0,
        "agents": {str(i): 0 for i in sc.ids},
    }
    assert_nothing_left(net, started)


@pytest.mark.timeout(180)
def test_an_agent_host_cut_off_mid_run_loses_exactly_its_agents(
    tmp_path: Path, net: Network, procs: Procs, run_id: str
) -> None:
    cfg = config_copy(
        PAPER,
        tmp_path / "rt.toml",
        run={"horizon": RT_HORIZON_S, "stop_when_done": False},
        network={"rejoin_timeout": RT_REJOIN_S},
    )
    sc = load_scenario(cfg)
    cut, kept = AGENT_HOSTS[CUT_HOST], AGENT_HOSTS[KEPT_HOST]
    out = tmp_path / "cut.mcap"
    started = start_roles(net, procs, cfg, run_id, out, "--clock", "realtime")
    assert_on_their_hosts(net, started)

    def under_way() -> int | None:
        k = world_k(out)  # the world's states as the record holds them raw, as they come
        return k if k is not None and k >= CUT_AFTER_STEPS else None

    k_cut = wait_for(
        f"{CUT_AFTER_STEPS} steps in the record",
        under_way,
        90.0,
        interval=0.1,
        alive=early_exit(started),
    )
    # (k_cut: the world had run at least this far when the link went down)
    t_cut = time.monotonic()
    net.link_down(CUT_HOST)
    exits = wait_exits(started, 90.0)
    codes = {n: rc for n, (rc, _) in exits.items()}
    report = f"{codes}\n{outputs(started)}"

    # the others ran to the end: the world to its horizon, the supervisor confirmed its record
    for name in ("world", "supervisor", *(f"agent {i}" for i in kept)):
        assert exits[name][0] == 0, f"{name} exited {exits[name][0]}\n{report}"
    for i in kept:
        assert "exit (horizon)" in started[f"agent {i}"].stderr, report
    world_log = started["world"].stderr
    assert "the supervisor confirmed every step up to" in world_log, report
    for i in sc.ids:
        assert (f"agent {i} is out of touch" in world_log) == (i in cut), report
        assert (f"agent {i} did not come back within" in world_log) == (i in cut), report

    rec = read_record(out)
    assert rec.complete and rec.summary is not None
    assert rec.config.clock == "realtime" and rec.summary.reason == "horizon", rec.summary
    assert rec.summary.world_k == sc.steps
    assert [s.k for s in rec.steps] == list(range(sc.steps + 1)), "a step is missing"
    # exactly the cut host's agents were lost, after the cut, with the run well under way
    lost = sorted((e.agents, e.step) for e in events(rec, "agent_lost"))
    assert [a for a, _ in lost] == [[i] for i in cut], lost
    lost_step = max(k for _, k in lost)
    assert all(k >= k_cut for _, k in lost), (lost, k_cut)
    assert lost_step <= sc.steps - 100, f"lost at step {lost_step}: cut too late to show much"
    assert rec.summary.agents_lost == list(cut)
    for i in cut:
        # their commands went stale first (stale_after 0.1 s < the lease), then they were lost
        missing = [e.step for e in events(rec, "command_missing") if i in e.agents]
        assert any(k <= lost_step for k in missing), (i, missing, lost_step)
        (ev,) = [e for e in events(rec, "agent_lost") if e.agents == [i]]
        assert "did not come back within network.rejoin_timeout = 2 s" in ev.detail, ev
        # out of touch (its token gone) before it was lost, and never taken back
        assert any(i in s.away for s in rec.steps[:lost_step]), f"agent {i} was never away"
    assert events(rec, "agent_rejoined") == []
    n_of = {i: n for n, i in enumerate(sc.ids)}
    for s in rec.steps[lost_step:]:
        for i in cut:
            assert i in s.stopped, f"step {s.k}: agent {i} is not stopped"
            assert s.cmd[n_of[i]].u == 0.0 and s.cmd[n_of[i]].omega == 0.0
    received = rec.summary.received or {}
    assert not {str(i) for i in cut} & set(received), f"stats from a cut-off agent: {received}"
    # (no claim about violations: agent 2 hears only agent 1, so it may run into agent 3, which
    # the cut left standing in its way; that is the scenario, not the network)
    assert_nothing_left(net, started)

    # the cut-off agents noticed that the world had gone (its lease ran out), waited
    # rejoin_timeout for it and exited; not on their own idle timeout, which would mean they
    # never saw it go
    for i in cut:
        rc, t_exit = exits[f"agent {i}"]
        err = started[f"agent {i}"].stderr
        assert "no observation from the world for too long" not in err, (
            f"agent {i} never noticed the world go: it exited {rc} "
            f"{t_exit - t_cut:.1f} s after the cut, on its own idle timeout\n{report}"
        )
        assert rc == 0, f"agent {i} exited {rc}\n{report}"
        assert "the world is out of touch" in err and "exit (world lost)" in err, report

    # the healthy host's agents kept going: driven after the loss, their stats in the record
    problems = []
    for i in kept:
        if not any(i not in s.stopped for s in rec.steps[lost_step + 1 :]):
            problems.append(f"agent {i} was never driven after step {lost_step}")
        elif not any(i not in s.stopped for s in rec.steps[-LAST_STEPS:]):
            driven = [s.k for s in rec.steps[lost_step + 1 :] if i not in s.stopped]
            problems.append(
                f"agent {i} was not driven in the run's last {LAST_STEPS} steps (last driven at "
                f"step {driven[-1]} of {rec.steps[-1].k}): the world stopped driving it"
            )
        if str(i) not in received:
            problems.append(f"agent {i}'s stats are not in the record")
    assert not problems, "; ".join(problems) + f"\n{report}"


@pytest.mark.timeout(400)
@pytest.mark.parametrize("fleet", FLEETS)
def test_an_agent_host_cut_off_and_restored_has_its_agents_rejoin(
    tmp_path: Path, net: Network, procs: Procs, run_id: str, fleet: Fleet
) -> None:
    cfg = config_copy(
        fleet.config,
        tmp_path / "restore.toml",
        run={"horizon": RESTORE_HORIZON_S, "stop_when_done": False, **fleet.realtime_run},
        network=fleet.network,
    )
    sc = load_scenario(cfg)
    cut = fleet.agent_hosts[CUT_HOST]
    out = tmp_path / "restore.mcap"
    started = start_roles(
        net, procs, cfg, run_id, out, "--clock", "realtime", agent_hosts=fleet.agent_hosts
    )
    assert_on_their_hosts(net, started, fleet.agent_hosts)

    def under_way() -> int | None:
        k = world_k(out)  # the world's states as the record holds them raw, as they come
        return k if k is not None and k >= CUT_AFTER_STEPS else None

    k_cut = wait_for(
        f"{CUT_AFTER_STEPS} steps in the record",
        under_way,
        90.0,
        interval=0.1,
        alive=early_exit(started),
    )
    t_cut = time.monotonic()
    net.link_down(CUT_HOST)
    world = started["world"]
    # down until the world has seen both agents go (their lease ran out) and DOWN_S is over:
    # the world's own words say when, not a sleep
    wait_for(
        "the world to see the cut-off agents go",
        lambda: all(f"agent {i} is out of touch" in world.stderr for i in cut),
        60.0,
        alive=early_exit(started),
    )
    wait_for(f"{DOWN_S:g} s of the link down", lambda: time.monotonic() - t_cut >= DOWN_S, 60.0)
    net.link_up(CUT_HOST)
    exits = wait_exits(started, 120.0)
    codes = {n: rc for n, (rc, _) in exits.items()}
    report = f"{codes}\n{outputs(started)}"
    assert codes == dict.fromkeys(started, 0), report
    for i in sc.ids:
        assert "exit (horizon)" in started[f"agent {i}"].stderr, report
    world_log = world.stderr
    assert "the supervisor confirmed every step up to" in world_log, report
    for i in cut:
        assert f"agent {i} is back after" in world_log, report

    rec = read_record(out)
    assert rec.complete and rec.summary is not None
    assert rec.summary.reason == "horizon" and rec.summary.world_k == sc.steps
    assert [s.k for s in rec.steps] == list(range(sc.steps + 1)), "a step is missing"
    assert rec.summary.missing_steps is None and rec.summary.agents_lost == []
    assert events(rec, "agent_lost") == []
    back = {e.agents[0]: e for e in events(rec, "agent_rejoined")}
    assert sorted(back) == list(cut), rec.events
    for i in cut:
        ev = back[i]
        away = [s.k for s in rec.steps if i in s.away]
        assert away and away[0] > k_cut and ev.step == away[-1] + 1, (i, away[:3], ev)
        # driven again after its return, to the end (its commands come again)
        driven = [s.k for s in rec.steps[ev.step :] if i not in s.stopped]
        assert driven, f"agent {i} was never driven after it rejoined at step {ev.step}"
        assert any(s.k >= sc.steps - LAST_STEPS for s in rec.steps if s.k in set(driven)), (
            f"agent {i} was not driven near the end after it rejoined\n{report}"
        )
    # the gap shows in the links' counts: positions to or from each cut agent were blocked
    stats = rec.summary.link_stats or []
    for i in cut:
        assert any(st.blocked > 0 for st in stats if i in st.link), (i, stats)
    received = rec.summary.received or {}
    assert {str(i) for i in sc.ids} == set(received), f"stats missing: {received}"
    assert_nothing_left(net, started)
