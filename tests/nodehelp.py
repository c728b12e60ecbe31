"""What the tests of the role nodes and the launcher share: a node's ``run()`` in a thread of
its own, the Zenoh options of a hub on loopback and of a client of it, and the ``launches``
fixture that ends whatever a test's launches left running."""

from __future__ import annotations

import queue
import shutil
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from fleet.launcher import Launch
from fleet.net.role import RoleNode
from fleet.net.session import ZenohOptions

#: the longest any one wait of these tests may take (a deadline, never a sleep)
WAIT_S = 10.0


@contextmanager
def node_thread(node: RoleNode, out: queue.Queue[Any], name: str) -> Iterator[None]:
    """``node.run()`` in a thread; its return (``("rc", code)``) or exception
    (``("error", err)``) goes to ``out``. On the way out an unfinished node is stopped (as by
    SIGTERM) and joined."""
    run = node.run  # every role node has one; RoleNode itself does not declare it

    def body() -> None:
        try:
            out.put(("rc", run()))
        except BaseException as err:
            out.put(("error", err))

    t = threading.Thread(target=body, name=name, daemon=True)
    t.start()
    try:
        yield
    finally:
        if t.is_alive():
            node._on_signal(signal.SIGTERM, None)
        t.join(timeout=3 * WAIT_S)
        assert not t.is_alive(), f"the {name} thread did not end"


def hub(port: int) -> ZenohOptions:
    """A router listening on loopback at ``port`` (the world's place in a run)."""
    return ZenohOptions(mode="router", listen=(f"tcp/127.0.0.1:{port}",))


def client(port: int) -> ZenohOptions:
    """A client of the hub at ``port``."""
    return ZenohOptions(mode="client", connect=(f"tcp/127.0.0.1:{port}",))


@pytest.fixture
def launches() -> Iterator[list[Launch]]:
    """Whatever a test's launches leave running is SIGKILLed by process group at the end (a
    frozen one is continued first), and reaped."""
    made: list[Launch] = []
    yield made
    for la in made:
        for w in la.workers:
            if w.running():
                w.signal(signal.SIGCONT)
                w.signal(signal.SIGKILL)
            if w.proc is not None:
                w.proc.wait(timeout=WAIT_S)
            if w.log_file is not None:
                w.log_file.close()
        if la._hub_dir is not None:  # planned, never run: its socket's directory is ours
            shutil.rmtree(la._hub_dir, ignore_errors=True)
