"""An agent's law from a scenario: its parameters, its spec and the law it runs, as the agent
knows them before the run starts."""

from __future__ import annotations

from typing import TYPE_CHECKING

from agent.law import LawError, LawRunner, LawSpec, law_models
from agent.lbf import PaperParams
from fleet.core.geometry import Circle

if TYPE_CHECKING:
    from fleet.core.config import Scenario


def paper_params(sc: Scenario, agent_id: int) -> PaperParams:
    a = sc.agent(agent_id)
    static: list[Circle] = []
    if a.proximity:
        static.append((sc.region.center[0], sc.region.center[1], sc.region.R0 - a.radius, -1.0))
    for ob in sc.obstacles:
        static.append((ob.center[0], ob.center[1], a.radius + ob.radius, 1.0))
    return PaperParams(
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


def law_name(sc: Scenario, agent_id: int) -> tuple[str, str]:
    """The name of the law agent ``agent_id`` runs, and the field that says so."""
    n = sc.index_of(agent_id)
    own = sc.agents[n].law
    return (own, f"agents[{n}].law") if own is not None else (sc.controller.law, "controller.law")


def law_spec(sc: Scenario, agent_id: int) -> LawSpec:
    law = law_name(sc, agent_id)[0]
    return LawSpec(
        id=agent_id,
        hears=tuple(sc.hears(agent_id)),
        dt=sc.run.dt,
        params=paper_params(sc, agent_id),
        heard_by=sc.heard_by(agent_id),
        options=sc.controller.safe.model_dump() if law == "safe" else {},
        robot=sc.robot_of(agent_id),
    )


def law_runner(sc: Scenario, agent_id: int) -> LawRunner:
    """Agent ``agent_id``'s law, ready to run. A law that cannot be loaded or built is a
    :class:`~fleet.core.errors.ConfigError` naming its field (exit 2)."""
    from fleet.core.errors import ConfigError

    law, where = law_name(sc, agent_id)
    try:
        models = law_models(law)
        model = sc.robot_of(agent_id).model
        if model not in models:
            n = sc.ids.index(agent_id)
            raise ConfigError(
                [
                    (
                        f"agents[{n}].model",
                        f"{model!r}: law {law!r} ({where}) drives {', '.join(models)}, not {model}",
                    )
                ]
            )
        return LawRunner(law, law_spec(sc, agent_id))
    except LawError as err:
        raise ConfigError([(where, f"{law!r}: {err}")]) from None


def check_laws(sc: Scenario) -> None:
    """Every agent's law loads and builds (ConfigError naming the field otherwise)."""
    for i in sc.ids:
        law_runner(sc, i)
