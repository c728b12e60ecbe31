"""The wire format: every message round-trips exactly; anything malformed is a WireError.

The messages are msgspec Structs declared once in :mod:`fleet.core.wire`; these tests derive
what they check (fields, finite-float fields, required fields) from those declarations with
:mod:`msgspec.inspect` and :func:`msgspec.structs.fields`, so a field added there is covered
here without editing this file.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
from collections.abc import Iterator
from typing import Any

import msgpack
import msgspec
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from schemahelp import refs, resolve

from fleet.core.config import Scenario
from fleet.core.control import Command
from fleet.core.errors import BadInputError, WireError
from fleet.core.wire import (
    WIRE_VERSION,
    Ack,
    Cmd,
    Codec,
    Config,
    Done,
    End,
    Event,
    Exited,
    FaultAck,
    FaultReq,
    Finished,
    Frame,
    Hearing,
    Keys,
    Layout,
    LinkCount,
    Nbr,
    Obs,
    Pose,
    Progress,
    State,
    Stats,
    Step,
    Summary,
    WireMessage,
    check_run_id,
    decode,
    encode,
    json_schema,
)

BIG = sys.float_info.max
TINY = 5e-324  # the smallest subnormal
U64 = 2**64 - 1
BAD_FLOATS = [math.nan, math.inf, -math.inf]
WIRE_TYPES: tuple[type[msgspec.Struct], ...] = (
    Obs,
    End,
    Cmd,
    State,
    Done,
    Stats,
    Ack,
    Progress,
    Event,
    Finished,
    FaultReq,
    FaultAck,
    Exited,
    Pose,
)
SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=200)


def _packb(obj: Any) -> bytes:
    return bytes(msgpack.packb(obj, use_bin_type=True))


def _map(msg: msgspec.Struct) -> dict[str, Any]:
    """A message as the plain msgpack map that goes on the wire."""
    out: dict[str, Any] = msgpack.unpackb(encode(msg), raw=False, strict_map_key=False)
    return out


def _has_nan(obj: Any) -> bool:
    if isinstance(obj, float):
        return math.isnan(obj)
    if isinstance(obj, dict):
        return any(_has_nan(v) for v in obj.values())
    if isinstance(obj, list | tuple):
        return any(_has_nan(v) for v in obj)
    return False


def _same_bits(a: msgspec.Struct, b: msgspec.Struct) -> None:
    """Equal as values, of the same type, and the same bytes (so -0.0 stays -0.0 and NaN
    stays NaN, which ``==`` cannot tell)."""
    assert type(a) is type(b)
    assert encode(a) == encode(b)


# ---- samples of every message, with edge values ---------------------------------------------


def _state(**over: Any) -> State:
    base: dict[str, Any] = {
        "k": 7,
        "t": 0.07,
        "x": [0.0, -0.0],
        "y": [1.5, -2.25],
        "theta": [math.pi, -math.pi],
        "cmd": [Command(0.1, -0.2, 0.3, -0.4, 0), Command(0.0, 0.0, 0.0, 0.0, 3)],
        "heard": [[], [1]],
        "links": [True],
        "stopped": [],
        "dead": [],
        "rtf": None,
        "late": None,
    }
    base.update(over)
    return State(**base)


SAMPLES: list[msgspec.Struct] = [
    Obs(k=0, t=0.0, x=0.0, y=-0.0, theta=0.0, nbrs=[]),
    Obs(k=7, t=0.07, x=0.0, y=0.0, theta=0.0, nbrs=[], rejoined=True),
    Obs(
        k=U64,
        t=BIG,
        x=BIG,
        y=-BIG,
        theta=TINY,
        nbrs=[Nbr(0, -TINY, BIG, 0.0), Nbr(U64, 1.0, -1.0, BIG), Nbr(3, -0.0, 0.0, -0.0)],
    ),
    End(k=-1, reason=""),
    End(k=U64, reason="all_reached ✓ ünïcode"),
    Cmd(k=0, id=0, cmd=Command(0.0, -0.0, TINY, -BIG, 0), heard=[1], age_steps=[0]),
    Cmd(k=0, id=0, cmd=Command(0.0, -0.0, TINY, -BIG, 0), heard=[]),
    Cmd(
        k=U64,
        id=U64,
        cmd=Command(BIG, -TINY, 1e-300, 1e300, -(2**63)),
        heard=[0, 1, U64],
        age_steps=[0, U64, 7],
    ),
    _state(),
    _state(k=0, t=0.0, x=[], y=[], theta=[], cmd=[], heard=[], links=[]),
    _state(
        k=U64,
        t=BIG,
        x=[math.nan, math.inf],
        y=[-math.inf, TINY],  # Frame arrays are plain floats: the world records what it has
        cmd=[Command(math.nan, math.inf, -math.inf, -0.0, 1), Command(TINY, BIG, -BIG, 0.0, 0)],
        stopped=[1, 2],
        away=[1],
        dead=[2],
        lost=[(2, "did not come back ✓"), (U64, "")],
        rtf=0.0,
        late=0,
        links=[False, True, False],
    ),
    Done(k=-1, reason="interrupted", malformed=0, late=0, wall_s=0.0),
    Done(
        k=U64,
        reason="horizon",
        malformed=U64,
        late=U64,
        wall_s=BIG,
        links=[LinkCount(0, 0, 0, 0), LinkCount(U64, 1, 2, 3)],
    ),
    FaultReq(k=0, fault=0, action="kill", agent=3),
    FaultReq(k=U64, fault=U64, action="cont", agent=U64),
    FaultAck(fault=0, action="stop", ok=True),
    FaultAck(fault=U64, action="kill", ok=False, detail="agent 3 is not running ✓"),
    Stats(id=0, steps=0, received={}, malformed=0),
    Stats(id=4, steps=U64, received={1: U64, 2: 0, -1: 3}, malformed=U64),
    Ack(k=-1),
    Ack(k=U64),
    Ack(k=9, missing=[(0, 0), (3, U64)]),
    Exited(agent=0, code=-9),
    Exited(agent=U64, code=2**63 - 1),
    Pose(id=4, stamp=1.7e9, x=-2.0, y=-4.0, theta=math.pi),
    Pose(id=U64, stamp=-0.0, x=0.0, y=0.0, theta=0.0),
    Progress(k=0, steps=0, t=0.0, rtf=0.0, events={}),
    Progress(k=100, steps=1619, t=-0.0, rtf=math.inf, events={"goal_reached": 4, "": 0}),
    Event(step=0, t=0.0, kind="goal_reached", agents=[]),
    Event(step=5, t=0.05, kind="violation", agents=[1, 2], detail="d", value=-0.0, obstacle=0),
    Event(step=5, t=0.05, kind="x", agents=[3], value=math.nan),
    Event(
        step=7,
        t=0.07,
        kind="violation",
        agents=[1, 2],
        data="stale",
        hearing=[Hearing(1, 2, True, True, True, 0.25), Hearing(2, 1, False, True, False, None)],
    ),
    Event(step=8, t=0.08, kind="link_drop", agents=[1, 2], cause="loss"),
    Event(step=9, t=0.09, kind="steps_missed", agents=[], detail="steps 3 to 8", value=6.0),
    Finished(path="", steps=0, last_k=-1, world_k=None, reason=""),
    Finished(path="/tmp/ü.mcap", steps=U64, last_k=U64, world_k=-1, reason="incomplete"),
]


def _ids(msgs: list[msgspec.Struct]) -> list[str]:
    return [f"{type(m).__name__}-{n}" for n, m in enumerate(msgs)]


def test_the_samples_cover_every_wire_message_type() -> None:
    # the union the codec decodes is the list this module tests
    assert set(WireMessage.__args__) == set(WIRE_TYPES)
    assert {type(m) for m in SAMPLES} == set(WIRE_TYPES)


@pytest.mark.parametrize("msg", SAMPLES, ids=_ids(SAMPLES))
def test_every_message_round_trips_bit_for_bit(msg: msgspec.Struct) -> None:
    out = decode(encode(msg))
    _same_bits(out, msg)
    if not _has_nan(msgspec.to_builtins(msg)):  # NaN != NaN: the bytes above say it all
        assert out == msg
    # and through the receiver's own codec, which takes only its type
    _same_bits(Codec(type(msg)).decode(encode(msg)), msg)


@pytest.mark.parametrize("msg", SAMPLES, ids=_ids(SAMPLES))
def test_every_message_is_a_versioned_tagged_map(msg: msgspec.Struct) -> None:
    m = _map(msg)
    cfg = type(msg).__struct_config__
    assert m["ty"] == cfg.tag
    assert m["v"] == WIRE_VERSION
    assert set(m) == {"ty"} | {f.encode_name for f in msgspec.structs.fields(type(msg))}


def test_negative_zero_and_subnormals_keep_their_bits() -> None:
    out = decode(encode(Obs(k=1, t=-0.0, x=-0.0, y=TINY, theta=-TINY, nbrs=[])))
    assert isinstance(out, Obs)
    assert math.copysign(1.0, out.x) == -1.0
    assert math.copysign(1.0, out.t) == -1.0  # -0.0 >= 0: a valid time
    assert out.y == TINY and out.theta == -TINY


def test_messages_are_keyword_only() -> None:
    kinds: list[Any] = [Obs, Cmd]  # Any: calling them wrongly on purpose
    with pytest.raises(TypeError):
        kinds[0](1, 0.0, 0.0, 0.0, 0.0, [])
    with pytest.raises(TypeError):
        kinds[1](1, 2, Command(0.0, 0.0, 0.0, 0.0, 0), [])


def test_a_message_of_another_version_cannot_even_be_built() -> None:
    with pytest.raises(ValueError, match="wire version"):
        Ack(k=1, v=WIRE_VERSION + 1)


def test_record_messages_round_trip() -> None:
    st_ = Step.of(
        _state(),
        min_c_agents=[0.5, -0.0],
        min_c_obstacles=[math.inf, 1.0],
        c_region=[1.0, 2.0],
        near=[(0, 1, 0.5)],
        near_obstacles=[(1, 0, -0.25)],
    )
    _same_bits(Codec(Step).decode(encode(st_)), st_)
    lay = Layout(ids=[1, 2], obstacles=1)
    cfg = Config(version=2, mode="up", scenario={"a": [1, 2.5, "x"]}, layout=lay, toml="# t")
    assert Codec(Config).decode(encode(cfg)) == cfg
    assert msgspec.json.decode(msgspec.json.encode(cfg), type=Config) == cfg
    summ = Summary(steps=3, reason="horizon", malformed={"world": 1}, world_k=2)
    assert msgspec.json.decode(msgspec.json.encode(summ), type=Summary) == summ


def test_step_of_a_state_keeps_every_frame_field() -> None:
    s = _state(stopped=[2], rtf=1.5, late=4)
    step = Step.of(
        s,
        min_c_agents=[1.0, 1.0],
        min_c_obstacles=[math.inf, math.inf],
        c_region=[2.0, 3.0],
        near=[],
        near_obstacles=[],
    )
    for f in msgspec.structs.fields(Frame):
        assert getattr(step, f.name) == getattr(s, f.name), f.name


# ---- a round-trip property ------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False)
anyfloat = st.floats()
nonneg_float = st.floats(min_value=0.0, allow_infinity=False)
u64 = st.integers(min_value=0, max_value=U64)
i64 = st.integers(min_value=-(2**63), max_value=2**63 - 1)
commands = st.builds(Command, finite, finite, finite, finite, i64)
nbrs = st.builds(Nbr, u64, finite, finite, nonneg_float)
obs = st.builds(
    Obs, k=u64, t=nonneg_float, x=finite, y=finite, theta=finite, nbrs=st.lists(nbrs, max_size=6)
)
cmds = st.builds(Cmd, k=u64, id=u64, cmd=commands, heard=st.lists(u64, max_size=6))


@st.composite
def states(draw: st.DrawFn) -> State:
    n = draw(st.integers(0, 5))

    def floats() -> list[float]:
        return draw(st.lists(anyfloat, min_size=n, max_size=n))

    return State(
        k=draw(u64),
        t=draw(nonneg_float),
        x=floats(),
        y=floats(),
        theta=floats(),
        cmd=draw(st.lists(commands, min_size=n, max_size=n)),
        heard=draw(st.lists(st.lists(u64, max_size=4), min_size=n, max_size=n)),
        links=draw(st.lists(st.booleans(), max_size=12)),
        stopped=draw(st.lists(u64, max_size=4)),
        dead=draw(st.lists(u64, max_size=4)),
        rtf=draw(st.none() | anyfloat),
        late=draw(st.none() | st.integers(-(2**63), U64)),
    )


@SETTINGS
@given(st.one_of(obs, cmds, states()))
def test_round_trip_property(msg: msgspec.Struct) -> None:
    _same_bits(decode(encode(msg)), msg)


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes_raise_nothing_but_wire_error(data: bytes) -> None:
    with contextlib.suppress(WireError):
        assert isinstance(decode(data), WIRE_TYPES)


@SETTINGS
@given(st.one_of(obs, cmds, states()), st.data())
def test_any_truncation_of_a_message_is_a_wire_error(
    msg: msgspec.Struct, data: st.DataObject
) -> None:
    raw = encode(msg)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(WireError):
        decode(raw[:cut])


# ---- malformed input ------------------------------------------------------------------------

OBS = Obs(k=3, t=0.03, x=1.0, y=2.0, theta=0.5, nbrs=[Nbr(1, 0.5, -0.5, 0.0)])
CMD = Cmd(k=3, id=2, cmd=Command(0.1, 0.2, 0.3, 0.4, 0), heard=[1], age_steps=[0])


def _edit(msg: msgspec.Struct, **changes: Any) -> bytes:
    """``msg``'s map with some entries replaced; the value ``...`` removes the entry."""
    m = _map(msg)
    for key, value in changes.items():
        if value is ...:
            m.pop(key, None)
        else:
            m[key] = value
    return _packb(m)


GARBAGE: dict[str, bytes] = {
    "empty": b"",
    "never-used byte": b"\xc1",
    "text": b"garbage that is not msgpack \xff\xfe",
    "every byte": bytes(range(256)),
    "array cut short": b"\x92\x01",
    "map claiming 4G entries": b"\xdf\xff\xff\xff\xff",
    "a valid message then junk": encode(OBS) + b"\x00",
    "array": _packb([1, 2, 3]),
    "string": _packb("obs"),
    "int": _packb(3),
    "nil": _packb(None),
    "binary": _packb(b"obs"),
    "empty map": _packb({}),
    "no ty": _edit(OBS, ty=...),
    "unknown ty": _edit(OBS, ty="teleport"),
    "ty of another case": _edit(OBS, ty="Obs"),
    "ty not a string": _edit(OBS, ty=1),
    "v = 0": _edit(OBS, v=0),
    "v = 1": _edit(OBS, v=1),
    "v = next": _edit(OBS, v=WIRE_VERSION + 1),
    "v a string": _edit(OBS, v=str(WIRE_VERSION)),
    "v a float": _edit(OBS, v=float(WIRE_VERSION)),
    "v a bool": _edit(OBS, v=True),
    "v nil": _edit(OBS, v=None),
    "End of another version": _edit(End(k=3, reason="all_reached"), v=WIRE_VERSION + 1),
    "Cmd of another version": _edit(CMD, v=WIRE_VERSION - 1),
    "k a string": _edit(OBS, k="3"),
    "k a float": _edit(OBS, k=3.0),
    "k a bool": _edit(OBS, k=True),
    "k negative": _edit(OBS, k=-1),
    "Cmd k negative": _edit(CMD, k=-3),
    "State k negative": _edit(_state(), k=-1),
    "id a bool": _edit(CMD, id=True),
    "id negative": _edit(CMD, id=-2),
    "x a string": _edit(OBS, x="1.0"),
    "x nil": _edit(OBS, x=None),
    "t negative": _edit(OBS, t=-0.01),
    "nbrs a string": _edit(OBS, nbrs="all"),
    "nbr of 3": _edit(OBS, nbrs=[[1, 0.5, -0.5]]),
    "nbr of 5": _edit(OBS, nbrs=[[1, 0.5, -0.5, 0.0, 0.0]]),
    "nbr id a bool": _edit(OBS, nbrs=[[True, 0.5, -0.5, 0.0]]),
    "nbr id a float": _edit(OBS, nbrs=[[1.0, 0.5, -0.5, 0.0]]),
    "nbr a map": _edit(OBS, nbrs=[{"id": 1, "x": 0.5, "y": -0.5, "age": 0.0}]),
    "nbr age negative": _edit(OBS, nbrs=[[1, 0.5, -0.5, -1.0]]),
    "cmd of 4": _edit(CMD, cmd=[0.1, 0.2, 0.3, 0.4]),
    "cmd of 6": _edit(CMD, cmd=[0.1, 0.2, 0.3, 0.4, 0, 0]),
    "cmd empty": _edit(CMD, cmd=[]),
    "cmd a map": _edit(CMD, cmd={"u": 0.1, "omega": 0.2, "V": 0.3, "phi": 0.4, "status": 0}),
    "cmd flat (old wire)": _edit(CMD, cmd=..., u=0.1, w=0.2, V=0.3, phi=0.4, st=0),
    "status a float": _edit(CMD, cmd=[0.1, 0.2, 0.3, 0.4, 0.5]),
    "status a bool": _edit(CMD, cmd=[0.1, 0.2, 0.3, 0.4, False]),
    "u a string": _edit(CMD, cmd=["fast", 0.2, 0.3, 0.4, 0]),
    "heard a string": _edit(CMD, heard="all"),
    "heard of floats": _edit(CMD, heard=[1.5]),
    "State links of ints": _edit(_state(), links=[1]),
    "State cmd of 4": _edit(_state(), cmd=[[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]),
    "State rtf a string": _edit(_state(), rtf="fast"),
    "Stats keys of strings": _edit(
        Stats(id=1, steps=1, received={1: 1}, malformed=0), received={"1": 1}
    ),
    "Done wall_s infinite": _edit(
        Done(k=1, reason="r", malformed=0, late=0, wall_s=1.0), wall_s=math.inf
    ),
    "Done late a bool": _edit(Done(k=1, reason="r", malformed=0, late=0, wall_s=1.0), late=True),
    "old Pose": _packb(
        {"v": WIRE_VERSION, "ty": "pose", "k": 0, "t": 0.0, "x": 0.0, "y": 0.0, "th": 0.0, "n": []}
    ),
    "old Position": _packb(
        {"v": WIRE_VERSION, "ty": "pos", "k": 0, "t": 0.0, "id": 1, "x": 0.0, "y": 0.0}
    ),
}


@pytest.mark.parametrize("payload", list(GARBAGE.values()), ids=list(GARBAGE))
def test_malformed_messages_raise_wire_error(payload: bytes) -> None:
    with pytest.raises(WireError):
        decode(payload)


def _sample_of(kind: type[msgspec.Struct]) -> msgspec.Struct:
    return next(m for m in SAMPLES if type(m) is kind)


def _required() -> Iterator[tuple[type[msgspec.Struct], str]]:
    for kind in WIRE_TYPES:
        for f in msgspec.structs.fields(kind):
            if f.required:
                yield kind, f.encode_name


@pytest.mark.parametrize(
    ("kind", "name"), list(_required()), ids=lambda x: getattr(x, "__name__", x)
)
def test_a_missing_field_is_a_wire_error(kind: type[msgspec.Struct], name: str) -> None:
    with pytest.raises(WireError, match=name):
        decode(_edit(_sample_of(kind), **{name: ...}))


Path = tuple[str | int, ...]


def _float_fields(t: msgspec.inspect.Type, path: Path = ()) -> Iterator[Path]:
    """Every path (map keys, array indexes) to a float in a message of type ``t``."""
    if isinstance(t, msgspec.inspect.FloatType):
        yield path
    elif isinstance(t, msgspec.inspect.StructType):
        for f in t.fields:
            yield from _float_fields(f.type, (*path, f.encode_name))
    elif isinstance(t, msgspec.inspect.NamedTupleType):
        for n, f in enumerate(t.fields):
            yield from _float_fields(f.type, (*path, n))
    elif isinstance(t, msgspec.inspect.ListType):
        yield from _float_fields(t.item_type, (*path, 0))


# every float an agent or the world receives must be finite, however the type enforces it
FINITE = [
    (kind, path) for kind in (Obs, Cmd) for path in _float_fields(msgspec.inspect.type_info(kind))
]


def test_the_finite_fields_are_found() -> None:
    found = {(k.__name__, p) for k, p in FINITE}
    # the walker is not vacuous: it finds the pose, the neighbours and the command, and only
    # floats
    assert {("Obs", ("t",)), ("Obs", ("x",)), ("Obs", ("theta",))} <= found
    assert {("Obs", ("nbrs", 0, 1)), ("Obs", ("nbrs", 0, 2)), ("Obs", ("nbrs", 0, 3))} <= found
    assert {("Cmd", ("cmd", n)) for n in range(4)} <= found
    assert ("Cmd", ("cmd", 4)) not in found  # status is an int


def _set(obj: Any, path: Path, value: Any) -> None:
    for step in path[:-1]:
        obj = obj[step]
    obj[path[-1]] = value


@pytest.mark.parametrize("bad", BAD_FLOATS, ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize(
    ("kind", "path"), FINITE, ids=[f"{k.__name__}.{'.'.join(map(str, p))}" for k, p in FINITE]
)
def test_non_finite_floats_are_refused_where_finite_is_required(
    kind: type[msgspec.Struct], path: Path, bad: float
) -> None:
    m = _map(OBS if kind is Obs else CMD)
    _set(m, path, bad)
    with pytest.raises(WireError):
        decode(_packb(m))
    # the same message with a finite value there decodes: only the bad float was the problem
    _set(m, path, 0.0)
    assert isinstance(decode(_packb(m)), kind)


def test_a_receiver_codec_refuses_every_other_message_type() -> None:
    agent: Codec[Obs | End] = Codec(Obs | End)
    assert agent.decode(encode(OBS)) == OBS
    assert isinstance(agent.decode(encode(End(k=1, reason="r"))), End)
    with pytest.raises(WireError, match="cmd"):
        agent.decode(encode(CMD))
    for msg in SAMPLES:
        if not isinstance(msg, Obs | End):
            with pytest.raises(WireError):
                agent.decode(encode(msg))
    world: Codec[Cmd] = Codec(Cmd)
    for msg in SAMPLES:
        if not isinstance(msg, Cmd):
            with pytest.raises(WireError):
                world.decode(encode(msg))


# ---- keys -----------------------------------------------------------------------------------


def _includes(outer: str, inner: str) -> bool:
    return bool(zenoh.KeyExpr(outer).includes(zenoh.KeyExpr(inner)))


def test_keys() -> None:
    k = Keys("paper-1")
    assert k.root == "fleet/paper-1"
    assert k.obs(2) == "fleet/paper-1/agent/2/obs"
    assert k.cmd(3) == "fleet/paper-1/agent/3/cmd"
    assert k.stats(4) == "fleet/paper-1/agent/4/stats"
    assert k.state == "fleet/paper-1/world/state"
    assert k.done == "fleet/paper-1/world/done"
    assert k.ack == "fleet/paper-1/supervisor/ack"
    assert k.progress == "fleet/paper-1/supervisor/progress"
    assert k.event == "fleet/paper-1/supervisor/event"
    assert k.finished == "fleet/paper-1/supervisor/finished"
    assert k.alive_agent(7) == "fleet/paper-1/alive/agent/7"
    assert k.alive_world == "fleet/paper-1/alive/world"
    assert k.alive_supervisor == "fleet/paper-1/alive/supervisor"
    # an agent's whole data plane is under agent/<i>/: one prefix for access control
    for i in (0, 1, 12):
        for key in (k.obs(i), k.cmd(i), k.stats(i)):
            assert key.startswith(f"fleet/paper-1/agent/{i}/")
    data = [k.obs(1), k.cmd(1), k.stats(1), k.state, k.done, k.ack, k.progress, k.event]
    for key in [*data, k.finished, k.alive_world, k.alive_agent(1), k.alive_supervisor]:
        zenoh.KeyExpr(key)  # a valid key expression
        assert _includes(k.all, key)
        assert not _includes(Keys("paper-2").all, key)
    assert _includes(k.cmd_all, k.cmd(1)) and _includes(k.cmd_all, k.cmd(40))
    assert not any(_includes(k.cmd_all, x) for x in (k.obs(1), k.stats(1), k.state))
    sup = [k.ack, k.progress, k.event, k.finished]
    assert all(_includes(k.supervisor_all, x) for x in sup)
    assert not any(_includes(k.supervisor_all, x) for x in (k.state, k.done, k.cmd(1)))
    alive = (k.alive_agent(3), k.alive_world, k.alive_supervisor)
    assert all(_includes(k.alive_all, x) for x in alive)
    assert not any(_includes(k.alive_all, x) for x in data)


def test_parse_alive() -> None:
    k = Keys("paper-1")
    assert k.parse_alive(k.alive_agent(7)) == ("agent", 7)
    assert k.parse_alive(k.alive_agent(0)) == ("agent", 0)
    assert k.parse_alive(k.alive_world) == ("world", None)
    assert k.parse_alive(k.alive_supervisor) == ("supervisor", None)
    for key in (
        "fleet/other/alive/world",  # another run
        Keys("paper-10").alive_world,  # a run whose id only starts the same
        "fleet/paper-1/alive/agent/x",
        "fleet/paper-1/alive/agent/",
        "fleet/paper-1/alive/agent/1/extra",
        "fleet/paper-1/alive/worldx",
        "fleet/paper-1/alive/launcher",
        "fleet/paper-1/alive",
        k.state,
        "",
    ):
        assert k.parse_alive(key) is None, key


@pytest.mark.parametrize(
    "bad", ["", "a/b", "a*", "**", "x" * 65, "run id", "$", "a?b", "a#b", "ü", "a\n", "../x"]
)
def test_run_ids_that_would_break_key_expressions_are_refused(bad: str) -> None:
    with pytest.raises(BadInputError, match="--run-id"):
        check_run_id(bad)


@pytest.mark.parametrize("good", ["x", "paper-01_x", "x" * 64, "A-Z_0-9", "-", "_"])
def test_run_ids_that_make_keys_are_kept(good: str) -> None:
    assert check_run_id(good) == good
    zenoh.KeyExpr(Keys(good).obs(1))


# ---- JSON schemas for the record --------------------------------------------------------------


def _inline(node: Any, doc: Any, depth: int = 0) -> Any:
    """``node`` with every ``$ref`` replaced by what it points to in ``doc``."""
    assert depth < 50, "a $ref cycle"
    if isinstance(node, dict):
        if "$ref" in node:
            return _inline(resolve(doc, node["$ref"]), doc, depth + 1)
        return {k: _inline(v, doc, depth) for k, v in node.items() if k != "$defs"}
    if isinstance(node, list):
        return [_inline(v, doc, depth) for v in node]
    return node


SCHEMA_TYPES = [Step, Config, Event, Summary]


@pytest.mark.parametrize("kind", SCHEMA_TYPES, ids=lambda k: k.__name__)
def test_schema_properties_are_the_struct_fields(kind: type[msgspec.Struct]) -> None:
    name = f"fleet.{kind.__name__}"
    doc = json.loads(json_schema(kind, name))
    assert doc["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert doc["title"] == name
    assert doc["type"] == "object"
    fields = msgspec.structs.fields(kind)
    tag = kind.__struct_config__.tag_field
    tagged = {tag} if tag else set()
    assert set(doc["properties"]) == {f.encode_name for f in fields} | tagged
    assert set(doc.get("required", [])) == {f.encode_name for f in fields if f.required} | tagged


@pytest.mark.parametrize("kind", SCHEMA_TYPES, ids=lambda k: k.__name__)
def test_every_schema_ref_resolves_in_its_document(kind: type[msgspec.Struct]) -> None:
    doc = json.loads(json_schema(kind, f"fleet.{kind.__name__}"))
    for ref in refs(doc):
        try:
            resolve(doc, ref)
        except (KeyError, IndexError, TypeError):
            pytest.fail(f"{kind.__name__}'s schema: {ref} points at nothing in the document")


def test_step_schema_types_its_commands() -> None:
    doc = json.loads(json_schema(Step, "fleet.Step"))
    cmd = _inline(doc["properties"]["cmd"], doc)
    assert cmd["type"] == "array"
    assert len(cmd["items"]["prefixItems"]) == len(Command._fields)


def test_config_schema_embeds_the_scenario_schema() -> None:
    doc = json.loads(json_schema(Config, "fleet.Config"))
    want = Scenario.model_json_schema(by_alias=True)
    got = doc["properties"]["scenario"]
    assert got["title"] == want["title"]
    assert got["properties"].keys() == want["properties"].keys()
    assert set(got["required"]) == set(want["required"])
    # the same schema once every reference is followed, wherever its definitions now live
    try:
        inlined = _inline(got, doc)
    except (KeyError, IndexError, TypeError) as err:
        pytest.fail(f"the embedded scenario schema has a dangling $ref: {err!r}")
    assert inlined == _inline(want, want)
