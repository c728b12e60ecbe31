"""Zenoh connection flags: a real Config, validated, with multicast scouting off."""

from __future__ import annotations

import argparse
import json

import pytest

from fleet.core.errors import BadInputError, TransportError
from fleet.net.session import (
    ZenohOptions,
    add_zenoh_arguments,
    free_tcp_port,
    make_config,
    open_session,
)


def _parse(argv: list[str]) -> ZenohOptions:
    p = argparse.ArgumentParser()
    add_zenoh_arguments(p)
    return ZenohOptions.from_args(p.parse_args(argv), lease_ms=1500)


def test_flags_become_a_zenoh_config() -> None:
    opts = _parse(
        ["--connect", "tcp/127.0.0.1:7447", "--listen", "tcp/127.0.0.1:0", "--mode", "peer"]
    )
    conf = make_config(opts)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1500


def test_a_peer_listens_on_loopback_only_by_default() -> None:
    conf = make_config(_parse([]))
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]


@pytest.mark.parametrize(
    ("argv", "flag"),
    [
        (["--connect", "127.0.0.1:7447"], "--connect"),
        (["--listen", "tcp"], "--listen"),
        (["--config", "/nonexistent/zenoh.json5"], "--config"),
    ],
)
def test_bad_flags_are_bad_input_naming_the_flag(argv: list[str], flag: str) -> None:
    with pytest.raises(BadInputError, match=flag):
        make_config(_parse(argv))


def test_a_client_whose_router_is_down_fails_to_open() -> None:
    port = free_tcp_port()
    # a short connect timeout: the same failure as after the default 30 s, sooner
    opts = ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",), mode="client", connect_timeout_ms=2000)
    with pytest.raises(TransportError, match="cannot open"):
        open_session(opts).close()


def test_a_real_session_opens_and_closes_on_loopback() -> None:
    with open_session(ZenohOptions()) as s:
        assert str(s.zid())


@pytest.mark.parametrize(
    ("connect", "listen", "warned"),
    [
        ((), ("tcp/127.0.0.1:7447",), None),
        (("tcp/localhost:7447",), (), None),
        (("tcp/[::1]:7447",), (), None),
        (("tcp/10.0.0.1:7447",), (), "tcp/10.0.0.1:7447"),
        ((), ("tcp/0.0.0.0:7447",), "tcp/0.0.0.0:7447"),
        (("tcp/127.0.0.1:1",), ("tcp/robot-3.lab:7447",), "tcp/robot-3.lab:7447"),
    ],
)
def test_a_plain_session_open_to_a_network_is_warned_about(
    connect: tuple[str, ...], listen: tuple[str, ...], warned: str | None
) -> None:
    from fleet.net.session import insecure_warning

    got = insecure_warning(ZenohOptions(connect=connect, listen=listen, mode="client"))
    if warned is None:
        assert got is None
    else:
        assert got is not None and warned in got and "--secure" in got
