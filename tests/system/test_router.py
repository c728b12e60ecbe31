"""Roles through a Zenoh router of their own: ``fleet router``, with the world a client too.

This is how a multi-host run goes when a router (``zenohd``, or ``fleet router`` where there is
none) is the meeting point: every role, the world included, is a client of it.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from pathlib import Path

import pytest
from syshelp import PAPER, Procs, assert_same_run, try_read, wait_for

from fleet.net.session import free_tcp_port
from fleet.record.reader import RecordData

DEADLINE_S = 120.0


@pytest.mark.timeout(240)
def test_a_run_through_fleet_router_equals_sim(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = procs.fleet("router", "router", "--listen", endpoint)
    wait_for(
        "the router to listen",
        lambda: "routing on" in router.stdout,
        30.0,
        alive=lambda: None if router.poll() is None else f"router exited {router.poll()}",
    )
    client = ["--run-id", run_id, "--mode", "client", "--connect", endpoint]
    out = tmp_path / "router.mcap"
    roles = [
        procs.fleet("world", "world", PAPER, *client),
        procs.fleet("supervisor", "supervisor", PAPER, "--out", out, *client),
    ]
    roles += [
        procs.fleet(f"agent {i}", "agent", PAPER, "--id", str(i), *client) for i in range(1, 5)
    ]
    for p in roles:
        assert p.wait(DEADLINE_S) == 0, p.output()
    rec = try_read(out)
    assert rec is not None and rec.complete
    assert_same_run(rec, sim_record(PAPER))
    # the router runs until told to stop, and then stops cleanly
    assert router.poll() is None
    router.popen.send_signal(signal.SIGTERM)
    assert router.wait(30.0) == 0, router.output()
    assert "stopped" in router.stdout
