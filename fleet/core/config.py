"""Scenario configuration: TOML validated by pydantic, one model per section.

``load_scenario(path)`` returns a frozen :class:`Scenario` or raises
:class:`~fleet.core.errors.ConfigError` whose problems name the field path
(``agents[2].k``) and the offending value. ``check_feasible`` refuses
scenarios that cannot run; ``scenario_warnings`` lists legal but dubious
choices (Remark 3, sampling).
"""

from __future__ import annotations

import datetime
import difflib
import functools
import json
import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    FiniteFloat,
    Tag,
    ValidationError,
)

from fleet.core.errors import BadInputError, ConfigError, InfeasibleScenarioError
from fleet.core.robots import Robot

Point = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
PosFloat = Annotated[FiniteFloat, Field(gt=0)]
RunName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


def _hears_kind(value: Any) -> str | None:
    """Pick the branch of ``hears`` from the raw value, so an error is reported once."""
    if isinstance(value, list):
        return "ids"
    if value == "all":
        return "all"
    return None


#: ``hears``: a list of agent ids or the string ``"all"``. A tagged union: pydantic
#: validates one branch only, so a bad value gives one message, not one per branch.
Hears = Annotated[
    Annotated[list[Annotated[int, Field(ge=0)]], Tag("ids")]
    | Annotated[Literal["all"], Tag("all")],
    Discriminator(
        _hears_kind,
        custom_error_type="hears_type",
        custom_error_message='expected a list of agent ids or the string "all"',
    ),
]
#: Branch tags of tagged unions, by field name; they appear in pydantic's error
#: locations and are not part of the field path.
_UNION_TAGS: dict[str, frozenset[str]] = {"hears": frozenset({"ids", "all"})}


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class RunConfig(_Section):
    """``[run]``: time base, stopping rule and seed."""

    name: RunName = "scenario"
    seed: Annotated[int, Field(ge=0)] = 0
    dt: Annotated[FiniteFloat, Field(gt=0, le=1.0)] = 0.01
    horizon: Annotated[FiniteFloat, Field(gt=0, le=1e7)] = 60.0
    goal_tolerance: PosFloat = 0.05
    stop_when_done: bool = True


class SafeConfig(_Section):
    """``[controller.safe]``: the parts of ``law = "safe"`` (agent/safe.py), each switchable."""

    #: the discrete-time barrier speed clamp: c_{k+1} >= (1 - gamma) c_k per step
    clamp: bool = True
    gamma: Annotated[FiniteFloat, Field(gt=0, le=1.0)] = 0.1
    #: the clearance the clamp keeps beyond touching (m): c stays away from 0+
    margin: Annotated[FiniteFloat, Field(ge=0, le=10.0)] = 0.01
    #: leave a closing neighbour that does not hear back, at full speed
    escape: bool = True
    #: the gap to such a neighbour within which the agent may leave (m) ...
    escape_zone: Annotated[FiniteFloat, Field(gt=0, le=100.0)] = 2.0
    #: ... when it would touch within this time at its closing speed (s)
    escape_time: Annotated[FiniteFloat, Field(gt=0, le=1e4)] = 1.5
    #: how long an escape goes on after the threat has passed (s)
    escape_hold: Annotated[FiniteFloat, Field(ge=0, le=1e4)] = 0.5
    #: the extra clearance the clamp keeps from a neighbour that does not hear back (m)
    one_way_margin: Annotated[FiniteFloat, Field(ge=0, le=10.0)] = 0.1
    #: the speed towards the agent above which a neighbour counts as closing (m/s)
    closing_speed: Annotated[FiniteFloat, Field(ge=0, le=100.0)] = 0.01
    #: ... and whose straight course passes within this of touching the agent (m)
    escape_miss: Annotated[FiniteFloat, Field(ge=0, le=100.0)] = 0.2
    #: circulate around the nearest disc when the goal distance stops shrinking
    stall: bool = True
    #: the time without progress that counts as a stall (s)
    stall_time: Annotated[FiniteFloat, Field(gt=0, le=1e4)] = 2.0
    #: progress: the goal distance shrinking by at least this much (m)
    stall_progress: Annotated[FiniteFloat, Field(gt=0, le=100.0)] = 0.05
    #: how long a circulation lasts (s)
    circulate_time: Annotated[FiniteFloat, Field(gt=0, le=1e4)] = 2.0


class ControllerConfig(_Section):
    """``[controller]``: parameters of the Lyapunov-like barrier function, eqs. (3)-(11)."""

    delta: Annotated[FiniteFloat, Field(ge=1.0, le=1000.0)] = 1.5
    barrier: Literal["log", "inverse"] = "log"
    phi_dot: Literal["finite_difference", "analytic", "zero"] = "finite_difference"
    hold_gradient: Annotated[FiniteFloat, Field(gt=0)] = 1e-12
    #: the control law: "paper", "package.module:Name" or an entry point of fleet.controllers
    law: Annotated[str, Field(min_length=1, max_length=200)] = "paper"
    #: the options of law = "safe"
    safe: SafeConfig = Field(default_factory=SafeConfig)


class RegionConfig(_Section):
    """``[region]``: the connectivity disc O, eq. (5)."""

    center: Point
    R0: PosFloat


class ObstacleConfig(_Section):
    """``[[obstacles]]``: a static circular obstacle (Remark 2)."""

    center: Point
    radius: PosFloat


class AgentConfig(_Section):
    """``[[agents]]``: one unicycle and its controller gains."""

    id: Annotated[int, Field(ge=0, le=65535)]
    role: Literal["leader", "follower"] = "follower"
    start: Point
    heading: FiniteFloat | None = None
    goal: Point
    radius: PosFloat = 0.2
    k: PosFloat
    lam: PosFloat = Field(alias="lambda")
    proximity: bool = True
    hears: Hears = Field(default_factory=list)
    #: this agent's own law (default: [controller] law)
    law: Annotated[str, Field(min_length=1, max_length=200)] | None = None
    #: its computer's clock against sim time: ``offset + drift_ppm 1e-6 t`` s ahead (behind,
    #: negative). It stamps its positions and ages its neighbours' by it (agent/memory.py)
    clock_offset: Annotated[FiniteFloat, Field(ge=-1e4, le=1e4)] = 0.0
    clock_drift_ppm: Annotated[FiniteFloat, Field(ge=-1e5, le=1e5)] = 0.0
    #: the robot (world/robots.py; each key left out is [robot]'s): "unicycle" (the paper's,
    #: any speed and turn rate), "diff_drive" (two wheels, each at most wheel_speed_max),
    #: "bicycle" (a car: speed_max, steer_max over a wheelbase) or "double_integrator" (a
    #: point mass commanded by its acceleration: accel_max, speed_max)
    model: RobotModel | None = None
    wheel_radius: PosFloat | None = None
    axle_length: PosFloat | None = None
    wheel_speed_max: PosFloat | None = None
    wheelbase: PosFloat | None = None
    steer_max: Annotated[FiniteFloat, Field(gt=0.0, lt=1.5707963267948966)] | None = None
    speed_max: PosFloat | None = None
    wheel_accel_max: Annotated[FiniteFloat, Field(ge=0.0)] | None = None
    accel_max: PosFloat | None = None
    #: a real robot (or another simulator) in the loop: the world does not integrate it; its
    #: pose comes from ``agent/<id>/pose`` (docs/hardware.md). Real time only
    external: bool = False

    def start_heading(self) -> float:
        """The configured heading, or the bearing of the goal when none is given."""
        if self.heading is not None:
            return self.heading
        return math.atan2(self.goal[1] - self.start[1], self.goal[0] - self.start[0])


RobotModel = Literal["unicycle", "diff_drive", "bicycle", "double_integrator"]


#: a robot's parameters, in [robot] and each agent's table
ROBOT_KEYS = (
    "wheel_radius",
    "axle_length",
    "wheel_speed_max",
    "wheelbase",
    "steer_max",
    "speed_max",
    "wheel_accel_max",
    "accel_max",
)


class RobotConfig(_Section):
    """``[robot]``: every agent's robot unless its own table says otherwise (world/robots.py).
    The wheel values are the Robotarium GRITSbot's (0.2 m/s at most)."""

    model: RobotModel = "unicycle"
    #: m (the defaults are fleet.core.robots.Robot's)
    wheel_radius: PosFloat = Robot.wheel_radius
    #: m, between the wheels
    axle_length: PosFloat = Robot.axle_length
    #: rad/s each wheel turns at most
    wheel_speed_max: PosFloat = Robot.wheel_speed_max
    #: bicycle: m from the rear axle to the front (F1TENTH's), the most the front wheel
    #: steers (rad, F1TENTH's 24 degrees), and the most speed (m/s)
    wheelbase: PosFloat = Robot.wheelbase
    steer_max: Annotated[FiniteFloat, Field(gt=0.0, lt=1.5707963267948966)] = Robot.steer_max
    #: bicycle and double_integrator: m/s at most
    speed_max: PosFloat = Robot.speed_max
    #: diff_drive: rad/s^2 a wheel's speed changes at most (0: at once)
    wheel_accel_max: Annotated[FiniteFloat, Field(ge=0.0)] = Robot.wheel_accel_max
    #: double_integrator: m/s^2 at most
    accel_max: PosFloat = Robot.accel_max


class SensingConfig(_Section):
    """``[sensing]``: what the emulated radio does to the positions it carries."""

    position_noise: Annotated[FiniteFloat, Field(ge=0)] = 0.0


Prob = Annotated[FiniteFloat, Field(ge=0.0, le=1.0)]
NonNegFloat = Annotated[FiniteFloat, Field(ge=0.0, le=1e6)]
BurstLoss = Annotated[FiniteFloat, Field(ge=0.0, lt=1.0)]
BurstLength = Annotated[FiniteFloat, Field(ge=1.0, le=1e9)]
EdgeStart = Annotated[FiniteFloat, Field(ge=0.0, lt=1.0)]
#: a loss or a gain in dB, and a power in dBm (or an SNR in dB)
Db = Annotated[FiniteFloat, Field(ge=0.0, le=1000.0)]
Dbm = Annotated[FiniteFloat, Field(ge=-1000.0, le=1000.0)]


class LinkOverride(_Section):
    """``[[links.overrides]]``: one link's own values; a key left out keeps ``[links]``'s."""

    link: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    latency: NonNegFloat | None = None
    jitter: NonNegFloat | None = None
    loss: Prob | None = None
    burst_loss: BurstLoss | None = None
    burst_length: BurstLength | None = None
    edge_loss: Prob | None = None
    edge_start: EdgeStart | None = None


class TraceRow(_Section):
    """One row of ``[links] trace``: from sim time ``t`` on, link ``[i, j]`` (i hears j) has
    these values; a value left out (an empty cell) is the link model's."""

    t: Annotated[FiniteFloat, Field(ge=0.0)]
    link: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=2, max_length=2)]
    latency: NonNegFloat | None = None
    jitter: NonNegFloat | None = None
    loss: Prob | None = None


#: the columns of a trace file beside t, i and j
TRACE_COLUMNS = ("latency", "jitter", "loss")


class LinksConfig(_Section):
    """``[links]``: the emulated radio's delay and loss, per message (one position of agent j
    sent to agent i, each step j is in i's range). See world/radio.py for the model."""

    #: one-way delay, s
    latency: NonNegFloat = 0.0
    #: random extra delay per message, s: exponentially distributed with this mean
    jitter: NonNegFloat = 0.0
    #: independent loss probability per message
    loss: Prob = 0.0
    #: Gilbert-Elliott bursts: the long-run fraction of messages lost in bursts
    burst_loss: BurstLoss = 0.0
    #: and the mean length of a burst, in messages
    burst_length: BurstLength = 1.0
    #: distance-dependent loss: the loss probability at the 2 R0 edge of the range ...
    edge_loss: Prob = 0.0
    #: ... rising from 0 at this fraction of 2 R0 (quadratically: see world/radio.py)
    edge_start: EdgeStart = 0.5
    overrides: list[LinkOverride] = Field(default_factory=list)
    # ---- the medium (world/medium.py); each off by default ----
    #: a delivered position arrives a second time with this probability, the copy with its
    #: own delay (latency + its own jitter), as netem's duplicate does
    duplicate: Prob = 0.0
    #: line of sight past the obstacles (not "los": one letter from "loss"): "off"; "block" (a
    #: link whose straight segment crosses an obstacle disc carries nothing); "attenuate" (it
    #: loses obstacle_loss_db per obstacle crossed: needs pathloss)
    line_of_sight: Literal["off", "block", "attenuate"] = "off"
    obstacle_loss_db: Db = 20.0
    #: received power: "none", or "log_distance": P = tx_power_dbm - ref_loss_db
    #: - 10 exponent log10(max(d, ref_distance) / ref_distance) - X - (obstacles crossed)
    #: obstacle_loss_db, X the shadowing (dB); a message is received when its SNR,
    #: P - noise_floor_dbm, is at least snr_min_db. 2 R0 stays the hard limit.
    pathloss: Literal["none", "log_distance"] = "none"
    tx_power_dbm: Dbm = 27.0
    noise_floor_dbm: Dbm = -90.0
    exponent: Annotated[FiniteFloat, Field(gt=0.0, le=10.0)] = 2.5
    ref_loss_db: Db = 40.0
    ref_distance: Annotated[FiniteFloat, Field(gt=0.0, le=1e6)] = 1.0
    #: log-normal shadowing: X ~ N(0, shadowing_db^2) per pair of agents (both directions),
    #: correlated over the distance the two move (Gudmundson: exp(-moved / shadowing_distance))
    shadowing_db: Db = 0.0
    shadowing_distance: Annotated[FiniteFloat, Field(gt=0.0, le=1e6)] = 5.0
    snr_min_db: Dbm = 10.0
    #: replayed link conditions: rows (t, link, latency, jitter, loss), or in a TOML file the
    #: name of a CSV file (columns t, i, j and any of latency, jitter, loss; relative to the
    #: scenario file), read into rows when the scenario is loaded (world/radio.py)
    trace: list[TraceRow] = Field(default_factory=list)
    # ---- the air (world/air.py): capacity, message size, contention; off by default ----
    #: bit/s per radio (0: unlimited, no air time): a broadcast takes 8 bytes / bitrate s
    bitrate: Annotated[FiniteFloat, Field(ge=0.0, le=1e12)] = 0.0
    #: bytes each broadcast carries beside the position as the wire encodes it
    header_bytes: Annotated[int, Field(ge=0, le=65536)] = 28
    #: bit error rate: a message is corrupted with PER = 1 - (1 - ber)^(8 bytes)
    ber: Annotated[FiniteFloat, Field(ge=0.0, lt=1.0)] = 0.0
    #: messages a radio holds waiting for the air; past it, the oldest is dropped
    queue: Annotated[int, Field(ge=1, le=100000)] = 10
    #: medium access: "none" (each radio its own air), "aloha" (send when ready; broadcasts
    #: that overlap at a receiver in range of both collide), "csma" (listen first, back off)
    mac: Literal["none", "aloha", "csma"] = "none"

    @property
    def air(self) -> bool:
        """Do broadcasts take air time (``bitrate`` > 0: queues, and ``mac``)?"""
        return self.bitrate > 0.0

    @property
    def medium(self) -> bool:
        """Is any of the medium's options on (duplicates, line of sight, path loss, the air,
        bit errors)?"""
        return (
            self.duplicate > 0.0
            or self.line_of_sight != "off"
            or self.pathloss != "none"
            or self.air
            or self.ber > 0.0
        )

    @property
    def active(self) -> bool:
        """Does the radio do anything beyond the range filter?"""
        keys = ("latency", "jitter", "loss", "burst_loss", "edge_loss")
        return (
            any(getattr(self, k) > 0.0 for k in keys)
            or bool(self.overrides)
            or bool(self.trace)
            or self.medium
        )


FAULT_KINDS = ("kill", "freeze", "blackout", "partition")


class FaultConfig(_Section):
    """``[[faults]]``: something that goes wrong on purpose, at sim time ``at``.

    ``kill`` (SIGKILL ``agent``'s process), ``freeze`` (SIGSTOP it for ``duration``, then
    SIGCONT), ``blackout`` (``agent``'s radio off for ``duration``: it neither hears nor is
    heard), ``partition`` (the agents of different ``groups`` cannot hear each other for
    ``duration``)."""

    kind: Literal["kill", "freeze", "blackout", "partition"]
    at: Annotated[FiniteFloat, Field(ge=0.0)]
    agent: Annotated[int, Field(ge=0)] | None = None
    duration: PosFloat | None = None
    groups: list[list[Annotated[int, Field(ge=0)]]] | None = None


class NetworkConfig(_Section):
    """``[network]``: how ``fleet up`` runs the processes."""

    clock: Literal["lockstep", "realtime"] = "lockstep"
    control_rate: Annotated[FiniteFloat, Field(gt=0, le=10000)] = 100.0
    command_timeout: PosFloat = 2.0
    neighbour_timeout: PosFloat = 0.5
    stale_after: PosFloat = 0.1
    ready_timeout: PosFloat = 30.0
    lease_ms: Annotated[int, Field(ge=100, le=600000)] = 1000
    #: how long the world waits, at the end, for the supervisor to confirm the last step
    end_timeout: PosFloat = 10.0
    #: s (wall): how long a process whose session dropped (its liveliness token went: a
    #: freeze past its lease, its host cut off) has to come back before it is lost for good;
    #: also how long an agent or the supervisor waits for a world that went
    rejoin_timeout: Annotated[FiniteFloat, Field(gt=0, le=86400)] = 10.0
    #: s (wall): an external robot whose last pose is older than this is held (stopped, its
    #: radio off) until its poses come again (``pose_lost``, ``pose_back``)
    pose_timeout: Annotated[FiniteFloat, Field(gt=0, le=3600)] = 0.25


class RecordConfig(_Section):
    """``[record]``: what the record holds beside every step, for viewers
    (fleet/record/foxglove.py).

    The Foxglove channels are written at these rates, not every step: each is written at the
    steps k with k % round(1 / (rate * dt)) == 0 (every step when the rate is 1/dt or more),
    and at the last step; 0 writes none."""

    #: Hz: /fleet/scene (foxglove.SceneUpdate) and /tf (foxglove.FrameTransforms)
    scene_rate: Annotated[FiniteFloat, Field(ge=0.0, le=1e6)] = 10.0
    #: Hz: /fleet/plot (x, y, theta, u, omega, V and min c of every agent, flat JSON)
    plot_rate: Annotated[FiniteFloat, Field(ge=0.0, le=1e6)] = 10.0
    #: s of sim time of each agent's path that the scene's trail shows (0: no trail)
    trail: Annotated[FiniteFloat, Field(ge=0.0, le=1e6)] = 10.0
    #: m^2: every step holds the pairs (of agents, and of an agent and an obstacle) whose
    #: c is below this, and every violation (docs/record.md#near-pairs)
    near_c: Annotated[FiniteFloat, Field(ge=0.0, le=1e6)] = 1.0


class Scenario(_Section):
    """A whole scenario file."""

    run: RunConfig = Field(default_factory=RunConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    region: RegionConfig
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    agents: Annotated[list[AgentConfig], Field(min_length=1)]
    robot: RobotConfig = Field(default_factory=RobotConfig)
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)
    links: LinksConfig = Field(default_factory=LinksConfig)
    faults: list[FaultConfig] = Field(default_factory=list)
    record: RecordConfig = Field(default_factory=RecordConfig)

    def robot_of(self, agent_id: int) -> Robot:
        """Agent ``agent_id``'s robot: its own keys over ``[robot]``'s."""
        a = self.agent(agent_id)
        base = self.robot
        keys = ("model", *ROBOT_KEYS)
        return Robot(
            **{k: getattr(a, k) if getattr(a, k) is not None else getattr(base, k) for k in keys}
        )

    @functools.cached_property
    def unicycles(self) -> bool:
        """Is every agent the paper's unicycle?"""
        return all(self.robot_of(a.id).model == "unicycle" for a in self.agents)

    @functools.cached_property
    def external(self) -> tuple[int, ...]:
        """The ids of the agents that are real robots in the loop (``external = true``)."""
        return tuple(a.id for a in self.agents if a.external)

    def require_realtime(self, clock: str, what: str) -> None:
        """An external robot moves on the wall clock, so a run with one is a realtime
        ``fleet up``: anything else (``fleet sim``, a sweep, lockstep) is refused, naming the
        agent's field. ``what``: the command, for the message."""
        if clock == "realtime" or not self.external:
            return
        n = self.index_of(self.external[0])
        raise ConfigError(
            [
                (
                    f"agents[{n}].external",
                    f"agent {self.external[0]} is a real robot in the loop: it runs only in "
                    f"real time (fleet up --clock realtime), not in {what}",
                )
            ]
        )

    @functools.cached_property
    def skewed(self) -> bool:
        """Does any agent's clock disagree with sim time (clock_offset, clock_drift_ppm)?"""
        return any(a.clock_offset != 0.0 or a.clock_drift_ppm != 0.0 for a in self.agents)

    def clocks(self, agent_id: int) -> dict[int, tuple[float, float]]:
        """The (offset, drift_ppm) of this agent's clock and of each it hears; empty when no
        clock is skewed."""
        if not self.skewed:
            return {}
        by = self._by_id
        return {
            j: (by[j].clock_offset, by[j].clock_drift_ppm)
            for j in (agent_id, *self.hears(agent_id))
        }

    @functools.cached_property
    def ids(self) -> tuple[int, ...]:
        return tuple(a.id for a in self.agents)

    @functools.cached_property
    def _by_id(self) -> dict[int, AgentConfig]:
        return {a.id: a for a in self.agents}

    @functools.cached_property
    def _index(self) -> dict[int, int]:
        index: dict[int, int] = {}
        for n, a in enumerate(self.agents):
            index.setdefault(a.id, n)
        return index

    def agent(self, agent_id: int) -> AgentConfig:
        a = self._by_id.get(agent_id)
        if a is None:
            raise BadInputError(f"--id: no agent with id {agent_id} (ids are {list(self.ids)})")
        return a

    def index_of(self, agent_id: int) -> int:
        """The position of agent ``agent_id`` in ``agents`` (its ``agents[n]``), in O(1)."""
        n = self._index.get(agent_id)
        if n is None:
            raise BadInputError(f"--id: no agent with id {agent_id} (ids are {list(self.ids)})")
        return n

    @functools.cached_property
    def _hearers(self) -> tuple[dict[int, list[int]], list[int]]:
        """Who hears whom, reversed once: for each id, the ``agents[n]`` indices whose
        ``hears`` list names it; and the indices of the agents that hear ``"all"``."""
        named: dict[int, list[int]] = {}
        every: list[int] = []
        for n, a in enumerate(self.agents):
            if a.hears == "all":
                every.append(n)
            else:
                for j in a.hears:
                    named.setdefault(j, []).append(n)
        return named, every

    def heard_by(self, agent_id: int) -> tuple[int, ...]:
        """The ids of the agents that may hear agent ``agent_id``, in config order: O(K + the
        agents that hear "all"), not a scan of every agent's list."""
        named, every = self._hearers
        idx = sorted(set(named.get(agent_id, ())).union(every))
        agents = self.agents
        return tuple(agents[n].id for n in idx if agents[n].id != agent_id)

    def hears(self, agent_id: int) -> tuple[int, ...]:
        """The ids agent ``agent_id`` may hear, in config order."""
        spec = self.agent(agent_id).hears
        if spec == "all":
            return tuple(j for j in self.ids if j != agent_id)
        return tuple(spec)

    def hearing_pairs(self) -> tuple[tuple[int, int], ...]:
        """Every allowed link ``(i, j)``: agent i may hear agent j."""
        return tuple((a.id, j) for a in self.agents for j in self.hears(a.id))

    @property
    def steps(self) -> int:
        return math.floor(self.run.horizon / self.run.dt + 1e-9)


#: The model of each top-level table (or array of tables) of a scenario file.
_SECTION_MODELS: dict[str, type[BaseModel]] = {
    "run": RunConfig,
    "controller": ControllerConfig,
    "region": RegionConfig,
    "obstacles": ObstacleConfig,
    "agents": AgentConfig,
    "sensing": SensingConfig,
    "network": NetworkConfig,
    "links": LinksConfig,
    "faults": FaultConfig,
    "record": RecordConfig,
}


def _path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _toml(value: Any) -> str:
    """``value`` written the way it appears in a TOML file (``true``, ``"x"``, ``nan``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        if not value:
            return "{}"
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, datetime.date | datetime.time):
        return value.isoformat()
    return repr(value)


def dumps_toml(doc: dict[str, Any]) -> str:
    """A scenario-shaped document as TOML text: top-level keys, ``[tables]`` of values and
    ``[[arrays of tables]]``. Values are written by the rules of error messages, so a NaN
    is written as ``nan`` (which a scenario then refuses, naming the field)."""

    def is_tables(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    def key(k: str) -> str:
        return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)

    lines = [
        f"{key(k)} = {_toml(v)}"
        for k, v in doc.items()
        if not isinstance(v, dict) and not is_tables(v)
    ]
    for k, v in doc.items():
        tables = [v] if isinstance(v, dict) else v if is_tables(v) else []
        for table in tables:
            lines += ["", f"[{key(k)}]" if isinstance(v, dict) else f"[[{key(k)}]]"]
            lines += [f"{key(kk)} = {_toml(vv)}" for kk, vv in table.items()]
    return "\n".join(lines) + "\n"


def _short(value: Any) -> str:
    text = _toml(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _section_model(names: tuple[str, ...]) -> type[BaseModel] | None:
    """The model of the table at ``names`` (``()`` is the whole file, ``("agents",)`` an agent)."""
    if not names:
        return Scenario
    if names == ("links", "overrides"):
        return LinkOverride
    return _SECTION_MODELS.get(names[0]) if len(names) == 1 else None


def _unknown_key(loc: tuple[int | str, ...], value: Any) -> str:
    msg = f"unknown key (value {_short(value)})"
    model = _section_model(tuple(p for p in loc[:-1] if isinstance(p, str)))
    key = loc[-1] if loc else None
    if model is None or not isinstance(key, str):
        return msg
    allowed = [f.alias or name for name, f in model.model_fields.items()]
    # a key that starts a real one (lam: lambda) first, then the closest spelling
    close = [k for k in allowed if k.startswith(key) and k != key][:1]
    close = close or difflib.get_close_matches(key, allowed, n=1)
    if close:
        return f"{msg}; did you mean {close[0]!r}?"
    return f"{msg}; expected one of: {', '.join(allowed)}"


def _message(e: Any) -> str:
    kind, value = e["type"], e["input"]
    got = f"(got {_short(value)})"
    if kind == "extra_forbidden":
        return _unknown_key(tuple(e["loc"]), value)
    if kind == "missing":
        return "required key is missing"
    if kind in ("float_type", "int_type") and isinstance(value, bool):
        what = "a number" if kind == "float_type" else "an integer"
        return f"expected {what}, not a boolean {got}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"expected a table {got}"
    if kind == "list_type":
        return f"expected an array {got}"
    msg = str(e["msg"]).replace(" after validation", "")
    return f"{msg} {got}"


def _problems_from(err: ValidationError) -> list[tuple[str, str]]:
    """``(field_path, message)`` for each pydantic error, paths as in the TOML file."""
    problems: list[tuple[str, str]] = []
    for e in err.errors():
        raw: tuple[int | str, ...] = tuple(e["loc"])
        loc: list[int | str] = []
        for part in raw:
            prev = loc[-1] if loc else None
            tags = _UNION_TAGS.get(prev, frozenset()) if isinstance(prev, str) else frozenset()
            if isinstance(part, str) and part in tags:
                continue  # a tagged-union branch, not a key of the file
            loc.append(part)
        item = (_path(tuple(loc)), _message({**e, "loc": tuple(loc)}))
        if item not in problems:
            problems.append(item)
    return problems


def _check_references(sc: Scenario) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    seen: dict[int, int] = {}
    for n, a in enumerate(sc.agents):
        if a.id in seen:
            problems.append(
                (f"agents[{n}].id", f"duplicate id {a.id} (also agents[{seen[a.id]}].id)")
            )
        else:
            seen[a.id] = n
    for n, a in enumerate(sc.agents):
        if a.hears == "all":
            continue
        for m, j in enumerate(a.hears):
            if j not in seen:
                problems.append(
                    (f"agents[{n}].hears[{m}]", f"no agent with id {j} (ids are {list(seen)})")
                )
            elif j == a.id:
                problems.append((f"agents[{n}].hears[{m}]", f"agent {a.id} cannot hear itself"))
        if len(set(a.hears)) != len(a.hears):
            problems.append((f"agents[{n}].hears", f"lists an id twice (got {_toml(a.hears)})"))
    problems += _check_links(sc, seen)
    problems += _check_faults(sc, seen)
    problems += _check_network(sc)
    leaders = [n for n, a in enumerate(sc.agents) if a.role == "leader"]
    if not leaders:
        problems.append(
            ("agents", 'no agent has role = "leader"; exactly one must (found 0 leaders)')
        )
    for n in leaders[1:]:
        problems.append(
            (
                f"agents[{n}].role",
                f'"leader" again (agents[{leaders[0]}] is the leader); exactly one agent '
                f"may be the leader (found {len(leaders)})",
            )
        )
    return problems


def _check_links(sc: Scenario, seen: dict[int, int]) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    pairs: dict[tuple[int, int], int] = {}
    for n, ov in enumerate(sc.links.overrides):
        where = f"links.overrides[{n}].link"
        i, j = ov.link
        bad = [x for x in (i, j) if x not in seen]
        if bad:
            problems.append((where, f"no agent with id {bad[0]} (ids are {list(seen)})"))
            continue
        if j not in sc.hears(i):
            problems.append(
                (
                    where,
                    f"agent {i} does not hear agent {j} (agents[{seen[i]}].hears); "
                    "an override names a link [i, j] where i hears j",
                )
            )
        elif (i, j) in pairs:
            problems.append((where, f"link [{i}, {j}] again (also links.overrides[{pairs[i, j]}])"))
        else:
            pairs[i, j] = n
    if sc.links.line_of_sight == "attenuate" and sc.links.pathloss == "none":
        problems.append(
            (
                "links.line_of_sight",
                '"attenuate" takes obstacle_loss_db off the received power, which only '
                'links.pathloss = "log_distance" models (got links.pathloss = "none"); '
                'use line_of_sight = "block", or set pathloss',
            )
        )
    for n, row in enumerate(sc.links.trace):
        i, j = row.link
        if i not in seen or j not in seen or j not in sc.hears(i):
            problems.append(
                (
                    f"links.trace[{n}].link",
                    f"[{i}, {j}] (t = {row.t:g}) is not a link: a trace row names a link "
                    "[i, j] where i hears j",
                )
            )
    if sc.links.mac != "none" and not sc.links.air:
        problems.append(
            (
                "links.mac",
                f'"{sc.links.mac}" shares the air, which takes time only at a bit rate '
                "(got links.bitrate = 0, unlimited: no broadcast would ever overlap another); "
                'set links.bitrate, or mac = "none"',
            )
        )
    return problems


def _check_network(sc: Scenario) -> list[tuple[str, str]]:
    """A rejoin takes at least a lease (the session is seen to drop only once it runs out):
    a ``rejoin_timeout`` not longer than that could never let a process back."""
    net = sc.network
    lease_s = net.lease_ms / 1000
    if net.rejoin_timeout <= lease_s:
        return [
            (
                "network.rejoin_timeout",
                f"must be longer than the lease (network.lease_ms = {net.lease_ms}, "
                f"{lease_s:g} s): a dropped session is noticed only once its lease runs out "
                f"(got {net.rejoin_timeout:g})",
            )
        ]
    return []


def _check_faults(sc: Scenario, seen: dict[int, int]) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    horizon = sc.run.horizon
    for n, f in enumerate(sc.faults):
        at = f"faults[{n}]"
        if f.at > horizon:
            problems.append(
                (f"{at}.at", f"{f.at:g} is beyond the horizon run.horizon = {horizon:g}")
            )
        if f.kind == "partition":
            if f.agent is not None:
                problems.append((f"{at}.agent", "a partition names groups, not an agent"))
            if f.groups is None:
                problems.append(
                    (f"{at}.groups", "required key is missing (two or more groups of agent ids)")
                )
            else:
                if len([g for g in f.groups if g]) < 2:
                    problems.append(
                        (
                            f"{at}.groups",
                            "a partition needs two or more non-empty groups "
                            f"(got {_toml(f.groups)})",
                        )
                    )
                where: dict[int, int] = {}
                for g, group in enumerate(f.groups):
                    for m, x in enumerate(group):
                        if x not in seen:
                            problems.append(
                                (
                                    f"{at}.groups[{g}][{m}]",
                                    f"no agent with id {x} (ids are {list(seen)})",
                                )
                            )
                        elif x in where:
                            problems.append(
                                (
                                    f"{at}.groups[{g}][{m}]",
                                    f"agent {x} is in two groups (also groups[{where[x]}])",
                                )
                            )
                        else:
                            where[x] = g
        else:
            if f.groups is not None:
                problems.append((f"{at}.groups", f"only a partition has groups, not a {f.kind}"))
            if f.agent is None:
                problems.append((f"{at}.agent", f"required key is missing (the agent to {f.kind})"))
            elif f.agent not in seen:
                problems.append(
                    (f"{at}.agent", f"no agent with id {f.agent} (ids are {list(seen)})")
                )
        if f.kind == "kill":
            if f.duration is not None:
                problems.append((f"{at}.duration", "a kill is for good: it has no duration"))
        elif f.duration is None:
            problems.append(
                (f"{at}.duration", f"required key is missing (how long the {f.kind} lasts, s)")
            )
    return problems


def read_trace(path: Path) -> list[dict[str, Any]]:
    """The rows of a trace CSV file (``t, i, j`` and any of :data:`TRACE_COLUMNS`; an empty
    cell: the link model's value), as ``[links] trace`` rows. Raises ValueError saying what
    is wrong, by line."""
    import csv

    try:
        with open(path, encoding="utf-8", newline="") as f:
            reader = csv.DictReader(f)
            head = [h.strip() for h in reader.fieldnames or []]
            missing = [c for c in ("t", "i", "j") if c not in head]
            if missing:
                raise ValueError(f"{path}: no column {', '.join(missing)} (got {', '.join(head)})")
            unknown = [c for c in head if c not in ("t", "i", "j", *TRACE_COLUMNS)]
            if unknown:
                known = ", ".join(("t", "i", "j", *TRACE_COLUMNS))
                raise ValueError(f"{path}: unknown column {unknown[0]!r} (known: {known})")
            rows = []
            for line, raw in enumerate(reader, start=2):
                cells = {k.strip(): (v or "").strip() for k, v in raw.items() if k is not None}
                try:
                    row: dict[str, Any] = {
                        "t": float(cells["t"]),
                        "link": [int(cells["i"]), int(cells["j"])],
                    }
                    for c in TRACE_COLUMNS:
                        if cells.get(c):
                            row[c] = float(cells[c])
                except ValueError as err:
                    raise ValueError(f"{path} line {line}: {err}") from None
                rows.append(row)
    except OSError as err:
        raise ValueError(f"cannot read the trace {str(path)!r}: {err.strerror or err}") from None
    return rows


def _with_trace_rows(data: dict[str, Any], source: str) -> dict[str, Any]:
    """The document with ``[links] trace = "file.csv"`` read into rows (the file relative to
    the scenario file ``source``, or the working directory)."""
    links = data.get("links")
    if not isinstance(links, dict) or not isinstance(links.get("trace"), str):
        return data
    name = links["trace"]
    base = Path(source).parent if source and Path(source).is_file() else Path()
    try:
        rows = read_trace(base / name)
    except ValueError as err:
        raise ConfigError([("links.trace", str(err))], source) from None
    return {**data, "links": {**links, "trace": rows}}


def parse_scenario(data: dict[str, Any], source: str = "") -> Scenario:
    """Validate a decoded TOML document. Raises :class:`ConfigError`."""
    data = _with_trace_rows(data, source)
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_problems_from(err), source) from None
    problems = _check_references(sc)
    if problems:
        raise ConfigError(problems, source)
    return sc


def load_scenario(path: str | Path, *, feasible: bool = True) -> Scenario:
    """Read, validate and (by default) feasibility-check a scenario file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise BadInputError(f"CONFIG: no such file {str(p)!r}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise BadInputError(f"CONFIG: cannot read {str(p)!r}: {err}") from None
    return loads_scenario(text, source=str(p), feasible=feasible)


def loads_scenario(text: str, *, source: str = "", feasible: bool = True) -> Scenario:
    """Decode, validate and (by default) feasibility-check TOML text."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError([("", f"not valid TOML: {err}")], source) from None
    except RecursionError:
        problem = ("", "not valid TOML: arrays or tables are nested too deeply")
        raise ConfigError([problem], source) from None
    sc = parse_scenario(data, source)
    if feasible:
        check_feasible(sc, source)
    return sc


def _dist(a: list[float], b: list[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def _close_pairs(sc: Scenario) -> list[tuple[int, int]]:
    """The pairs (n, m), n < m, of agents whose starts or goals may overlap, in order: those
    closer than the largest radius sum, found with the spatial grid (O(N), not every pair)."""
    import numpy as np

    from fleet.core.grid import Grid

    agents = sc.agents
    if len(agents) < 2:
        return []
    h = 2.0 * max(a.radius for a in agents) * (1.0 + 1e-9) + 1e-12
    found: set[tuple[int, int]] = set()
    for key in ("start", "goal"):
        xy = np.array([getattr(a, key) for a in agents], dtype=np.float64).reshape(-1, 2)
        i, j = Grid(np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1]), h).pairs()
        found.update(zip(i.tolist(), j.tolist(), strict=True))
    return sorted(found)


#: a grid cell is a little wider than the reach it serves, so that rounding in ``x / cell``
#: cannot put two points within reach more than one cell apart
_CELL_SLACK = 1.0 + 1e-9
#: ... and at least this share of the largest coordinate: cell indices stay small integers
_CELL_SPAN = 1e-6


def _cell_size(reach: float, points: list[list[float]]) -> float:
    """The side of a grid cell for points within ``reach`` of each other (any larger side
    finds them too, only with more candidates)."""
    span = max((abs(c) for p in points for c in p), default=0.0)
    return max(reach * _CELL_SLACK, span * _CELL_SPAN, 1e-300)


def _cell(p: list[float], size: float) -> tuple[int, int]:
    return (math.floor(p[0] / size), math.floor(p[1] / size))


def _grid(points: list[list[float]], size: float) -> dict[tuple[int, int], list[int]]:
    """The indices of ``points`` by grid cell, ascending within each cell."""
    cells: dict[tuple[int, int], list[int]] = {}
    for n, p in enumerate(points):
        cells.setdefault(_cell(p, size), []).append(n)
    return cells


def _around(cells: dict[tuple[int, int], list[int]], p: list[float], size: float) -> list[int]:
    """The indices in the 3 x 3 cells around ``p``'s: every point within ``size`` of it
    (and some farther)."""
    cx, cy = _cell(p, size)
    out: list[int] = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            out += cells.get((cx + dx, cy + dy), ())
    return out


def feasibility_problems(sc: Scenario) -> list[tuple[str, str]]:
    """Reasons the scenario cannot run, each with the field it concerns.

    A start or goal must lie inside the disc O with the agent's whole body
    (distance from the centre < R0 - radius), clear of every obstacle, and
    clear of every other agent's start (resp. goal). An agent that does not
    encode the proximity term (``proximity = false``) may have its goal outside
    O: nothing in its controller holds it inside, which is how a scenario makes
    links drop.

    The problems come in the order of the checks written as plain loops (each agent's
    region and obstacles, then each pair of agents, start then goal), but the pairs are found
    on a grid of cells as wide as the largest radius sum: O(N + M + pairs that touch), not
    O(N^2) or O(N M), so that a fleet of 10,000 checks in well under a second.
    """
    problems: list[tuple[str, str]] = []
    c0, R0 = sc.region.center, sc.region.R0
    agents = sc.agents
    obstacles = sc.obstacles
    keys = ("start", "goal")
    points = {key: [getattr(a, key) for a in agents] for key in keys}
    r_max = max(a.radius for a in agents)
    ob_size = ob_cells = None
    if obstacles:
        centres = [ob.center for ob in obstacles]
        reach = r_max + max(ob.radius for ob in obstacles)
        ob_size = _cell_size(reach, centres + points["start"] + points["goal"])
        ob_cells = _grid(centres, ob_size)
    for n, a in enumerate(agents):
        for key, p in (("start", a.start), ("goal", a.goal)):
            if key == "goal" and not a.proximity:
                continue
            d = _dist(p, c0)
            if d >= R0 - a.radius:
                problems.append(
                    (
                        f"agents[{n}].{key}",
                        f"{_toml(p)} is outside the disc O: distance {d:.6g} from the centre "
                        f"{_toml(c0)}, must be < R0 - radius = {R0 - a.radius:.6g}",
                    )
                )
        if ob_cells is None or ob_size is None:
            continue
        near = sorted(set(_around(ob_cells, a.start, ob_size) + _around(ob_cells, a.goal, ob_size)))
        for m in near:
            ob = obstacles[m]
            for key, p in (("start", a.start), ("goal", a.goal)):
                d = _dist(p, ob.center)
                if d <= a.radius + ob.radius:
                    where = "inside" if d < ob.radius else "overlapping"
                    problems.append(
                        (
                            f"agents[{n}].{key}",
                            f"{_toml(p)} is {where} obstacles[{m}] at {_toml(ob.center)}: "
                            f"distance {d:.6g} <= radius sum {a.radius + ob.radius:.6g}",
                        )
                    )
    for n, m in _close_pairs(sc):
        a, b = sc.agents[n], sc.agents[m]
        dmin = a.radius + b.radius
        for key in ("start", "goal"):
            pa, pb = getattr(a, key), getattr(b, key)
            d = _dist(pa, pb)
            if d <= dmin:
                problems.append(
                    (
                        f"agents[{m}].{key}",
                        f"{_toml(pb)} (agent {b.id}) overlaps the {key} {_toml(pa)} of "
                        f"agents[{n}] (agent {a.id}): distance {d:.6g} "
                        f"<= radius sum {dmin:.6g}",
                    )
                )
    return problems


def check_feasible(sc: Scenario, source: str = "") -> None:
    """Raise :class:`InfeasibleScenarioError` listing every :func:`feasibility_problems`."""
    problems = feasibility_problems(sc)
    if problems:
        raise InfeasibleScenarioError(problems, source)


def _may_hear(a: AgentConfig, j: int) -> bool:
    """Does agent ``a`` hear agent id ``j`` (another agent)? O(1) for ``"all"`` (no list of
    every id built), O(K) for a list."""
    return j != a.id if a.hears == "all" else j in a.hears


def warning_problems(sc: Scenario) -> list[tuple[str, str]]:
    """Legal but risky choices as ``(field_path, message)``: Remark 3 and the sampling trap."""
    out: list[tuple[str, str]] = []
    dt = sc.run.dt
    leaders = [(m, b) for m, b in enumerate(sc.agents) if b.role == "leader"]
    for n, a in enumerate(sc.agents):
        for m, b in leaders:
            if b.id == a.id or not _may_hear(a, b.id) or _may_hear(b, a.id):
                continue
            if a.k <= b.k:
                out.append(
                    (
                        f"agents[{n}].k",
                        f"agent {a.id} avoids the leader {b.id} (which does not avoid it) "
                        f"with k = {a.k:g} <= the leader's k = {b.k:g} (agents[{m}].k); "
                        "Remark 3 asks k_follower > k_leader",
                    )
                )
        if a.lam * dt >= 0.5:
            out.append(
                (
                    f"agents[{n}].lambda",
                    f"lambda * dt = {a.lam:g} * {dt:g} = {a.lam * dt:g} (agent {a.id}); "
                    "keep it well below 1",
                )
            )
        if a.k * dt > a.radius:
            out.append(
                (
                    f"agents[{n}].k",
                    f"k * dt = {a.k:g} * {dt:g} = {a.k * dt:g} exceeds the radius {a.radius:g} "
                    f"(agent {a.id}); one step can jump past a boundary",
                )
            )
    return out


def scenario_warnings(sc: Scenario) -> list[str]:
    """:func:`warning_problems` as ``"field_path: message"`` lines, the format of errors."""
    return [f"{path}: {msg}" for path, msg in warning_problems(sc)]


def scenario_to_jsonable(sc: Scenario) -> dict[str, Any]:
    """The scenario as plain JSON types, with TOML key names (``lambda``)."""
    return sc.model_dump(mode="json", by_alias=True)
