"""Protobuf bytes for the Foxglove channels, built cheaply: a message encoded once by
``foxglove-sdk`` with *sentinel* doubles in the places that change (a robot's x, its heading,
its colour), and each later message that template with the new doubles written over the
sentinels (:class:`Template`); plus the few wire-format pieces the scene needs around them
(varints, length-delimited fields, timestamps, packed points).

Every double in a template is written out, zero or not (an encoder would leave a 0.0 out): the
same message to a decoder, and every template keeps its length, so a scene is a join of byte
strings, not thousands of message objects (``bench/sim_speed.py`` times both).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
_EIGHT = np.arange(8, dtype=np.int64)
_POINT = struct.Struct("<BdBd")  # Point3: 0x09 x, 0x11 y (z = 0 left out)
_DOUBLE = struct.Struct("<d")


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


#: the varints below 2^14, looked up
_SMALL = [_varint(n) for n in range(1 << 14)]


def varint(n: int) -> bytes:
    """An unsigned varint."""
    return _SMALL[n] if n < 16384 else _varint(n)


def field(number: int, payload: bytes) -> bytes:
    """A length-delimited field (a message, a string, a packed array)."""
    n = len(payload)
    return _SMALL[number << 3 | 2] + (_SMALL[n] if n < 16384 else _varint(n)) + payload


def entity_head(n: int) -> bytes:
    """The head of field 2 (a SceneUpdate's entity) of ``n`` bytes."""
    return b"\x12" + (_SMALL[n] if n < 16384 else _varint(n))


def timestamp(number: int, sec: int, nsec: int) -> bytes:
    """A ``google.protobuf.Timestamp`` field (seconds 1, nanos 2; zeros left out)."""
    body = b""
    if sec:
        body += b"\x08" + varint(sec)
    if nsec:
        body += b"\x10" + varint(nsec)
    return field(number, body)


def points(xs: Sequence[float], ys: Sequence[float]) -> bytes:
    """The ``points`` (field 5) of a LinePrimitive: a Point3 (x, y, z = 0) each."""
    pack = _POINT.pack
    return b"".join(b"\x2a\x12" + pack(0x09, x, 0x11, y) for x, y in zip(xs, ys, strict=True))


def indices(idx: Sequence[int]) -> bytes:
    """The ``indices`` (field 8) of a LinePrimitive: packed fixed32."""
    return field(8, np.asarray(idx, dtype="<u4").tobytes()) if len(idx) else b""


def sentinel(slot: int, item: int) -> float:
    """A double no message holds by chance: the mark of slot ``slot`` of item ``item``."""
    return float(f"1.{item:07d}{slot:03d}7e-281")


class Template:
    """Message bytes with doubles to be written over: ``slots[s]`` of item ``i`` at byte
    offsets ``offsets[s][i]`` (each the same count of places per item)."""

    def __init__(self, encoded: bytes, slots: int, items: int) -> None:
        self.bytes = bytearray(encoded)
        self._buf = np.frombuffer(self.bytes, dtype=np.uint8)
        self.offsets: list[npt.NDArray[np.int64]] = []
        # one pass over the bytes, not one search a mark: a mark's high byte (its last, little
        # endian) is one of few, so only the places where such a byte ends 8 are looked up
        marks = {
            struct.pack("<d", sentinel(s, i)): (s, i) for s in range(slots) for i in range(items)
        }
        found: list[list[list[int]]] = [[[] for _ in range(items)] for _ in range(slots)]
        high = np.array(sorted({m[7] for m in marks}), dtype=np.uint8)
        ends: list[int] = (
            np.flatnonzero(np.isin(self._buf[7:], high)).tolist() if len(encoded) >= 8 else []
        )
        for at in ends:
            hit = marks.get(encoded[at : at + 8])
            if hit is not None:
                found[hit[0]][hit[1]].append(at)
        for s in range(slots):
            per = found[s]
            for i in range(items):
                if not per[i]:
                    raise ValueError(f"slot {s} of item {i}: no sentinel in the template")
            width = len(per[0]) if per else 0
            if any(len(p) != width for p in per):
                raise ValueError(f"slot {s}: items hold it in different numbers of places")
            self.offsets.append(np.array(per, dtype=np.int64).reshape(items, width))
        self._lists = [off.tolist() for off in self.offsets]

    def put(self, slot: int, values: Sequence[float]) -> None:
        """:meth:`fill` in plain Python: quicker for a few items."""
        buf = self.bytes
        pack = _DOUBLE.pack_into
        for places, v in zip(self._lists[slot], values, strict=True):
            for off in places:
                pack(buf, off, v)

    def fill(self, slot: int, values: F64) -> None:
        """Write ``values[i]`` (one per item) at every place of ``slot`` of item i."""
        off = self.offsets[slot]
        if off.size == 0:
            return
        data = np.ascontiguousarray(values, dtype="<f8").view(np.uint8).reshape(-1, 1, 8)
        where = off[:, :, None] + _EIGHT
        self._buf[where] = np.broadcast_to(data, where.shape)
