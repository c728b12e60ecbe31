"""Scenario configuration: TOML validated by pydantic, one model per section.

``load_scenario(path)`` returns a frozen :class:`Scenario` or raises
:class:`~fleet.errors.ConfigError` whose problems name the field path
(``agents[2].k``) and the offending value. ``check_feasible`` refuses
scenarios that cannot run; ``scenario_warnings`` lists legal but dubious
choices (Remark 3, sampling).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, ValidationError

from fleet.errors import BadInputError, ConfigError, InfeasibleScenarioError

Point = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]
PosFloat = Annotated[FiniteFloat, Field(gt=0)]
RunName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,64}$")]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, populate_by_name=True)


class RunConfig(_Section):
    """``[run]``: time base, stopping rule and seed."""

    name: RunName = "scenario"
    seed: Annotated[int, Field(ge=0)] = 0
    dt: Annotated[FiniteFloat, Field(gt=0, le=1.0)] = 0.01
    horizon: PosFloat = 60.0
    goal_tolerance: PosFloat = 0.05
    stop_when_done: bool = True


class ControllerConfig(_Section):
    """``[controller]``: parameters of the Lyapunov-like barrier function, eqs. (3)-(11)."""

    delta: Annotated[FiniteFloat, Field(ge=1.0, le=1000.0)] = 1.5
    barrier: Literal["log", "inverse"] = "log"
    phi_dot: Literal["finite_difference", "analytic", "zero"] = "finite_difference"
    hold_gradient: Annotated[FiniteFloat, Field(gt=0)] = 1e-12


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
    hears: list[Annotated[int, Field(ge=0)]] | Literal["all"] = Field(default_factory=list)

    def start_heading(self) -> float:
        """The configured heading, or the bearing of the goal when none is given."""
        if self.heading is not None:
            return self.heading
        return math.atan2(self.goal[1] - self.start[1], self.goal[0] - self.start[0])


class SensingConfig(_Section):
    """``[sensing]``: what the emulated radio does to the positions it carries."""

    position_noise: Annotated[FiniteFloat, Field(ge=0)] = 0.0


class NetworkConfig(_Section):
    """``[network]``: how ``fleet up`` runs the processes."""

    clock: Literal["lockstep", "realtime"] = "lockstep"
    control_rate: Annotated[FiniteFloat, Field(gt=0, le=10000)] = 100.0
    command_timeout: PosFloat = 2.0
    neighbour_timeout: PosFloat = 0.5
    stale_after: PosFloat = 0.1
    ready_timeout: PosFloat = 30.0
    lease_ms: Annotated[int, Field(ge=100, le=600000)] = 1000


class Scenario(_Section):
    """A whole scenario file."""

    run: RunConfig = Field(default_factory=RunConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    region: RegionConfig
    obstacles: list[ObstacleConfig] = Field(default_factory=list)
    agents: Annotated[list[AgentConfig], Field(min_length=1)]
    sensing: SensingConfig = Field(default_factory=SensingConfig)
    network: NetworkConfig = Field(default_factory=NetworkConfig)

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(a.id for a in self.agents)

    def agent(self, agent_id: int) -> AgentConfig:
        for a in self.agents:
            if a.id == agent_id:
                return a
        raise BadInputError(f"--id: no agent with id {agent_id} (ids are {list(self.ids)})")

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
        return int(math.floor(self.run.horizon / self.run.dt + 1e-9))


def _path(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _problems_from(err: ValidationError) -> list[tuple[str, str]]:
    problems = []
    for e in err.errors():
        loc = tuple(p for p in e["loc"] if p not in ("list[...]", "literal['all']"))
        # pydantic names union branches in loc; keep only real path parts
        loc = tuple(p for p in loc if not (isinstance(p, str) and p.startswith(("list[", "literal["))))
        if e["type"] == "extra_forbidden":
            msg = f"unknown key (value {_short(e['input'])})"
        elif e["type"] == "missing":
            msg = "required key is missing"
        else:
            msg = f"{e['msg']} (got {_short(e['input'])})"
        problems.append((_path(loc), msg))
    # a union error is reported once per branch; keep each path once
    seen: set[tuple[str, str]] = set()
    uniq = []
    for p in problems:
        if p[0] not in {s[0] for s in seen}:
            uniq.append(p)
        seen.add(p)
    return uniq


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
            problems.append((f"agents[{n}].hears", f"lists an id twice (got {a.hears})"))
    leaders = [n for n, a in enumerate(sc.agents) if a.role == "leader"]
    if len(leaders) != 1:
        problems.append(
            ("agents", f"exactly one agent must have role = \"leader\" (found {len(leaders)})")
        )
    return problems


def parse_scenario(data: dict[str, Any], source: str = "") -> Scenario:
    """Validate a decoded TOML document. Raises :class:`ConfigError`."""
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
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError([("", f"not valid TOML: {err}")], source) from None
    sc = parse_scenario(data, source)
    if feasible:
        check_feasible(sc, source)
    return sc


def _dist(a: list[float], b: list[float]) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def feasibility_problems(sc: Scenario) -> list[tuple[str, str]]:
    """Reasons the scenario cannot run, each with the field it concerns."""
    problems: list[tuple[str, str]] = []
    c0, R0 = sc.region.center, sc.region.R0
    for n, a in enumerate(sc.agents):
        for key, p in (("start", a.start), ("goal", a.goal)):
            d = _dist(p, c0)
            if d >= R0 - a.radius:
                problems.append(
                    (
                        f"agents[{n}].{key}",
                        f"{p} is outside the disc O: distance {d:.6g} from the centre, "
                        f"must be < R0 - radius = {R0 - a.radius:.6g}",
                    )
                )
        for m, ob in enumerate(sc.obstacles):
            for key, p in (("start", a.start), ("goal", a.goal)):
                d = _dist(p, ob.center)
                if d <= a.radius + ob.radius:
                    problems.append(
                        (
                            f"agents[{n}].{key}",
                            f"{p} overlaps obstacles[{m}]: distance {d:.6g} "
                            f"<= radius sum {a.radius + ob.radius:.6g}",
                        )
                    )
    for n, a in enumerate(sc.agents):
        for m in range(n + 1, len(sc.agents)):
            b = sc.agents[m]
            dmin = a.radius + b.radius
            for key in ("start", "goal"):
                d = _dist(getattr(a, key), getattr(b, key))
                if d <= dmin:
                    problems.append(
                        (
                            f"agents[{m}].{key}",
                            f"agents {a.id} and {b.id} overlap at the {key}: distance {d:.6g} "
                            f"<= radius sum {dmin:.6g}",
                        )
                    )
    return problems


def check_feasible(sc: Scenario, source: str = "") -> None:
    problems = feasibility_problems(sc)
    if problems:
        raise InfeasibleScenarioError(problems, source)


def scenario_warnings(sc: Scenario) -> list[str]:
    """Legal but risky choices: Remark 3 and the sampling trap."""
    out: list[str] = []
    leaders = [a for a in sc.agents if a.role == "leader"]
    for a in sc.agents:
        for b in leaders:
            if b.id == a.id or b.id not in sc.hears(a.id) or a.id in sc.hears(b.id):
                continue
            if a.k <= b.k:
                out.append(
                    f"agents.id={a.id}: follower avoids the leader {b.id} (which does not avoid it) "
                    f"with k = {a.k:g} <= the leader's k = {b.k:g}; Remark 3 asks k_follower > k_leader"
                )
        if a.lam * sc.run.dt >= 0.5:
            out.append(
                f"agents.id={a.id}: lambda * dt = {a.lam * sc.run.dt:g}; keep it well below 1"
            )
        if a.k * sc.run.dt > a.radius:
            out.append(
                f"agents.id={a.id}: k * dt = {a.k * sc.run.dt:g} exceeds the radius "
                f"{a.radius:g}; one step can jump past a boundary"
            )
    return out


def scenario_to_jsonable(sc: Scenario) -> dict[str, Any]:
    """The scenario as plain JSON types, with TOML key names (``lambda``)."""
    return sc.model_dump(mode="json", by_alias=True)
