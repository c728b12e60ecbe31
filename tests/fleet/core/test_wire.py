"""The wire format: every message round-trips exactly; anything malformed is a WireError."""

from __future__ import annotations

import contextlib
import math

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.core.errors import BadInputError, WireError
from fleet.core.wire import (
    WIRE_VERSION,
    Cmd,
    Done,
    End,
    Keys,
    Pose,
    Position,
    State,
    Stats,
    check_run_id,
    decode,
    encode,
)

finite = st.floats(allow_nan=False, allow_infinity=False)
ids = st.integers(min_value=0, max_value=65535)
steps = st.integers(min_value=0, max_value=2**40)


@settings(max_examples=200, deadline=None)
@given(steps, finite, finite, finite, finite, st.lists(ids, max_size=8))
def test_pose_round_trips_bit_for_bit(
    k: int, t: float, x: float, y: float, th: float, sent: list[int]
) -> None:
    msg = Pose(k, t, x, y, th, tuple(sent))
    out = decode(encode(msg))
    assert out == msg
    assert isinstance(out, Pose)
    # the same float bits, not just equal values (-0.0 stays -0.0)
    assert math.copysign(1.0, out.x) == math.copysign(1.0, x)


@settings(max_examples=200, deadline=None)
@given(steps, ids, finite, finite, finite, finite, st.integers(0, 63), st.lists(ids, max_size=8))
def test_cmd_round_trips(
    k: int, i: int, u: float, w: float, v: float, phi: float, status: int, heard: list[int]
) -> None:
    msg = Cmd(k, i, u, w, v, phi, status, tuple(heard))
    assert decode(encode(msg)) == msg


@settings(max_examples=100, deadline=None)
@given(
    st.integers(1, 6).flatmap(
        lambda n: st.tuples(
            steps,
            finite,
            st.lists(finite, min_size=n, max_size=n),
            st.lists(finite, min_size=n, max_size=n),
            st.lists(st.lists(ids, max_size=4), min_size=n, max_size=n),
        )
    )
)
def test_state_round_trips(
    args: tuple[int, float, list[float], list[float], list[list[int]]],
) -> None:
    k, t, xs, ys, heard = args
    n = len(xs)
    msg = State(
        k,
        t,
        tuple(xs),
        tuple(ys),
        tuple(ys),
        tuple(xs),
        tuple(ys),
        tuple(xs),
        tuple(ys),
        tuple(range(n)),
        tuple(tuple(h) for h in heard),
        (0,),
        (),
        1.5,
        3,
    )
    assert decode(encode(msg)) == msg


def test_small_messages_round_trip() -> None:
    for msg in (
        Position(3, 0.03, 2, -1.5, 4.25),
        End(10, "all_reached"),
        Done(10, "horizon", 2, 1, 3.5),
        Stats(4, 100, {1: 100, 2: 99}, 0),
    ):
        assert decode(encode(msg)) == msg


@pytest.mark.parametrize(
    "payload",
    [
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "pose",
                "k": 0,
                "t": 0.0,
                "x": float("inf"),
                "y": 0.0,
                "th": 0.0,
                "n": [],
            }
        ),
        msgpack.packb(
            {"v": WIRE_VERSION, "ty": "pos", "k": 0, "t": 0.0, "id": 1, "x": float("nan"), "y": 0.0}
        ),
        b"",
        b"\xc1",  # never used in msgpack
        b"garbage that is not msgpack \xff\xfe",
        msgpack.packb([1, 2, 3]),
        msgpack.packb("pose"),
        msgpack.packb({"ty": "pose"}),  # no version
        msgpack.packb({"v": WIRE_VERSION + 1, "ty": "pose", "k": 0}),
        msgpack.packb({"v": WIRE_VERSION, "ty": "teleport"}),
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "pose",
                "k": "0",
                "t": 0.0,
                "x": 0.0,
                "y": 0.0,
                "th": 0.0,
                "n": [],
            }
        ),
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "pose",
                "k": 0,
                "t": 0.0,
                "x": "0",
                "y": 0.0,
                "th": 0.0,
                "n": [],
            }
        ),
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "pose",
                "k": 0,
                "t": 0.0,
                "x": 0.0,
                "y": 0.0,
                "th": 0.0,
                "n": ["a"],
            }
        ),
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "cmd",
                "k": 0,
                "id": 1,
                "u": float("nan"),
                "w": 0.0,
                "V": 0.0,
                "phi": 0.0,
                "st": 0,
                "h": [],
            }
        ),
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "cmd",
                "k": 0,
                "id": True,
                "u": 0.0,
                "w": 0.0,
                "V": 0.0,
                "phi": 0.0,
                "st": 0,
                "h": [],
            }
        ),
        msgpack.packb(
            {
                "v": WIRE_VERSION,
                "ty": "state",
                "k": 0,
                "t": 0.0,
                "x": [0.0, 1.0],
                "y": [0.0],
                "th": [0.0, 0.0],
                "u": [0.0, 0.0],
                "w": [0.0, 0.0],
                "V": [0.0, 0.0],
                "phi": [0.0, 0.0],
                "st": [0, 0],
                "h": [[], []],
                "stop": [],
                "dead": [],
                "rtf": 1.0,
                "late": 0,
            }
        ),
        msgpack.packb(
            {"v": WIRE_VERSION, "ty": "stats", "id": 1, "steps": 3, "recv": {"1": 3}, "bad": 0}
        ),
    ],
)
def test_malformed_messages_raise_wire_error(payload: bytes) -> None:
    with pytest.raises(WireError):
        decode(payload)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise_anything_but_wire_error(data: bytes) -> None:
    with contextlib.suppress(WireError):
        decode(data)


def test_keys_live_under_the_run_namespace() -> None:
    k = Keys("paper-1")
    for key in (
        k.pose(1),
        k.heard_from(2, 1),
        k.cmd(3),
        k.stats(4),
        k.state,
        k.done,
        k.alive_agent(1),
        k.alive_world,
        k.alive_supervisor,
    ):
        assert key.startswith("fleet/paper-1/")
    assert k.heard_from(4, 2) == "fleet/paper-1/agent/4/from/2"
    assert k.parse_alive(k.alive_agent(7)) == ("agent", 7)
    assert k.parse_alive(k.alive_world) == ("world", None)
    assert k.parse_alive("fleet/other/alive/world") is None
    assert k.parse_alive("fleet/paper-1/alive/agent/x") is None


@pytest.mark.parametrize("bad", ["", "a/b", "a*", "x" * 65, "run id", "$"])
def test_run_ids_that_would_break_key_expressions_are_refused(bad: str) -> None:
    with pytest.raises(BadInputError, match="--run-id"):
        check_run_id(bad)
    assert check_run_id("paper-01_x") == "paper-01_x"
