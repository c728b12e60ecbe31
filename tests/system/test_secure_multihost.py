"""A secure run across emulated hosts: network namespaces joined by a bridge (``netns.py``).

The hosts of ``test_multihost.py``: ``world`` (10.77.0.1, the hub, a router listening on
``tls/10.77.0.1:7447`` and enforcing the run's access control), ``supervisor`` (.2),
``agents-a`` (.3: agents 1 and 2), ``agents-b`` (.4: agents 3 and 4). The credentials are made
once with ``fleet keys configs/paper.toml --host 10.77.0.1`` (so the clients verify the world's
name, too) and each role is given its own directory of them, as on real hosts. Every address
is inside the namespaces; they are deleted at teardown; a machine that cannot make them skips,
saying why.

* The secure lockstep paper run across the hosts is ``fleet sim``'s, float for float.
* The same run with agent 3's credentials from another fleet (another CA; the directory is
  consistent in itself, so only the hub can refuse it): agent 3 never gets in, the world never
  starts (it waits for agent 3, then gives up), and nothing is recorded.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from syshelp import FLEET, PAPER, Proc, Procs, assert_same_run, config_copy, try_read, wait_for

from bench import netns
from bench.netns import NetnsUnavailable, Network
from fleet.net.identity import SUPERVISOR, WORLD, agent_role
from fleet.record.reader import RecordData, read_record

HOSTS = ("world", "supervisor", "agents-a", "agents-b")
AGENT_HOSTS = {"agents-a": (1, 2), "agents-b": (3, 4)}
PORT = 7447
RUN_DEADLINE_S = 120.0
#: the refused run: how long the world (and agent 3's connect) waits before giving up
READY_S = 8.0


@pytest.fixture
def net(procs: Procs) -> Iterator[Network]:
    try:
        n = netns.build(HOSTS)
    except NetnsUnavailable as err:
        pytest.skip(f"no network namespaces here: {err}")
    made = set(n.namespaces)
    try:
        yield n
    finally:
        try:
            procs.cleanup()
        finally:
            failed = n.delete()
        assert not failed, f"namespaces not deleted: {failed}"
        assert not made & netns.existing(), f"namespaces left: {made & netns.existing()}"


def make_keys(out: Path, *extra: str) -> Path:
    res = subprocess.run(
        [*FLEET, "keys", str(PAPER), "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    return out


def host_dirs(keys: Path, root: Path) -> dict[str, Path]:
    """Each role's own directory, copied to where its 'host' keeps it."""
    out = {}
    for role in (WORLD, SUPERVISOR, *(agent_role(i) for i in (1, 2, 3, 4))):
        dst = root / role
        shutil.copytree(keys / role, dst)
        out[role] = dst
    return out


def start_roles(
    net: Network, procs: Procs, cfg: Path, run_id: str, out: Path, creds: dict[str, Path]
) -> dict[str, Proc]:
    endpoint = f"tls/{net['world'].addr}:{PORT}"
    client = ["--run-id", run_id, "--mode", "client", "--connect", endpoint]

    def role(host: str, name: str, *args: str | Path) -> Proc:
        return procs.start(name, net.argv(host, [*FLEET, *(str(a) for a in args)]))

    world = role(
        "world",
        "world",
        "world",
        cfg,
        "--run-id",
        run_id,
        "--mode",
        "router",
        "--listen",
        endpoint,
        "--secure",
        creds[WORLD],
    )
    wait_for(
        "the world to listen",
        lambda: "waiting for" in world.stderr,
        60.0,
        0.05,
        early({"world": world}),
    )
    started = {
        "world": world,
        "supervisor": role(
            "supervisor",
            "supervisor",
            "supervisor",
            cfg,
            "--out",
            out,
            *client,
            "--secure",
            creds[SUPERVISOR],
        ),
    }
    for host, ids in AGENT_HOSTS.items():
        for i in ids:
            started[f"agent {i}"] = role(
                host,
                f"agent {i}",
                "agent",
                cfg,
                "--id",
                str(i),
                *client,
                "--secure",
                creds[agent_role(i)],
            )
    return started


def early(started: dict[str, Proc]) -> Callable[[], str | None]:
    def why() -> str | None:
        gone = {n: p.popen.poll() for n, p in started.items() if p.popen.poll() is not None}
        return (
            f"exited early: {gone}\n" + "\n".join(p.output() for p in started.values())
            if gone
            else None
        )

    return why


def outputs(started: dict[str, Proc]) -> str:
    return "\n".join(p.output() for p in started.values())


@pytest.mark.timeout(240)
def test_a_secure_run_across_hosts_equals_sim(
    tmp_path: Path,
    net: Network,
    procs: Procs,
    run_id: str,
    sim_record: Callable[[Path], RecordData],
) -> None:
    keys = make_keys(tmp_path / "keys", "--host", net["world"].addr)
    creds = host_dirs(keys, tmp_path / "hosts")
    out = tmp_path / "secure.mcap"
    started = start_roles(net, procs, PAPER, run_id, out, creds)
    for name, p in started.items():
        assert p.wait(RUN_DEADLINE_S) == 0, f"{name}\n{outputs(started)}"
    rec = read_record(out)
    assert rec.complete
    assert_same_run(rec, sim_record(PAPER))
    m = rec.summary.malformed if rec.summary else None
    assert m == {"supervisor": 0, "world": 0, "agents": {str(i): 0 for i in (1, 2, 3, 4)}}, m


@pytest.mark.timeout(240)
def test_an_agent_of_another_ca_is_refused(
    tmp_path: Path, net: Network, procs: Procs, run_id: str
) -> None:
    keys = make_keys(tmp_path / "keys", "--host", net["world"].addr)
    other = make_keys(tmp_path / "other", "--host", net["world"].addr)
    creds = host_dirs(keys, tmp_path / "hosts")
    shutil.rmtree(creds[agent_role(3)])
    shutil.copytree(other / agent_role(3), creds[agent_role(3)])  # signed by the other CA
    cfg = config_copy(PAPER, tmp_path / "paper.toml", network={"ready_timeout": READY_S})
    out = tmp_path / "refused.mcap"
    started = start_roles(net, procs, cfg, run_id, out, creds)
    codes = {n: p.wait(RUN_DEADLINE_S) for n, p in started.items()}
    report = f"{codes}\n{outputs(started)}"
    # agent 3 never got a session: the hub refused its certificate (and it the hub's)
    assert codes["agent 3"] == 3, report
    assert "cannot open a Zenoh session" in started["agent 3"].stderr, report
    # the world waited for agent 3 alone, and never took a step
    assert codes["world"] == 3, report
    assert "waiting for agent 3" in started["world"].stderr, report
    assert "all ready" not in started["world"].stderr, report
    rec = try_read(out)
    assert rec is None or not rec.steps, report
    # the others were in, and left, having answered nothing, when the world gave up
    for i in (1, 2, 4):
        assert codes[f"agent {i}"] == 0, report
        assert ": 0 steps," in started[f"agent {i}"].stderr, report
