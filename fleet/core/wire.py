"""Every message fleet puts on Zenoh or in a record, declared once.

Each message is one typed :class:`msgspec.Struct`. From that one declaration come the msgpack
codec (:func:`encode`, :class:`Codec`), the validation of what arrives (types, bounds, finite
floats: a message that breaks any of them raises :class:`~fleet.core.errors.WireError`, which
receivers count and drop), the JSON schemas stored in the MCAP record (:func:`json_schema`)
and the typed record reader (:mod:`fleet.record.reader`). No other module lists a message's
fields.

Wire messages are msgpack maps tagged by ``"ty"`` and carrying ``"v"`` (the wire version). Times
are sim time in seconds; ``k`` is the step number.

Key expressions, all under ``fleet/<run-id>/`` (see :class:`Keys`):

  agent/<i>/obs        world -> agent i     :class:`Obs`: i's pose and what its radio lets
                                            through this step, one message; or :class:`End`
  agent/<i>/cmd        agent i -> world     :class:`Cmd`: the command for step k
  agent/<i>/stats      agent i -> supervisor  :class:`Stats`, at its exit
  agent/<i>/pose       robot i -> world     :class:`Pose`: an external robot's own pose
  world/state          world -> supervisor  :class:`State`: ground truth of step k
  world/done           world -> all         :class:`Done`: the run is over after step k
  world/fault          world -> launcher    :class:`FaultReq`: signal an agent's process now
  launcher/fault       launcher -> world    :class:`FaultAck`: done (or not)
  launcher/exit        launcher -> world    :class:`Exited`: an agent's process has ended
  supervisor/ack       supervisor -> world  :class:`Ack`: every step up to k is recorded
  supervisor/progress  supervisor -> launcher  :class:`Progress`
  supervisor/event     supervisor -> launcher  :class:`Event`, as it is recorded
  supervisor/finished  supervisor -> launcher  :class:`Finished`: the record is closed
  alive/world, alive/supervisor, alive/agent/<i>   liveliness tokens

An agent subscribes to its own ``agent/<i>/obs`` key and to nothing else of the data plane, so
one key prefix, ``agent/<i>/``, is all that access control must grant it.
"""

from __future__ import annotations

import json
import math
import re
import sys
import typing
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any, Generic, NamedTuple, TypeVar

import msgspec

from fleet.core.control import Command, Finite
from fleet.core.errors import BadInputError, WireError

if TYPE_CHECKING:
    from fleet.core.config import Scenario

WIRE_VERSION = 2
RUN_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
NonNeg = Annotated[int, msgspec.Meta(ge=0)]
Time = Annotated[float, msgspec.Meta(ge=0.0, le=sys.float_info.max)]


def check_run_id(run_id: str) -> str:
    if not RUN_ID_RE.fullmatch(run_id):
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

    def obs(self, i: int) -> str:
        return f"fleet/{self.run_id}/agent/{i}/obs"

    def cmd(self, i: int) -> str:
        return f"fleet/{self.run_id}/agent/{i}/cmd"

    def pose(self, i: int) -> str:
        """An external robot's pose (``external = true``): robot -> world."""
        return f"fleet/{self.run_id}/agent/{i}/pose"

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
    def fault_req(self) -> str:
        return f"fleet/{self.run_id}/world/fault"

    @property
    def fault_ack(self) -> str:
        return f"fleet/{self.run_id}/launcher/fault"

    @property
    def exited(self) -> str:
        return f"fleet/{self.run_id}/launcher/exit"

    @property
    def ack(self) -> str:
        return f"fleet/{self.run_id}/supervisor/ack"

    @property
    def progress(self) -> str:
        return f"fleet/{self.run_id}/supervisor/progress"

    @property
    def event(self) -> str:
        return f"fleet/{self.run_id}/supervisor/event"

    @property
    def finished(self) -> str:
        return f"fleet/{self.run_id}/supervisor/finished"

    @property
    def supervisor_all(self) -> str:
        return f"fleet/{self.run_id}/supervisor/*"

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


# ---- wire messages --------------------------------------------------------------------------


class Wire(msgspec.Struct, kw_only=True, tag_field="ty", gc=False):
    """Base of every wire message: tagged by ``ty``, versioned by ``v``."""

    v: int = WIRE_VERSION

    def __post_init__(self) -> None:
        if self.v != WIRE_VERSION:
            raise ValueError(f"wire version {self.v}, this build speaks {WIRE_VERSION}")


class Nbr(NamedTuple):
    """One neighbour position the radio delivered: ``age`` is how old it is (s of sim time)."""

    id: NonNeg
    x: Finite
    y: Finite
    age: Time


class Obs(Wire, tag="obs", kw_only=True):
    """World -> agent i: its own pose at step k and the neighbour positions it receives."""

    k: NonNeg
    t: Time
    x: Finite
    y: Finite
    theta: Finite
    nbrs: list[Nbr]
    #: the first observation after this agent was out of touch (its liveliness token went and
    #: came back): it takes this step, however far the world's clock moved meanwhile
    rejoined: bool = False


class End(Wire, tag="end", kw_only=True):
    """World -> agent i, on its obs key: the run is over after step k."""

    k: int
    reason: str


class Cmd(Wire, tag="cmd", kw_only=True):
    """Agent i -> world: the command for step k, and the neighbours it was computed from."""

    k: NonNeg
    id: NonNeg
    cmd: Command
    heard: list[NonNeg]
    #: the age of each position heard, in steps of dt (as heard): a whole number, as every
    #: position is a step's, and small on the wire (a float would be 9 bytes)
    age_steps: list[NonNeg] = []
    #: the law raised, at this step: why (the agent is stopped for good from now on)
    error: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if not all(math.isfinite(v) for v in self.cmd[:4]):
            raise ValueError(f"cmd: not finite ({self.cmd})")


class Pose(Wire, tag="pose", kw_only=True):
    """An external robot -> world, on ``agent/<id>/pose``: where the robot is, from its own
    localisation (a motion-capture bridge, another simulator); ``stamp`` is its clock's time
    (s) at the fix, so that the world keeps the newest of poses that arrive out of order."""

    id: NonNeg
    stamp: Finite
    x: Finite
    y: Finite
    theta: Finite


class Frame(Wire, kw_only=True):
    """Ground truth of one step: the poses at ``t`` and the commands applied from ``t`` on.

    Shared by the wire's :class:`State` and the record's :class:`Step`."""

    k: NonNeg
    t: Time
    x: list[float]
    y: list[float]
    theta: list[float]
    cmd: list[Command]
    heard: list[list[NonNeg]]  # what each agent reports it heard (empty while stopped)
    links: list[bool]  # the radio's links in range, in layout order
    age_steps: list[list[NonNeg]] = []  # the age of each position heard, in steps of dt
    errors: list[tuple[NonNeg, str]] = []  # (agent, why): its law raised at this step
    stopped: list[NonNeg] = []  # agents stopped this step: command missing or stale
    #: agents out of touch (their liveliness token went, [network] rejoin_timeout not over):
    #: stopped, their radio off, taken back if they come back in time
    away: list[NonNeg] = []
    rtf: float | None = None  # real-time factor so far (sim time / wall time), networked
    late: int | None = None  # late commands so far, networked


#: what the air did to a link's last message (:attr:`State.air`, one byte per link): nothing
#: (delivered, or lost otherwise), or it was lost in a collision, corrupted by bit errors, or
#: dropped from the sender's full queue
AIR_FATES = ("", "collided", "corrupted", "queued_drop")


class State(Frame, tag="state", kw_only=True):
    """World -> supervisor: the ground truth of step k."""

    dead: list[NonNeg] = []  # agents lost for good (killed, ended, or not back in time)
    lost: list[tuple[NonNeg, str]] = []  # (agent, why): lost for good at this step
    #: external robots whose pose stopped coming ([network] pose_timeout): held (stopped,
    #: their radio off) until their poses come again
    held: list[NonNeg] = []
    #: the air on ([links] bitrate or ber): per link, in layout order, the index in
    #: AIR_FATES of what became of its last message; empty: the air is off
    air: bytes = b""


class LinkCount(NamedTuple):
    """One link's messages over a run, as the world's radio counted them."""

    sent: NonNeg
    delivered: NonNeg
    lost: NonNeg
    blocked: NonNeg  # not sent: a fault (blackout, partition, a killed or frozen agent)
    #: the medium ([links] line_of_sight, duplicate, pathloss): sent but the line of sight was
    #: blocked; second copies delivered; the mean SNR of the messages sent (dB; None: no path
    #: loss)
    blocked_los: NonNeg = 0
    duplicated: NonNeg = 0
    mean_snr_db: float | None = None
    #: the air ([links] bitrate, mac, ber; world/air.py): sent but lost in a collision at the
    #: hearer; corrupted by bit errors; dropped from the sender's full queue (never sent); the
    #: mean delay of the messages delivered (s: queue, air time, latency and jitter; None:
    #: the medium is off)
    collided: NonNeg = 0
    corrupted: NonNeg = 0
    queued_drop: NonNeg = 0
    mean_delay: float | None = None


class Done(Wire, tag="done", kw_only=True):
    """World -> all: the run is over after step k (-1: before any step)."""

    k: int
    reason: str
    malformed: NonNeg
    late: NonNeg
    wall_s: Time
    links: list[LinkCount] = []  # per link, in layout order


class FaultReq(Wire, tag="fault_req", kw_only=True):
    """World -> launcher: carry out a process fault (``kill``, ``stop`` or ``cont`` an agent's
    process) at step k; in lockstep the world waits for the :class:`FaultAck`."""

    k: NonNeg
    fault: NonNeg  # its index in [[faults]]
    action: str
    agent: NonNeg


class FaultAck(Wire, tag="fault_ack", kw_only=True):
    """Launcher -> world: the signal of a :class:`FaultReq` was sent (``ok``) or not."""

    fault: NonNeg
    action: str
    ok: bool
    detail: str = ""


class Exited(Wire, tag="exited", kw_only=True):
    """Launcher -> world: agent ``agent``'s process has ended (exit status ``code``; a signal
    is minus its number), so it will not come back: lost for good at once."""

    agent: NonNeg
    code: int


class Stats(Wire, tag="stats", kw_only=True):
    """Agent i -> supervisor, at its exit: what it received."""

    id: NonNeg
    steps: NonNeg
    received: dict[int, NonNeg]  # neighbour id -> positions received
    malformed: NonNeg


class Ack(Wire, tag="ack", kw_only=True):
    """Supervisor -> world: the record holds every step up to ``k`` but those of ``missing``
    (inclusive ranges it never received: it was out of touch with the world); the end
    handshake."""

    k: int
    missing: list[tuple[NonNeg, NonNeg]] = []


class Progress(Wire, tag="progress", kw_only=True):
    """Supervisor -> launcher: the run's progress, every few steps."""

    k: int
    steps: int
    t: float
    rtf: float
    events: dict[str, int]


class Hearing(NamedTuple):
    """At a violation, what ``hearer`` knew of ``heard``: may it hear it (``allowed``), was the
    link in range, did it use a position of it, and how old that was (s)."""

    hearer: int
    heard: int
    allowed: bool
    in_range: bool
    used: bool
    age: float | None
    #: in range but unused, with [links] line_of_sight on: the obstacle in the way, in words
    los: str | None = None
    #: in range but unused, with the air on: what became of its last message, in words
    air: str | None = None


class Event(Wire, tag="event", kw_only=True):
    """Something the monitor or the supervisor saw: a violation, a link drop, a goal reached.

    On the record's ``/fleet/events`` channel, and on the wire to the launcher."""

    step: int
    t: float
    kind: str
    agents: list[int]
    detail: str = ""
    value: float | None = None
    obstacle: int | None = None
    #: link_drop: "range" (out of range), "loss" (messages stopped in range), or the fault
    cause: str | None = None
    #: violation between agents: "fresh", "stale" or "missing" data (see the monitor)
    data: str | None = None
    hearing: list[Hearing] | None = None

    def line(self) -> str:
        who = "-".join(str(a) for a in self.agents)
        ob = f" obstacle {self.obstacle}" if self.obstacle is not None else ""
        if not who and not ob:  # of the run, not of an agent (steps_missed)
            return f"step {self.step} t={self.t:.3f}s {self.kind}: {self.detail}"
        return f"step {self.step} t={self.t:.3f}s {self.kind}: agents {who}{ob}: {self.detail}"


class Finished(Wire, tag="finished", kw_only=True):
    """Supervisor -> launcher: the record is closed, with what it holds."""

    path: str
    steps: int  # steps in the record
    last_k: int  # the last step recorded
    world_k: int | None  # the world's last step, from its Done (None: no Done came)
    reason: str


WireMessage = (
    Obs
    | End
    | Cmd
    | State
    | Done
    | Stats
    | Ack
    | Progress
    | Event
    | Finished
    | FaultReq
    | FaultAck
    | Exited
    | Pose
)

# ---- record messages ------------------------------------------------------------------------


class Layout(msgspec.Struct, kw_only=True, gc=False):
    """The order of the agents in every step's arrays (config order), and the obstacles'
    count. Nothing O(N^2): the pairs a step holds name their agents by index in ``ids``."""

    ids: list[int]
    obstacles: int = 0


def layout_for(sc: Scenario) -> Layout:
    """The array layout of a scenario's record: the order of the agents."""
    return Layout(ids=list(sc.ids), obstacles=len(sc.obstacles))


#: the largest time stamp an MCAP record holds (uint64, read as int64)
_MAX_NS = 2**63 - 1


def sim_ns(t: float) -> int:
    """The log time (ns) of sim time ``t`` in every record channel, clamped to what an MCAP
    timestamp can hold."""
    if not t > 0.0:  # negative, zero or NaN
        return 0
    return _MAX_NS if t >= 9.2e9 else round(t * 1e9)


class Step(Frame, tag="step", kw_only=True):
    """One step as an engine or the supervisor hands it to the record: the frame (with what
    each agent heard and the links, which the record's sinks may draw) and the monitor's
    constraint values, O(N): per agent its least c over the other agents, over the obstacles,
    and of the disc O, and the *near* pairs only (c below ``[record] near_c``, every violation
    among them). The record stores it in columns (:class:`StepBatch`)."""

    min_c_agents: list[float]  # per agent: its least c_ij, eq. (2), over every other agent
    min_c_obstacles: list[float]  # per agent: its least c_im over the obstacles (Remark 2)
    c_region: list[float]  # per agent: c_i0, eq. (5)
    #: (a, b, c_ab), a < b agent indices in layout order, c_ab < near_c (or NaN), sorted
    near: list[tuple[int, int, float]] = []
    #: (a, m, c_am), agent index and obstacle index, c_am < near_c (or NaN), sorted
    near_obstacles: list[tuple[int, int, float]] = []

    @classmethod
    def of(
        cls,
        frame: Frame,
        *,
        min_c_agents: list[float],
        min_c_obstacles: list[float],
        c_region: list[float],
        near: list[tuple[int, int, float]],
        near_obstacles: list[tuple[int, int, float]],
    ) -> Step:
        """A state (or any frame) with its constraint values: the frame's fields as they
        are."""
        fields = {f: getattr(frame, f) for f in Frame.__struct_fields__ if f != "v"}
        return cls(
            **fields,
            min_c_agents=min_c_agents,
            min_c_obstacles=min_c_obstacles,
            c_region=c_region,
            near=near,
            near_obstacles=near_obstacles,
        )


class StepBatch(msgspec.Struct, kw_only=True, gc=False):
    """The record's ``/fleet/steps``: ``n`` consecutive steps of ``agents`` agents, column by
    column. Every column is packed little-endian bytes (numpy ``dtype`` in the comment),
    per step (``[n]``) or per step and agent (``[n, agents]``, step-major, agents in layout
    order); the near pairs are ``near_n[s]`` rows per step, in step order."""

    n: NonNeg
    agents: NonNeg
    k: bytes  # <i8 [n]
    t: bytes  # <f8 [n]
    x: bytes  # <f8 [n, agents]
    y: bytes  # <f8 [n, agents]
    theta: bytes  # <f8 [n, agents]
    u: bytes  # <f8 [n, agents]  the command: u, omega, V, phi, status
    omega: bytes  # <f8 [n, agents]
    V: bytes  # <f8 [n, agents]
    phi: bytes  # <f8 [n, agents]
    status: bytes  # <i4 [n, agents]
    stopped: bytes  # u1 [n, agents]: 1 while run with u = omega = 0 (no command)
    away: bytes  # u1 [n, agents]: 1 while out of touch (its liveliness token gone)
    heard: bytes  # <u2 [n, agents]: how many positions of neighbours the agent used
    oldest: bytes  # <i4 [n, agents]: the oldest of those, in steps of dt (-1: none used)
    min_c_agents: bytes  # <f8 [n, agents]
    min_c_obstacles: bytes  # <f8 [n, agents]
    c_region: bytes  # <f8 [n, agents]
    near_n: bytes  # <i4 [n]
    near_a: bytes  # <i4 [sum near_n]: agent index
    near_b: bytes  # <i4: agent index, > near_a
    near_c: bytes  # <f8
    near_obstacles_n: bytes  # <i4 [n]
    near_obstacles_a: bytes  # <i4: agent index
    near_obstacles_m: bytes  # <i4: obstacle index
    near_obstacles_c: bytes  # <f8
    rtf: bytes  # <f8 [n], NaN: none
    late: bytes  # <i8 [n], -1: none
    errors: list[tuple[int, int, str]] = []  # (k, agent id, why): its law raised


class Config(msgspec.Struct, kw_only=True):
    """The record's ``/fleet/config``, written once, first."""

    version: int
    mode: str  # "sim" | "up"
    scenario: dict[str, Any]  # the Scenario, validated on read; its schema is Scenario's
    layout: Layout
    toml: str = ""
    run_id: str = ""
    clock: str = ""


class LinkStat(msgspec.Struct, kw_only=True):
    """One link's statistics over a run: ``fleet report --json``'s ``link_stats``."""

    link: tuple[int, int]
    sent: int
    delivered: int
    lost: int
    blocked: int
    mean_age: float | None  # s of sim time, over the steps i used a position of j
    max_age: float | None
    #: the medium (docs/radio-and-faults.md#the-medium): sent but blocked by an obstacle in
    #: the line of sight; second copies delivered; the mean SNR of the messages sent (dB)
    blocked_los: int = 0
    duplicated: int = 0
    mean_snr_db: float | None = None
    #: the air (docs/radio-and-faults.md#the-air): lost in a collision; corrupted; dropped
    #: from the sender's full queue; the mean delay of the messages delivered (s)
    collided: int = 0
    corrupted: int = 0
    queued_drop: int = 0
    mean_delay: float | None = None


class Summary(msgspec.Struct, kw_only=True, omit_defaults=True):
    """The record's ``/fleet/summary``, written once, last: with what ``fleet report`` needs,
    so that it need not read the steps."""

    steps: int
    reason: str
    malformed: dict[str, Any] | None = None
    received: dict[str, dict[str, int]] | None = None
    rtf: float | None = None
    late: int | None = None
    wall_s: float | None = None
    agents_lost: list[int] | None = None
    world_k: int | None = None  # networked: the world's last step (from its Done)
    #: the links that were allowed and in range at some step (no others)
    link_stats: list[LinkStat] | None = None
    #: networked: the steps the supervisor never received (it was out of touch with the
    #: world), as inclusive ranges [first, last]; none: the record holds every step
    missing_steps: list[tuple[int, int]] | None = None
    t_end: float | None = None  # the last step's time
    #: the last step's positions, in layout order (null: not finite)
    final_x: list[float | None] | None = None
    final_y: list[float | None] | None = None
    #: the least c over every step and agent (null: no such constraint, or none finite);
    #: the region's over the agents with proximity = true
    min_c_agents: float | None = None
    min_c_obstacles: float | None = None
    min_c_region: float | None = None
    nonfinite_c: int | None = None  # per-agent least values that were NaN


# ---- the codec -------------------------------------------------------------------------------

_encoder = msgspec.msgpack.Encoder()
T = TypeVar("T")


def encode(msg: msgspec.Struct) -> bytes:
    """One message as msgpack bytes."""
    return _encoder.encode(msg)


def position_bytes(agent_id: int) -> int:
    """The size of one position of this agent as the wire carries it (a :class:`Nbr`: id,
    x, y and age), in bytes: what a radio broadcasts of it, before any header."""
    return len(_encoder.encode(Nbr(agent_id, 0.0, 0.0, 0.0)))


class _Never(Wire, tag="never", kw_only=True):
    """Never sent: decoding through a union with it makes the ``ty`` tag required."""


class Codec(Generic[T]):
    """A decoder for the message types one receiver accepts; anything else is a WireError.

    A wire message must carry its ``ty`` tag, whether one type is accepted or several."""

    def __init__(self, kind: Any) -> None:
        kinds = typing.get_args(kind) or (kind,)
        tagged = all(isinstance(k, type) and issubclass(k, Wire) for k in kinds)
        self._dec: msgspec.msgpack.Decoder[Any] = msgspec.msgpack.Decoder(
            kind | _Never if tagged else kind
        )

    def decode(self, data: bytes | bytearray | memoryview) -> T:
        try:
            msg: T = self._dec.decode(data)
        except (msgspec.DecodeError, ValueError) as err:
            raise WireError(str(err)) from None
        if isinstance(msg, _Never):
            raise WireError("a message type this receiver does not take: 'never'")
        return msg


ANY: Codec[WireMessage] = Codec(WireMessage)


def decode(data: bytes | bytearray | memoryview) -> WireMessage:
    """Decode and validate any wire message. Raises :class:`WireError`."""
    return ANY.decode(data)


# ---- schemas for the record -------------------------------------------------------------------

_json_encoder = msgspec.json.Encoder()


def json_schema(kind: type[msgspec.Struct], name: str) -> bytes:
    """The JSON schema of a record channel's message, for MCAP's ``jsonschema`` encoding."""
    schema: dict[str, Any] = msgspec.json.schema(kind)
    defs = schema.pop("$defs", {})
    ref = schema.pop("$ref", "")
    top = dict(defs.pop(ref.rsplit("/", 1)[-1], {})) if ref else schema
    top["title"] = name
    if defs:
        top["$defs"] = defs
    if kind is Config:
        from fleet.core.config import Scenario

        scenario = Scenario.model_json_schema(by_alias=True)
        top.setdefault("$defs", {}).update(scenario.pop("$defs", {}))  # refs from the root
        top["properties"]["scenario"] = scenario
    return json.dumps({"$schema": "https://json-schema.org/draft/2020-12/schema", **top}).encode()


def to_json(msg: msgspec.Struct) -> bytes:
    """A record message as strict JSON (NaN and infinities become null)."""
    return _json_encoder.encode(msg)
