"""msgspec against pydantic's TypeAdapter, for the hot wire messages, from one declaration.

    python -m bench.codec_speed

The pydantic side is derived from the msgspec declarations in ``fleet/core/wire.py`` (a
dataclass per struct, made from ``msgspec.structs.fields``), so both validate the same fields;
pydantic decodes ``msgpack.unpackb`` output, as it has no msgpack reader of its own. Prints
microseconds per decode (validate included) and per encode, and the ratio, for an observation
with 3 and 49 neighbours, a command, and a 50-agent state.
"""

from __future__ import annotations

import dataclasses
import timeit
from typing import Any

import msgpack
import msgspec
from pydantic import TypeAdapter

from bench.common import machine
from fleet.core.control import Command
from fleet.core.wire import Cmd, Nbr, Obs, State, encode

_made: dict[type, type] = {}


def as_dataclass(kind: type) -> type:
    """A dataclass with the struct's fields and types (nested structs converted too)."""
    if kind in _made:
        return _made[kind]
    fields = [(f.name, Any if f.name == "ty" else f.type) for f in msgspec.structs.fields(kind)]
    dc = dataclasses.make_dataclass(kind.__name__ + "DC", fields)
    _made[kind] = dc
    return dc


def messages() -> dict[str, msgspec.Struct]:
    c = Command(0.5, 0.1, 0.3, 1.0, 0)
    return {
        "obs, 3 neighbours": Obs(
            k=10, t=0.1, x=1.0, y=2.0, theta=0.3, nbrs=[Nbr(j, 1.0, 2.0, 0.0) for j in range(3)]
        ),
        "obs, 49 neighbours": Obs(
            k=10, t=0.1, x=1.0, y=2.0, theta=0.3, nbrs=[Nbr(j, 1.0, 2.0, 0.0) for j in range(49)]
        ),
        "cmd": Cmd(k=10, id=3, cmd=c, heard=[1, 2, 4]),
        "state, 50 agents": State(
            k=10,
            t=0.1,
            x=[1.0] * 50,
            y=[2.0] * 50,
            theta=[0.3] * 50,
            cmd=[c] * 50,
            heard=[list(range(49))] * 50,
            links=[True] * 2450,
            rtf=1.0,
            late=0,
        ),
    }


def per_call_us(fn: Any, n: int) -> float:
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def main() -> None:
    print(machine("msgspec", "pydantic"))
    print(
        f"{'message':<20} {'msgspec dec':>12} {'pydantic dec':>13} {'ratio':>6}   "
        f"{'msgspec enc':>12} {'pydantic enc':>13} {'ratio':>6}"
    )
    for name, msg in messages().items():
        row(name, msg)


def row(name: str, msg: msgspec.Struct) -> None:
    kind = type(msg)
    data = encode(msg)
    dec = msgspec.msgpack.Decoder(kind)
    ta = TypeAdapter(as_dataclass(kind))
    obj = ta.validate_python(msgpack.unpackb(data))
    n = 2000 if "50" in name or "49" in name else 20000
    m_dec = per_call_us(lambda: dec.decode(data), n)
    p_dec = per_call_us(lambda: ta.validate_python(msgpack.unpackb(data)), n)
    m_enc = per_call_us(lambda: encode(msg), n)
    p_enc = per_call_us(lambda: msgpack.packb(ta.dump_python(obj)), n)
    print(
        f"{name:<20} {m_dec:>10.2f}us {p_dec:>11.2f}us {p_dec / m_dec:>5.1f}x   "
        f"{m_enc:>10.2f}us {p_enc:>11.2f}us {p_enc / m_enc:>5.1f}x"
    )


if __name__ == "__main__":
    main()
