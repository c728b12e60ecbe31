"""Build an agent's controller from a scenario: what it knows before the run starts."""

from __future__ import annotations

from typing import TYPE_CHECKING

from agent.lbf import AgentController, ControllerParams
from fleet.core.geometry import Circle

if TYPE_CHECKING:
    from fleet.core.config import Scenario


def controller_params(sc: Scenario, agent_id: int) -> ControllerParams:
    a = sc.agent(agent_id)
    static: list[Circle] = []
    if a.proximity:
        static.append((sc.region.center[0], sc.region.center[1], sc.region.R0 - a.radius, -1.0))
    for ob in sc.obstacles:
        static.append((ob.center[0], ob.center[1], a.radius + ob.radius, 1.0))
    return ControllerParams(
        goal=(a.goal[0], a.goal[1]),
        k=a.k,
        lam=a.lam,
        radius=a.radius,
        delta=sc.controller.delta,
        inverse=sc.controller.barrier == "inverse",
        phi_dot=sc.controller.phi_dot,
        hold_gradient=sc.controller.hold_gradient,
        static=tuple(static),
        neighbour_radius={j: sc.agent(j).radius for j in sc.hears(agent_id)},
    )


def controller_for(sc: Scenario, agent_id: int) -> AgentController:
    return AgentController(controller_params(sc, agent_id))
