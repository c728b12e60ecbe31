"""What an agent process needs of its scenario, and nothing more: an :class:`AgentPlan`.

``fleet agent CONFIG --id N`` validates the whole scenario (pydantic) and makes the plan from it
with :func:`plan_for`. ``fleet up`` validates the scenario once, writes each agent's plan as a
JSON file, and starts the agent with ``python -m agent --plan FILE``, which decodes the plan
with msgspec and never loads the scenario's models: about 16 MB less per agent process and a
faster start, which counts at 100 agents on two cores.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import msgspec

from agent.lbf import PaperParams
from agent.params import paper_params
from fleet.core.errors import BadInputError
from fleet.core.robots import Robot

if TYPE_CHECKING:
    from fleet.core.config import Scenario

PLAN_VERSION = 1
Pos = Annotated[float, msgspec.Meta(gt=0.0)]


class AgentPlan(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """One agent's part of a validated scenario. :func:`plan_for` is its only maker."""

    version: int = PLAN_VERSION
    id: int
    run_name: str
    clock: str
    dt: Pos
    #: the run's last step (its horizon): no observation is for a later one
    last_step: int
    hears: list[int]
    #: the agents that may hear this one
    heard_by: list[int] = []
    #: the law's own options (agent/law.py LawSpec.options)
    options: dict[str, bool | float] = {}
    #: the law's parameters (LawSpec.params; the key is the plan file's)
    controller: PaperParams
    # the scenario's [network] values that an agent reads
    control_rate: Pos
    command_timeout: Pos
    neighbour_timeout: Pos
    stale_after: Pos
    ready_timeout: Pos
    lease_ms: int
    #: how long the agent waits for a world whose token went to come back
    rejoin_timeout: Pos
    #: lockstep: the steps this agent is frozen on purpose ([[faults]]), as (first, resume):
    #: after one, the world's next observation is for step ``resume``, not the next step
    freezes: list[tuple[int, int]] = []
    #: the name of the agent's law (agent/law.py)
    law: str = "paper"
    #: skewed clocks (Scenario.clocks): this agent's and its neighbours' (offset, drift_ppm)
    clocks: dict[int, tuple[float, float]] = {}
    #: the robot that carries out the commands (fleet/core/robots.py)
    robot: Robot = msgspec.field(default_factory=Robot)


def plan_for(sc: Scenario, agent_id: int) -> AgentPlan:
    """Agent ``agent_id``'s plan. Raises :class:`BadInputError` for an unknown id."""
    sc.agent(agent_id)
    net = sc.network
    from agent.params import law_name, law_runner, law_spec

    law_runner(sc, agent_id)  # the law loads and builds here, or this is bad input
    spec = law_spec(sc, agent_id)
    from fleet.core.faults import FaultSchedule

    freezes = [
        (f.start, f.end)
        for f in FaultSchedule.for_scenario(sc).faults
        if f.kind == "freeze" and f.agent == agent_id
    ]
    return AgentPlan(
        id=agent_id,
        run_name=sc.run.name,
        clock=net.clock,
        dt=sc.run.dt,
        last_step=sc.steps,
        hears=list(sc.hears(agent_id)),
        heard_by=list(spec.heard_by),
        options=dict(spec.options),
        controller=paper_params(sc, agent_id),
        control_rate=net.control_rate,
        command_timeout=net.command_timeout,
        neighbour_timeout=net.neighbour_timeout,
        stale_after=net.stale_after,
        ready_timeout=net.ready_timeout,
        lease_ms=net.lease_ms,
        rejoin_timeout=net.rejoin_timeout,
        freezes=freezes,
        law=law_name(sc, agent_id)[0],
        clocks=sc.clocks(agent_id),
        robot=sc.robot_of(agent_id),
    )


def write_plan(plan: AgentPlan, path: Path) -> None:
    path.write_bytes(msgspec.json.encode(plan))


def load_plan(path: str | Path) -> AgentPlan:
    """A plan file; a missing, unreadable or malformed one is bad input naming the file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise BadInputError(f"--plan: cannot read {str(p)!r}: {err.strerror}") from None
    try:
        plan = msgspec.json.decode(data, type=AgentPlan)
    except (msgspec.DecodeError, ValueError, TypeError) as err:
        raise BadInputError(f"--plan: {str(p)!r} is not an agent plan: {err}") from None
    if plan.version != PLAN_VERSION:
        raise BadInputError(
            f"--plan: {str(p)!r} is a version {plan.version} plan; this build reads "
            f"version {PLAN_VERSION}"
        )
    return plan
