"""The world's Zenoh runtime settings reach Zenoh (world/node.py, ``world_runtime``).

The world is the hub every client's link ends at, and closing the TCP link of a client that was
cut off can hold one of Zenoh's receive threads for up to its TCP linger
(eclipse-zenoh/zenoh#1101); so the world asks Zenoh for two receive threads a client, and two
more (``rx_threads``), in place of its default 2. These tests start a real
``fleet world`` as a router, connect a client to it (that is when Zenoh makes its receive
runtime, all its threads at once) and count the world process's receive threads as the kernel
names them (``/proc/<pid>/task/*/comm``: ``rx-0``, ``rx-1``, ...): the world's own setting, or
the user's ``ZENOH_RUNTIME`` when one is set.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest
from syshelp import FLEET, PAPER, Procs, wait_for

from fleet.core.config import load_scenario
from fleet.net.session import ZenohOptions, free_tcp_port, open_session
from world.node import rx_threads as threads_for
from world.node import world_runtime

START_S = 30.0
RX = re.compile(r"rx-\d+")


def rx_threads(pid: int) -> int:
    n = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            comm = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
        except OSError:
            continue  # a thread that has just ended
        n += bool(RX.fullmatch(comm))
    return n


def world_rx_threads(procs: Procs, run_id: str, want: int) -> int:
    """A world's receive threads, once a client's link to it is up and ``want`` of them (or
    more) have started: Zenoh starts them one after the other (fails at the deadline, with the
    count, if they never reach ``want``)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    argv = ["world", str(PAPER), "--run-id", run_id, "--mode", "router", "--listen", endpoint]
    world = procs.start("world", [*FLEET, *argv, "--no-supervisor"])

    def dead() -> str | None:
        rc = world.poll()
        return None if rc is None else f"the world exited {rc}\n{world.output()}"

    wait_for("the world to listen", lambda: "waiting for" in world.stderr, START_S, alive=dead)
    with open_session(ZenohOptions(mode="client", connect=(endpoint,))):
        seen: list[int] = []

        def enough() -> int | None:
            seen.append(rx_threads(world.pid))
            return seen[-1] if seen[-1] >= want else None

        try:
            n = wait_for(f"{want} receive threads", enough, START_S, alive=dead)
        except AssertionError as err:
            raise AssertionError(f"{err}: the world had {seen[-1:]} receive threads") from None
    world.popen.terminate()
    assert world.wait(60) == 130, world.output()
    return n


def test_the_world_gets_the_receive_threads_it_asks_for(
    procs: Procs, run_id: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    agents = len(load_scenario(PAPER).ids)
    m = re.search(r"worker_threads:\s*(\d+)", world_runtime(agents))
    # two for each client (the agents, the supervisor and the launcher), and two more
    assert m is not None and int(m.group(1)) == threads_for(agents + 2) == 2 * (agents + 2) + 2
    monkeypatch.delenv("ZENOH_RUNTIME", raising=False)
    want = int(m.group(1))
    assert world_rx_threads(procs, run_id, want) == want


def test_a_runtime_of_the_users_own_is_left_as_it_is(
    procs: Procs, run_id: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ZENOH_RUNTIME", "(rx: (worker_threads: 3))")
    assert world_rx_threads(procs, run_id, 3) == 3
