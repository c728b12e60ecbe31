"""The wire format: every message fleet puts on Zenoh, and every key expression.

This module alone encodes and decodes. Messages are msgpack maps carrying ``"v"`` (the wire
version), ``"ty"`` (the message type) and short field names; times are sim time in seconds,
``"k"`` is the step number. :func:`decode` validates types and raises
:class:`~fleet.core.errors.WireError` on anything malformed; receivers count and drop those.

Key expressions, all under ``fleet/<run-id>/``:

  agent/<i>/pose       world -> agent i    i's own pose (its onboard sensing), or the run's end
  agent/<i>/from/<j>   world -> agent i    j's position, sent only while the link i <- j is up
  agent/<i>/cmd        agent i -> world    (u, omega) for step k, with V, phi, status, heard
  agent/<i>/stats      agent i -> all      what agent i received, at its exit
  world/state          world -> supervisor ground truth of step k and the commands applied
  world/done           world -> all        the run is over, with the world's counters
  alive/world, alive/supervisor, alive/agent/<i>   liveliness tokens
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import msgpack

from fleet.core.errors import BadInputError, WireError

WIRE_VERSION = 1
RUN_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_run_id(run_id: str) -> str:
    if not RUN_ID_RE.match(run_id):
        raise BadInputError(
            f"--run-id: {run_id!r} must be 1-64 letters, digits, '_' or '-' (it becomes a key)"
        )
    return run_id


@dataclass(frozen=True)
class Keys:
    """Every key expression of one run."""

    run_id: str

    @property
    def root(self) -> str:
        return f"fleet/{self.run_id}"

    @property
    def all(self) -> str:
        return f"fleet/{self.run_id}/**"

    def pose(self, i: int) -> str:
        return f"fleet/{self.run_id}/agent/{i}/pose"

    def heard_from(self, i: int, j: int) -> str:
        return f"fleet/{self.run_id}/agent/{i}/from/{j}"

    def cmd(self, i: int) -> str:
        return f"fleet/{self.run_id}/agent/{i}/cmd"

    @property
    def cmd_all(self) -> str:
        return f"fleet/{self.run_id}/agent/*/cmd"

    def stats(self, i: int) -> str:
        return f"fleet/{self.run_id}/agent/{i}/stats"

    @property
    def state(self) -> str:
        return f"fleet/{self.run_id}/world/state"

    @property
    def done(self) -> str:
        return f"fleet/{self.run_id}/world/done"

    @property
    def alive_all(self) -> str:
        return f"fleet/{self.run_id}/alive/**"

    def alive_agent(self, i: int) -> str:
        return f"fleet/{self.run_id}/alive/agent/{i}"

    @property
    def alive_world(self) -> str:
        return f"fleet/{self.run_id}/alive/world"

    @property
    def alive_supervisor(self) -> str:
        return f"fleet/{self.run_id}/alive/supervisor"

    def parse_alive(self, key: str) -> tuple[str, int | None] | None:
        """``("agent", i)``, ``("world", None)`` or ``("supervisor", None)`` for a token key."""
        prefix = f"fleet/{self.run_id}/alive/"
        if not key.startswith(prefix):
            return None
        rest = key[len(prefix) :]
        if rest in ("world", "supervisor"):
            return rest, None
        if rest.startswith("agent/"):
            try:
                return "agent", int(rest[6:])
            except ValueError:
                return None
        return None


# ---- messages -------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Pose:
    """World -> agent i: its own pose at step k, and which neighbours' positions were sent."""

    k: int
    t: float
    x: float
    y: float
    theta: float
    sent: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class End:
    """World -> agent i on its pose key: the run is over."""

    k: int
    reason: str


@dataclass(frozen=True, slots=True)
class Position:
    """World -> agent i: agent j's position at step k (what the radio carries)."""

    k: int
    t: float
    id: int
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class Cmd:
    """Agent i -> world: the command for step k, with what the record needs."""

    k: int
    id: int
    u: float
    omega: float
    V: float
    phi: float
    status: int
    heard: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class State:
    """World -> supervisor: ground truth at step k and the commands applied from k on."""

    k: int
    t: float
    x: tuple[float, ...]
    y: tuple[float, ...]
    theta: tuple[float, ...]
    u: tuple[float, ...]
    omega: tuple[float, ...]
    V: tuple[float, ...]
    phi: tuple[float, ...]
    status: tuple[int, ...]
    heard: tuple[tuple[int, ...], ...]
    stopped: tuple[int, ...]  # agents stopped this step: command missing or stale
    dead: tuple[int, ...]  # agents whose process is gone
    rtf: float  # real-time factor so far (sim time / wall time)
    late: int  # late commands so far


@dataclass(frozen=True, slots=True)
class Done:
    """World -> all: the run is over after step k."""

    k: int
    reason: str
    malformed: int
    late: int
    wall_s: float


@dataclass(frozen=True, slots=True)
class Stats:
    """Agent i -> all, at exit: what it received."""

    id: int
    steps: int
    received: dict[int, int]  # neighbour id -> positions received
    malformed: int


Message = Pose | End | Position | Cmd | State | Done | Stats

# one packer per process, reused for speed; every encode() runs on a node's main thread
_packb = msgpack.Packer(use_bin_type=True, autoreset=True).pack


def encode(msg: Message) -> bytes:
    """One message as msgpack bytes."""
    if isinstance(msg, Pose):
        d: dict[str, Any] = {
            "ty": "pose",
            "k": msg.k,
            "t": msg.t,
            "x": msg.x,
            "y": msg.y,
            "th": msg.theta,
            "n": list(msg.sent),
        }
    elif isinstance(msg, Position):
        d = {"ty": "pos", "k": msg.k, "t": msg.t, "id": msg.id, "x": msg.x, "y": msg.y}
    elif isinstance(msg, Cmd):
        d = {
            "ty": "cmd",
            "k": msg.k,
            "id": msg.id,
            "u": msg.u,
            "w": msg.omega,
            "V": msg.V,
            "phi": msg.phi,
            "st": msg.status,
            "h": list(msg.heard),
        }
    elif isinstance(msg, State):
        d = {
            "ty": "state",
            "k": msg.k,
            "t": msg.t,
            "x": list(msg.x),
            "y": list(msg.y),
            "th": list(msg.theta),
            "u": list(msg.u),
            "w": list(msg.omega),
            "V": list(msg.V),
            "phi": list(msg.phi),
            "st": list(msg.status),
            "h": [list(h) for h in msg.heard],
            "stop": list(msg.stopped),
            "dead": list(msg.dead),
            "rtf": msg.rtf,
            "late": msg.late,
        }
    elif isinstance(msg, End):
        d = {"ty": "end", "k": msg.k, "reason": msg.reason}
    elif isinstance(msg, Done):
        d = {
            "ty": "done",
            "k": msg.k,
            "reason": msg.reason,
            "bad": msg.malformed,
            "late": msg.late,
            "wall": msg.wall_s,
        }
    elif isinstance(msg, Stats):
        d = {
            "ty": "stats",
            "id": msg.id,
            "steps": msg.steps,
            "recv": {int(j): int(n) for j, n in msg.received.items()},
            "bad": msg.malformed,
        }
    else:  # pragma: no cover - the type union is closed
        raise TypeError(f"not a fleet message: {type(msg).__name__}")
    d["v"] = WIRE_VERSION
    return bytes(_packb(d))


def _int(d: dict[Any, Any], key: str) -> int:
    v = d.get(key)
    if type(v) is not int:
        raise WireError(f"field {key!r}: expected an integer, got {type(v).__name__}")
    return v


def _float(d: dict[Any, Any], key: str) -> float:
    v = d.get(key)
    if type(v) is float:
        return v
    if type(v) is int:
        return float(v)
    raise WireError(f"field {key!r}: expected a number, got {type(v).__name__}")


def _finite(d: dict[Any, Any], key: str) -> float:
    v = _float(d, key)
    if not math.isfinite(v):
        raise WireError(f"field {key!r}: not finite ({v})")
    return v


def _str(d: dict[Any, Any], key: str) -> str:
    v = d.get(key)
    if not isinstance(v, str):
        raise WireError(f"field {key!r}: expected a string, got {type(v).__name__}")
    return v


def _ints(v: Any, key: str) -> tuple[int, ...]:
    if not isinstance(v, list) or any(type(e) is not int for e in v):
        raise WireError(f"field {key!r}: expected a list of integers")
    return tuple(v)


def _floats(d: dict[Any, Any], key: str, n: int | None = None) -> tuple[float, ...]:
    v = d.get(key)
    if not isinstance(v, list):
        raise WireError(f"field {key!r}: expected a list of numbers")
    out = []
    for e in v:
        if type(e) is float:
            out.append(e)
        elif type(e) is int:
            out.append(float(e))
        else:
            raise WireError(f"field {key!r}: expected a list of numbers")
    if n is not None and len(out) != n:
        raise WireError(f"field {key!r}: expected {n} values, got {len(out)}")
    return tuple(out)


def decode(data: bytes | bytearray | memoryview) -> Message:
    """Decode and validate one message. Raises :class:`WireError`."""
    try:
        d = msgpack.unpackb(bytes(data), raw=False, strict_map_key=False, use_list=True)
    except Exception as err:
        raise WireError(f"not msgpack: {type(err).__name__}: {err}") from None
    if not isinstance(d, dict):
        raise WireError(f"expected a map, got {type(d).__name__}")
    v = d.get("v")
    if v != WIRE_VERSION:
        raise WireError(f"wire version {v!r}, this build speaks {WIRE_VERSION}")
    ty = d.get("ty")
    if ty == "pose":
        return Pose(
            _int(d, "k"),
            _finite(d, "t"),
            _finite(d, "x"),
            _finite(d, "y"),
            _finite(d, "th"),
            _ints(d.get("n"), "n"),
        )
    if ty == "pos":
        return Position(
            _int(d, "k"), _finite(d, "t"), _int(d, "id"), _finite(d, "x"), _finite(d, "y")
        )
    if ty == "cmd":
        return Cmd(
            _int(d, "k"),
            _int(d, "id"),
            _finite(d, "u"),
            _finite(d, "w"),
            _finite(d, "V"),
            _finite(d, "phi"),
            _int(d, "st"),
            _ints(d.get("h"), "h"),
        )
    if ty == "state":
        x = _floats(d, "x")
        n = len(x)
        h = d.get("h")
        if not isinstance(h, list) or len(h) != n:
            raise WireError("field 'h': expected one list of ids per agent")
        st = _ints(d.get("st"), "st")
        if len(st) != n:
            raise WireError(f"field 'st': expected {n} values")
        return State(
            _int(d, "k"),
            _finite(d, "t"),
            x,
            _floats(d, "y", n),
            _floats(d, "th", n),
            _floats(d, "u", n),
            _floats(d, "w", n),
            _floats(d, "V", n),
            _floats(d, "phi", n),
            st,
            tuple(_ints(e, "h") for e in h),
            _ints(d.get("stop"), "stop"),
            _ints(d.get("dead"), "dead"),
            _finite(d, "rtf"),
            _int(d, "late"),
        )
    if ty == "end":
        return End(_int(d, "k"), _str(d, "reason"))
    if ty == "done":
        return Done(
            _int(d, "k"), _str(d, "reason"), _int(d, "bad"), _int(d, "late"), _finite(d, "wall")
        )
    if ty == "stats":
        recv = d.get("recv")
        if not isinstance(recv, dict) or any(
            type(a) is not int or type(b) is not int for a, b in recv.items()
        ):
            raise WireError("field 'recv': expected a map of id to count")
        return Stats(_int(d, "id"), _int(d, "steps"), dict(recv), _int(d, "bad"))
    raise WireError(f"unknown message type {ty!r}")
