"""The emulated hosts themselves (netns.py): what the multi-host tests stand on.

* Two hosts reach each other over the bridge (a TCP connection from one to the other), and
  have no default route: nothing else is reachable.
* A step that fails after the first namespace was made (here the bridge: a name the kernel
  refuses) is an error naming the command, never a skip, and leaves no namespace behind.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys

import pytest

from bench import netns
from bench.netns import NetnsError, NetnsUnavailable


def build(names: tuple[str, ...]) -> netns.Network:
    try:
        return netns.build(names)
    except NetnsUnavailable as err:
        pytest.skip(f"no network namespaces here: {err}")


SERVER = """
import socket, sys
s = socket.create_server((sys.argv[1], 7000))
print("ready", flush=True)
conn, _ = s.accept()
conn.sendall(b"hello from b")
conn.close()
"""
CLIENT = """
import socket, sys
with socket.create_connection((sys.argv[1], 7000), timeout=10) as c:
    print(c.recv(64).decode(), flush=True)
"""


def test_two_hosts_reach_each_other_and_nothing_else() -> None:
    net = build(("a", "b"))
    server = None
    try:
        server = subprocess.Popen(
            net.argv("b", [sys.executable, "-c", SERVER, net["b"].addr]),
            stdout=subprocess.PIPE,
            text=True,
        )
        assert server.stdout is not None and server.stdout.readline().strip() == "ready"
        client = subprocess.run(
            net.argv("a", [sys.executable, "-c", CLIENT, net["b"].addr]),
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
        assert client.stdout.strip() == "hello from b", client.stderr
        assert server.wait(30) == 0
        routes = netns.ip("-n", net["a"].ns, "route", "show").stdout
        assert "default" not in routes and f"{netns.SUBNET}.0/{netns.PREFIX_LEN}" in routes
    finally:
        if server is not None and server.poll() is None:
            server.kill()
            server.wait(10)
        assert net.delete() == []


def test_a_failed_bridge_step_is_an_error_naming_it_and_leaves_nothing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    if (why := netns.unavailable_reason()) is not None:
        pytest.skip(f"no network namespaces here: {why}")
    netns.sweep_stale()  # build() would, and change what exists before it
    before = netns.existing()
    monkeypatch.setattr(netns, "BRIDGE", "a-bridge-name-too-long-for-linux")
    with pytest.raises(NetnsError, match=r"`ip -n fleet-\S+-bridge link add a-bridge-name"):
        netns.build(("a",))
    assert netns.existing() == before


def test_namespaces_a_dead_run_left_are_swept_and_a_live_runs_are_kept() -> None:
    """A test killed before its teardown (a timeout's SIGKILL) leaves its namespaces: the next
    build() deletes them, and never those of a run still going (named by a live pid)."""
    if (why := netns.unavailable_reason()) is not None:
        pytest.skip(f"no network namespaces here: {why}")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(30)
    stale, live = f"fleet-t{dead.pid}-abcd-world", f"fleet-t{os.getpid()}-abcd-world"
    other = "fleet-not-ours"  # not a name build() makes: never touched
    made = []
    try:
        for ns in (stale, live, other):
            netns.ip("netns", "add", ns)
            made.append(ns)
        gone = netns.sweep_stale()
        assert stale in gone and live not in gone and other not in gone
        now = netns.existing()
        assert stale not in now and live in now and other in now
    finally:
        for ns in made:
            with contextlib.suppress(subprocess.CalledProcessError):
                netns.ip("netns", "delete", ns)
