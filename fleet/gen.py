"""``fleet gen``: random scenarios that are feasible by construction, from a few agents to tens
of thousands.

:func:`generate` turns a :class:`GenSpec` (agents, obstacles, hears, pick, leader, seed) into a
TOML-shaped document that :func:`fleet.core.config.parse_scenario` and
:func:`~fleet.core.config.check_feasible` accept; :func:`render` writes it as text, headed by
the command that makes it. The same spec gives byte-identical text: every random draw comes
from ``numpy.random.default_rng(seed)``, in a fixed order.

The rules (constants below):

* **Gains and sizes** are the paper's (configs/paper.toml): radius 0.2 for agents and
  obstacles, k = 0.5 for the leader and 1.0 for followers (Remark 3), lambda = 5, delta = 1.5,
  log barrier, finite-difference phi_dot, dt = 0.01, goal tolerance 0.05.
* **Spacing.** Every start, goal and obstacle centre is at least ``SPACING`` = 4 r = 0.8 from
  every other one (one body diameter of clear space between any two bodies, a goal never under
  another agent's start), and at least ``EDGE`` = 0.4 inside the agents' proximity boundary
  (distance from the centre <= R0 - r - EDGE). The points are distinct sites of a hexagonal
  lattice of pitch ``PITCH`` = 1.2 (randomly rotated and shifted), each moved by a random
  jitter of at most (PITCH - SPACING) / 2, so the spacing holds by construction.
* **R0** (area rule): the ``n = 2 N + M`` points may fill at most ``FILL`` = 2/3 of the
  lattice sites, so the sites' disc needs the area ``n * A_site / FILL`` (``A_site`` =
  sqrt(3)/2 PITCH^2, the area of one lattice cell), plus the circumradius of a cell (then
  any rotation and shift holds enough sites), plus jitter, radius and edge:
  ``R0 = max(6, ceil_0.5(sqrt(n A_site / (FILL pi)) + PITCH/sqrt(3) + jitter + r + EDGE))``;
  6 is the paper's R0. So R0 grows like sqrt(N) and the density stays the same: 6 up to
  N = 17, 9.5 for 50, 12.5 for 100, 26 for 500, 110 for 10,000. At most ``MAX_AGENTS`` =
  65,535 agents (an agent id is at most that), and R0 at most ``MAX_R0`` = 300 (obstacles).
* **Hearing.** ``hears = "all"`` (everyone), ``"ring"`` (the two ring neighbours by id), or K
  others (``"half"``: K = (N - 1) // 2), picked (``pick``) at random (the default) or as the K
  nearest starts (a KD-tree, scipy's): O(N K) either way, never O(N^2).
* **Horizon.** Straight at its goal, an agent with u = k tanh(e) closes the distance e0 down
  to the tolerance in ``T = ln(sinh e0 / sinh tol) / k`` seconds; the horizon is
  ``max(60, ceil_10(HORIZON_FACTOR * max_i T_i))`` with ``HORIZON_FACTOR`` = 3, slack for the
  turns and detours around the others (60 s is the paper's). ``stop_when_done`` ends a run
  early once every agent is in.
* **Network** timeouts grow with N for big lockstep runs on one host: ready_timeout =
  max(30, 1.2 N), command_timeout = max(2, 0.1 N), end_timeout = max(10, 0.3 N),
  lease_ms = max(1000, 50 N), rejoin_timeout = max(10, 0.2 N) (four leases); the rest is
  NetworkConfig's defaults.

The schema (config.py) wants exactly one agent with ``role = "leader"``. With ``leader``
off, agent 1 keeps that label but is a follower in all that matters: it has the followers'
gain and hears like every other agent (``role`` changes nothing else).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Annotated, Any, Literal, get_args

import numpy as np
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    ValidationError,
    ValidationInfo,
    field_validator,
)
from pydantic_core import PydanticCustomError

from fleet.core.config import RobotModel, dumps_toml
from fleet.core.errors import BadInputError
from fleet.core.robots import Robot

#: the paper's values (configs/paper.toml): body radius of agents and obstacles, gains
RADIUS = 0.2
OBSTACLE_RADIUS = 0.2
K_LEADER = 0.5
K_FOLLOWER = 1.0
LAMBDA = 5.0
DELTA = 1.5
DT = 0.01
GOAL_TOLERANCE = 0.05
#: least distance between any two of the starts, goals and obstacle centres
SPACING = 4 * RADIUS
#: clear space between a start or goal and the agent's proximity boundary R0 - r
EDGE = 2 * RADIUS
#: lattice pitch; each point moves at most JITTER off its site
PITCH = 1.2
#: the jitter, less a little so that rounding to ROUND decimals keeps SPACING
JITTER = (PITCH - SPACING) / 2 - 1e-3
ROUND = 3
#: the largest share of lattice sites that may be used
FILL = 2.0 / 3.0
#: the area of one hexagonal lattice cell
CELL_AREA = math.sqrt(3.0) / 2.0 * PITCH**2
#: the paper's R0, the smallest disc generated; and the largest
MIN_R0 = 6.0
MAX_R0 = 300.0
#: the most agents: ids 1..N, and an agent id is at most 65535 (AgentConfig.id)
MAX_AGENTS = 65535
#: the paper's horizon, the shortest generated; and the slack on the straight-line time
MIN_HORIZON = 60.0
HORIZON_FACTOR = 3.0

MAX_SEED = 2**63 - 1  # a TOML integer


def _err(message: str) -> PydanticCustomError:
    return PydanticCustomError("gen", message)


def _hears_value(value: Any) -> Any:
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise _err(f'expected "all", "half", "ring" or a count K of agents (got {value!r})')
    if isinstance(value, str) and value not in ("all", "half", "ring"):
        raise _err(f'expected "all", "half", "ring" or a count K of agents (got {value!r})')
    return value


def _models_value(value: Any) -> Any:
    if isinstance(value, str):
        value = [m.strip() for m in value.split(",")]
    if not isinstance(value, list | tuple) or not value:
        raise _err(f"expected robot models, e.g. unicycle,diff_drive (got {value!r})")
    known = get_args(RobotModel)
    for m in value:
        if m not in known:
            raise _err(f"unknown robot model {m!r} (known: {', '.join(known)})")
    return tuple(value)


class GenSpec(BaseModel):
    """What ``fleet gen`` is asked for; the field names are the CLI's option names."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    #: how many agents, ids 1..N
    agents: int
    #: how many static obstacles
    obstacles: int = 0
    #: whom a follower hears: ``"all"``, ``K`` others, ``"half"`` of the others
    #: (K = (N - 1) // 2), or its two ``"ring"`` neighbours
    hears: Annotated[int | Literal["all", "half", "ring"], BeforeValidator(_hears_value)] = "all"
    #: how K (or half) are picked: ``"random"`` others, or the ``"nearest"`` starts
    pick: Literal["random", "nearest"] = "random"
    #: agent 1 is the paper's leader (k = 0.5, hears nobody); off: every agent is a follower
    leader: bool = True
    #: the seed of every random draw
    seed: int = 0
    #: each agent's robot, drawn uniformly from these (world/robots.py); one: every agent's
    models: Annotated[tuple[str, ...], BeforeValidator(_models_value)] = ("unicycle",)

    @field_validator("agents")
    @classmethod
    def _agents_fit(cls, n: int) -> int:
        if n < 1:
            raise _err(f"expected at least 1 agent (got {n})")
        if n > MAX_AGENTS:
            raise _err(
                f"{n} agents do not fit: ids run 1..N and an agent id is at most {MAX_AGENTS} "
                f"(at most {max_agents()} agents)"
            )
        need = region_radius(n, 0)
        if need > MAX_R0:
            raise _err(
                f"{n} agents do not fit: they need a disc O of radius R0 = {need:g} > {MAX_R0:g}, "
                f"the generator's limit (at most {max_agents()} agents fit)"
            )
        return n

    @field_validator("obstacles")
    @classmethod
    def _obstacles_fit(cls, m: int, info: ValidationInfo) -> int:
        if m < 0:
            raise _err(f"expected a count of 0 or more (got {m})")
        n = info.data.get("agents")
        if isinstance(n, int):
            need = region_radius(n, m)
            if need > MAX_R0:
                raise _err(
                    f"{m} obstacles do not fit beside {n} agents: they need a disc O of radius "
                    f"R0 = {need:g} > {MAX_R0:g}, the generator's limit"
                )
        return m

    @field_validator("hears")
    @classmethod
    def _hears_count(cls, h: int | str, info: ValidationInfo) -> int | str:
        if isinstance(h, int):
            if h < 0:
                raise _err(f"expected a count K of 0 or more (got {h})")
            n = info.data.get("agents")
            if isinstance(n, int) and h >= n:
                raise _err(
                    f"K = {h} others, but with {n} agents each has only {n - 1} others (K < N)"
                )
        return h

    @field_validator("pick")
    @classmethod
    def _pick_picks(cls, pick: str, info: ValidationInfo) -> str:
        h = info.data.get("hears")
        if pick != "random" and h in ("all", "ring"):
            raise _err(
                f"{pick} picks K others (--hears K or half); --hears {h} picks no one "
                f"(got {pick!r})"
            )
        return pick

    @field_validator("seed")
    @classmethod
    def _seed_range(cls, s: int) -> int:
        if not 0 <= s <= MAX_SEED:
            raise _err(f"expected a seed in 0..2**63-1 (got {s})")
        return s


def cli_option(field: str) -> str:
    """The CLI option of a :class:`GenSpec` field (``agents`` -> ``--agents``)."""
    return "--leader/--no-leader" if field == "leader" else f"--{field}"


def parse_spec(data: Mapping[str, Any], name: Callable[[str], str] = cli_option) -> GenSpec:
    """Validate ``data`` as a :class:`GenSpec`. Raises :class:`BadInputError`, one line per
    problem, each starting with ``name(field)`` (by default the CLI option)."""
    try:
        return GenSpec.model_validate(dict(data))
    except ValidationError as err:
        lines = []
        for e in err.errors():
            field = str(e["loc"][0]) if e["loc"] else ""
            msg = e["msg"] if e["type"] == "gen" else f"{e['msg']} (got {e['input']!r})"
            lines.append(f"{name(field)}: {msg}" if field else msg)
        raise BadInputError("\n".join(lines)) from None


def _ceil_to(x: float, step: float) -> float:
    return math.ceil(x / step - 1e-9) * step


def region_radius(agents: int, obstacles: int) -> float:
    """R0 for ``agents`` agents and ``obstacles`` obstacles: the area rule of the module doc."""
    n = 2 * agents + obstacles
    sites = math.sqrt(n * CELL_AREA / (FILL * math.pi)) + PITCH / math.sqrt(3.0)
    return max(MIN_R0, _ceil_to(sites + JITTER + 1e-3 + RADIUS + EDGE, 0.5))


def max_agents() -> int:
    """The most agents (without obstacles): at most MAX_AGENTS, and R0 <= MAX_R0."""
    if region_radius(MAX_AGENTS, 0) <= MAX_R0:
        return MAX_AGENTS
    lo, hi = 1, 1
    while region_radius(hi, 0) <= MAX_R0:
        lo, hi = hi, hi * 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if region_radius(mid, 0) <= MAX_R0 else (lo, mid)
    return lo


def _log_sinh(x: float) -> float:
    """ln sinh x for x > 0, without overflow."""
    return x + math.log1p(-math.exp(-2.0 * x)) - math.log(2.0)


def convergence_time(distance: float, k: float, tol: float = GOAL_TOLERANCE) -> float:
    """Seconds for u = k tanh(e), heading on the goal, to bring e from ``distance`` to ``tol``:
    d(sinh e)/dt = -k sinh e, so T = ln(sinh e0 / sinh tol) / k."""
    if distance <= tol:
        return 0.0
    return (_log_sinh(distance) - _log_sinh(tol)) / k


def horizon_for(times: list[float]) -> float:
    """The horizon rule: ``max(60, ceil_10(3 * max T_i))``."""
    return max(MIN_HORIZON, _ceil_to(HORIZON_FACTOR * max(times, default=0.0), 10.0))


def network_for(agents: int) -> dict[str, Any]:
    """``[network]`` values for a lockstep run of ``agents`` processes on one host."""
    return {
        "clock": "lockstep",
        "ready_timeout": max(30.0, 1.2 * agents),
        "command_timeout": max(2.0, 0.1 * agents),
        "end_timeout": max(10.0, 0.3 * agents),
        "lease_ms": max(1000, 50 * agents),
        # longer than the lease, which a rejoin takes at least: four of them
        "rejoin_timeout": max(10.0, 0.2 * agents),
    }


def run_name(spec: GenSpec) -> str:
    """``gen-n<N>[-m<M>][-ring|-half|-k<K>][-nearest][-noleader]-s<seed>``: the options that
    differ from the defaults, then the seed."""
    parts = [f"gen-n{spec.agents}"]
    if spec.obstacles:
        parts.append(f"m{spec.obstacles}")
    if spec.hears in ("ring", "half"):
        parts.append(str(spec.hears))
    elif isinstance(spec.hears, int):
        parts.append(f"k{spec.hears}")
    if spec.pick != "random":
        parts.append(spec.pick)
    if not spec.leader:
        parts.append("noleader")
    if spec.models != ("unicycle",):  # a run name takes letters, digits, "_" and "-" only
        parts.append("_".join(_MODEL_SHORT[m] for m in spec.models))
    parts.append(f"s{spec.seed}")
    return "-".join(parts)


#: each robot model's part of a generated scenario's name
_MODEL_SHORT = {"unicycle": "uni", "diff_drive": "dd", "bicycle": "car", "double_integrator": "di"}


def command_for(spec: GenSpec) -> str:
    """The ``fleet gen`` command line (without ``--out``) that makes ``spec``."""
    pick = f"--pick {spec.pick} " if spec.pick != "random" else ""
    models = f" --models {','.join(spec.models)}" if spec.models != ("unicycle",) else ""
    return (
        f"fleet gen --agents {spec.agents} --obstacles {spec.obstacles} --hears {spec.hears} "
        f"{pick}{'--leader' if spec.leader else '--no-leader'} --seed {spec.seed}{models}"
    )


def _sites(rng: np.random.Generator, reach: float) -> np.ndarray:
    """The sites within ``reach`` of the origin of a hexagonal lattice of pitch PITCH, rotated
    and shifted at random."""
    angle = rng.uniform(0.0, math.pi / 3.0)
    shift = rng.uniform(0.0, 1.0, size=2)
    c, s = math.cos(angle), math.sin(angle)
    e1 = PITCH * np.array([c, s])
    e2 = PITCH * np.array([0.5 * c - math.sqrt(3.0) / 2.0 * s, 0.5 * s + math.sqrt(3.0) / 2.0 * c])
    m = math.ceil(reach / PITCH * 2.0 / math.sqrt(3.0)) + 2
    i, j = np.meshgrid(np.arange(-m, m + 1), np.arange(-m, m + 1), indexing="ij")
    ij = np.stack([i.ravel(), j.ravel()], axis=1).astype(float) + shift
    pts = ij[:, :1] * e1 + ij[:, 1:] * e2
    keep: np.ndarray = pts[np.hypot(pts[:, 0], pts[:, 1]) <= reach]
    return keep


def _points(rng: np.random.Generator, count: int, R0: float) -> list[list[float]]:
    """``count`` points, pairwise at least SPACING apart and within R0 - r - EDGE of the
    origin: distinct lattice sites, each jittered by at most JITTER, rounded."""
    reach = R0 - RADIUS - EDGE - JITTER - 1e-3
    sites = _sites(rng, reach)
    # region_radius guarantees the sites (any rotation and shift): a cell of the lattice
    # lies wholly in the disc of radius reach - PITCH/sqrt(3) only if its site is in it
    assert len(sites) * FILL >= count, (len(sites), count)
    chosen = sites[rng.choice(len(sites), size=count, replace=False)]
    rho = JITTER * np.sqrt(rng.uniform(0.0, 1.0, size=count))
    theta = rng.uniform(0.0, 2.0 * math.pi, size=count)
    chosen = chosen + np.stack([rho * np.cos(theta), rho * np.sin(theta)], axis=1)
    return [[round(float(x), ROUND) + 0.0, round(float(y), ROUND) + 0.0] for x, y in chosen]


def _hearing(
    spec: GenSpec, rng: np.random.Generator, starts: list[list[float]]
) -> list[list[int] | str]:
    """Each agent's ``hears``, by index (agent id = index + 1): O(N K), whatever N."""
    n = spec.agents
    size = (n - 1) // 2 if spec.hears == "half" else spec.hears
    near: list[list[int]] = []
    if isinstance(size, int) and spec.pick == "nearest" and size > 0:
        near = _nearest(starts, size)
    out: list[list[int] | str] = []
    for i in range(1, n + 1):
        if spec.leader and i == 1:
            out.append([])
        elif spec.hears == "all":
            out.append("all")
        elif spec.hears == "ring":
            out.append(sorted({(i - 2) % n + 1, i % n + 1} - {i}))
        elif near:
            out.append(near[i - 1])
        elif isinstance(size, int) and spec.pick == "random":
            # K of the n - 1 others, ids 1..n without i (the t-th other is t + 1, or t + 2
            # from i on): Floyd's draw of K, not a shuffle of all N
            pick: list[int] = rng.choice(n - 1, size=size, replace=False).tolist()
            out.append(sorted(t + (1 if t + 1 < i else 2) for t in pick))
        else:
            out.append([])  # K = 0 nearest
    return out


def _nearest(starts: list[list[float]], k: int) -> list[list[int]]:
    """The ids of the ``k`` nearest other starts of each agent, sorted (a KD-tree: O(N log N)
    to build, O(k log N) an agent; the points are >= SPACING apart, so each agent's own start is
    the only one at distance 0)."""
    from scipy.spatial import cKDTree

    pts = np.asarray(starts, dtype=np.float64)
    _, idx = cKDTree(pts).query(pts, k=k + 1)
    out: list[list[int]] = []
    for a, row in enumerate(np.asarray(idx).reshape(len(pts), k + 1).tolist()):
        others = [j for j in row if j != a][:k]  # nearest first
        out.append(sorted(j + 1 for j in others))
    return out


def generate(spec: GenSpec) -> dict[str, Any]:
    """A random scenario for ``spec``, as a TOML-shaped document (see the module doc)."""
    rng = np.random.default_rng(spec.seed)
    n, m = spec.agents, spec.obstacles
    R0 = region_radius(n, m)
    pts = _points(rng, 2 * n + m, R0)
    starts, goals, centres = pts[:n], pts[n : 2 * n], pts[2 * n :]
    hears = _hearing(spec, rng, starts)
    agents: list[dict[str, Any]] = []
    times: list[float] = []
    for idx in range(n):
        lead = spec.leader and idx == 0
        k = K_LEADER if lead else K_FOLLOWER
        start, goal = starts[idx], goals[idx]
        times.append(convergence_time(math.dist(start, goal), k))
        # no heading: each agent starts facing its goal (AgentConfig.start_heading)
        agents.append(
            {
                "id": idx + 1,
                "role": "leader" if idx == 0 else "follower",
                "start": start,
                "goal": goal,
                "radius": RADIUS,
                "k": k,
                "lambda": LAMBDA,
                "proximity": True,
                "hears": hears[idx],
            }
        )
    doc: dict[str, Any] = {
        "run": {
            "name": run_name(spec),
            "seed": spec.seed,
            "dt": DT,
            "horizon": horizon_for(times),
            "goal_tolerance": GOAL_TOLERANCE,
            "stop_when_done": True,
        },
        "controller": {"delta": DELTA, "barrier": "log", "phi_dot": "finite_difference"},
        "region": {"center": [0.0, 0.0], "R0": R0},
    }
    if centres:
        doc["obstacles"] = [{"center": c, "radius": OBSTACLE_RADIUS} for c in centres]
    models = [spec.models[0]] * n
    if len(set(spec.models)) > 1:
        # a stream of its own: the rest of the scenario is the one-model scenario's
        pick = np.random.default_rng([spec.seed, 1]).integers(0, len(spec.models), size=n)
        models = [spec.models[m] for m in pick.tolist()]
        for a, model in zip(agents, models, strict=True):
            a["model"] = model
    elif spec.models[0] != "unicycle":
        doc["robot"] = {"model": spec.models[0]}
    if spec.models != ("unicycle",):
        # a robot slower than its gain asks takes longer: its straight-line time at its top
        # speed counts too (the unicycles' horizon is unchanged)
        slow = [
            math.dist(a["start"], a["goal"]) / Robot(model=model).top_speed
            for a, model in zip(agents, models, strict=True)
        ]
        doc["run"]["horizon"] = horizon_for([*times, *slow])
    doc["agents"] = agents
    doc["network"] = network_for(n)
    return doc


def render(spec: GenSpec, doc: dict[str, Any] | None = None) -> str:
    """The scenario file for ``spec``: a header naming the command, then the document
    (``doc``, when :func:`generate` has made it already)."""
    header = (
        f"# {command_for(spec)}\n"
        "# Made by fleet gen (fleet/gen.py): starts, goals and obstacles random in O, pairwise\n"
        f"# >= {SPACING:g} apart; the paper's gains; every agent starts facing its goal.\n"
    )
    return header + dumps_toml(generate(spec) if doc is None else doc)
