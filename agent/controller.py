"""One interface for every control law, the paper's and a user's own.

A law is a class. It is built once, before the run, from what the agent knows then (a
:class:`ControllerSpec`: its id, goal, gains, radius, the static constraints, whom it hears
and their radii, the time step) and called every step with the time, its own pose and the
neighbour positions it has, each with its age::

    class MyLaw:
        def __init__(self, spec: ControllerSpec) -> None: ...
        def step(self, t, x, y, theta, neighbours: Sequence[Neighbour]) -> Command | (u, omega)

``step`` returns a :class:`~fleet.core.control.Command` (u, omega and, for the record, V, phi
and a status) or just ``(u, omega)``. The same class runs unchanged in ``fleet sim``, in an
agent process of ``fleet up`` and in sweeps.

``[controller] law`` (or one agent's ``law``) names it: ``"paper"`` (the default: the paper's
law, :class:`agent.lbf.AgentController`), ``"package.module:Name"`` (installed, or a module of
the current directory), or the name of an entry
point of the group ``fleet.controllers`` that an installed package declares. A law that cannot
be imported, or is not such a class, is bad input naming the field. A law that raises during a
run stops that agent for good (u = omega = 0, status :data:`CONTROLLER_ERROR`), and the record
gets a ``controller_error`` event with the message: the run goes on.
"""

from __future__ import annotations

import importlib
import inspect
import math
import os
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from agent.lbf import AgentController, ControllerParams
from fleet.core.control import Command
from fleet.core.errors import BadInputError

PAPER = "paper"
#: the laws that come with fleet, by name: the paper's, its certified variant (section 2 of
#: docs/laws.md) and the standard CBF-QP baseline, each a module imported on first use
BUILTIN_LAWS = {"safe": "agent.safe:Safe", "cbf_qp": "agent.cbf_qp:CbfQp"}
ENTRY_POINT_GROUP = "fleet.controllers"
#: the status bit of a command an agent is stopped with after its law raised
CONTROLLER_ERROR = 64
#: the command of such an agent, every step from then on
FAILED = Command(0.0, 0.0, 0.0, 0.0, CONTROLLER_ERROR)


class Neighbour(NamedTuple):
    """A neighbour's newest position the agent has, and how old it is (s of sim time)."""

    id: int
    x: float
    y: float
    age: float


@dataclass(frozen=True)
class ControllerSpec:
    """What an agent knows before the run: all a law is built from."""

    id: int
    hears: tuple[int, ...]
    dt: float
    #: goal, k, lambda, radius, delta, the static circles (region, obstacles) and the radii
    #: of the agents heard: see :class:`agent.lbf.ControllerParams`
    params: ControllerParams
    #: the agents that may hear this one (their hearing lists name it): a neighbour heard that
    #: is not among them does not avoid this agent
    heard_by: tuple[int, ...] = ()
    #: the law's own options (``[controller.safe]`` for ``law = "safe"``; else empty)
    options: Mapping[str, bool | float] = field(default_factory=dict)


class Controller(Protocol):
    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command | tuple[float, float]: ...


class Paper:
    """The paper's law behind the interface (:class:`agent.lbf.AgentController`)."""

    def __init__(self, spec: ControllerSpec) -> None:
        self.ctl = AgentController(spec.params)

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command:
        return self.ctl.step(t, x, y, theta, {n.id: (n.x, n.y) for n in neighbours})


class LawError(BadInputError):
    """A law that cannot be loaded: bad input, naming the law."""


def load_law(law: str) -> type[Any]:
    """The class ``law`` names. Raises :class:`LawError` saying why it cannot be used."""
    if law == PAPER:
        return Paper
    builtin = BUILTIN_LAWS.get(law)
    if builtin is not None:
        module, _, name = builtin.partition(":")
        builtin_cls: type[Any] = getattr(importlib.import_module(module), name)
        return builtin_cls
    if ":" in law:
        module, _, name = law.partition(":")
        if os.getcwd() not in sys.path and "" not in sys.path:
            sys.path.append(os.getcwd())  # as uvicorn does: a module of the current directory
        try:
            mod = importlib.import_module(module)
        except Exception as err:  # any import failure of user code is the user's to read
            why = f"{type(err).__name__}: {err}"
            raise LawError(f"cannot import module {module!r}: {why}") from None
        cls = getattr(mod, name, None)
        if cls is None:
            raise LawError(f"module {module!r} has no {name!r}")
    else:
        from importlib.metadata import entry_points

        found = [ep for ep in entry_points(group=ENTRY_POINT_GROUP) if ep.name == law]
        if not found:
            known = sorted({ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})
            names = ", ".join(map(repr, (PAPER, *BUILTIN_LAWS)))
            raise LawError(
                f"unknown law {law!r}: expected one of {names}, 'package.module:Name', or an "
                f"entry point of {ENTRY_POINT_GROUP!r} (installed: {', '.join(known) or 'none'})"
            )
        try:
            cls = found[0].load()
        except Exception as err:
            why = f"{type(err).__name__}: {err}"
            raise LawError(f"cannot load entry point {law!r}: {why}") from None
    if not inspect.isclass(cls) or not callable(getattr(cls, "step", None)):
        raise LawError(f"{law!r} is not a controller class (a class with a step method)")
    return cls


def make_controller(law: str, spec: ControllerSpec) -> Any:
    """An instance of ``law`` for ``spec``. Raises :class:`LawError`."""
    cls = load_law(law)
    try:
        return cls(spec)
    except Exception as err:
        raise LawError(f"{law!r} could not be built: {type(err).__name__}: {err}") from None


def as_command(out: Any) -> Command:
    """A law's output as a Command: a Command, or (u, omega) (V, phi and status 0). Raises
    ValueError for anything else, or for a u or omega that is not a finite number."""
    if isinstance(out, Command):
        c = out
    else:
        try:
            u, omega = out
        except (TypeError, ValueError):
            raise ValueError(f"step returned {out!r}, not a Command or (u, omega)") from None
        c = Command(float(u), float(omega), 0.0, 0.0, 0)
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in c[:4]):
        raise ValueError(f"step returned a command that is not finite: {tuple(c)}")
    return c


def neighbours_of(
    nbrs: dict[int, tuple[float, float]], age_steps: Sequence[int], dt: float
) -> list[Neighbour]:
    """The memory's usable positions (hearing order) with their ages in seconds."""
    return [
        Neighbour(j, p[0], p[1], a * dt) for (j, p), a in zip(nbrs.items(), age_steps, strict=True)
    ]


class Driver:
    """An agent's law as the sim and the agent process call it, every step: the paper's law on
    its own fast path (the same floats as ever), any other through the interface; a law that
    raises stops the agent for good."""

    def __init__(self, law: str, spec: ControllerSpec) -> None:
        self.law = law
        self.paper = law == PAPER
        self.dt = spec.dt
        self._ctl: Any = AgentController(spec.params) if self.paper else make_controller(law, spec)
        self.failed: str | None = None

    def step(
        self,
        t: float,
        x: float,
        y: float,
        theta: float,
        nbrs: dict[int, tuple[float, float]],
        age_steps: Sequence[int],
    ) -> tuple[Command, str | None]:
        """The command, and the error message at the step the law first raised (else None)."""
        if self.failed is not None:
            return FAILED, None
        try:
            if self.paper:
                c: Command = self._ctl.step(t, x, y, theta, nbrs)
                return c, None
            out = self._ctl.step(t, x, y, theta, neighbours_of(nbrs, age_steps, self.dt))
            return as_command(out), None
        except Exception as err:  # the law's own failure: this agent stops, the run goes on
            self.failed = f"{type(err).__name__}: {err}"[:500]
            return FAILED, self.failed
