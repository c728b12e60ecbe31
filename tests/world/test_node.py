"""The world node's own bookkeeping, with a real Zenoh session on loopback (no run)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

import world.node as world_node
from fleet.core.config import load_scenario
from fleet.core.transport import ZenohOptions, open_session
from fleet.core.wire import Keys
from world.node import WorldNode

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"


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
