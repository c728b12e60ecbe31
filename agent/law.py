"""One interface for every control law, the paper's and a user's own.

A *law* is what computes an agent's (u, omega). It is a class, built once, before the run,
from what the agent knows then (a :class:`LawSpec`: its id, goal, gains, radius, the static
constraints, whom it hears and their radii, the time step) and called every step with the
time, its own pose and the neighbour positions it has, each with its age::

    class MyLaw:
        def __init__(self, spec: LawSpec) -> None: ...
        def step(self, t, x, y, theta, neighbours: Sequence[Neighbour]) -> Command | (u, omega)

``step`` returns a :class:`~fleet.core.control.Command` (u, omega and, for the record, V, phi
and a status) or just ``(u, omega)`` (the :class:`Law` protocol). The same class runs
unchanged in ``fleet sim``, in an agent process of ``fleet up`` and in sweeps.

A law may also offer a *batched* step over all the agents that run it (:data:`BATCH_METHOD`),
a classmethod (or staticmethod) called once a step by ``fleet sim``'s scalar engine in place
of every such agent's ``step``::

    @classmethod
    def step_many(cls, laws, t, x, y, theta, neighbours):
        # laws: the agents' built laws (config order); x, y, theta: numpy arrays, one entry
        # each; neighbours: one Sequence[Neighbour] each
        return commands  # one per agent: a Command or (u, omega) each, or an (n, 2) array

It must make the commands ``step`` would (an agent process of ``fleet up`` still calls
``step``, and a lockstep record equals ``fleet sim``'s only then). If it raises, every agent
of that call stops for good, as one whose ``step`` raised; a command that is not finite stops
its own agent.

``[controller] law`` (or one agent's ``law``) names it: ``"paper"`` (the default: the paper's
law, :class:`agent.lbf.PaperLaw`), ``"safe"`` and ``"cbf_qp"`` (:data:`BUILTIN_LAWS`),
``"package.module:Name"`` (installed, or a module of the current directory), or the name of
an entry point of the group ``fleet.controllers`` that an installed package declares.
:func:`load_law` is the one loader: a name and a spec in, the agent's law out. A law that
cannot be imported, is not such a class or cannot be built is bad input (:class:`LawError`)
naming the field. :class:`LawRunner` runs an agent's law every step: a law that raises during
a run stops that agent for good (u = omega = 0, status :data:`CONTROLLER_ERROR`, the bit the
record's ``controller_error`` event stands beside), and the run goes on.

(:mod:`agent.controller` keeps the names this interface had before, ``ControllerSpec``, for
laws written against them.)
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

from agent.lbf import PaperLaw, PaperParams
from fleet.core.control import Command
from fleet.core.errors import BadInputError
from fleet.core.robots import Robot

#: the paper's law (:class:`agent.lbf.PaperLaw`), the default
PAPER = "paper"
#: the other laws that come with fleet, by name: the paper's certified variant (the README's
#: "Laws beyond the paper") and the standard CBF-QP baseline, each imported on first use
BUILTIN_LAWS = {"safe": "agent.safe:SafeLaw", "cbf_qp": "agent.cbf_qp:CbfQpLaw"}
ENTRY_POINT_GROUP = "fleet.controllers"
#: the status bit of a command an agent is stopped with after its law raised (named as the
#: record's ``controller_error`` event that reports it)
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
class LawSpec:
    """What an agent knows before the run: all a law is built from."""

    id: int
    hears: tuple[int, ...]
    dt: float
    #: goal, k, lambda, radius, delta, the static circles (region, obstacles) and the radii
    #: of the agents heard: see :class:`agent.lbf.PaperParams`
    params: PaperParams
    #: the agents that may hear this one (their hearing lists name it): a neighbour heard that
    #: is not among them does not avoid this agent
    heard_by: tuple[int, ...] = ()
    #: the law's own options (``[controller.safe]`` for ``law = "safe"``; else empty)
    options: Mapping[str, bool | float] = field(default_factory=dict)
    #: the robot that carries out the law's commands (fleet/core/robots.py: its model and
    #: limits): the world applies them to whatever the law says
    robot: Robot = field(default_factory=Robot)


class Law(Protocol):
    """What computes (u, omega): built from a :class:`LawSpec`, called every step."""

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> Command | tuple[float, float]: ...


class LawError(BadInputError):
    """A law that cannot be loaded: bad input, naming the law."""


def law_class(law: str) -> type[Any]:
    """The class ``law`` names (for ``"paper"``, :class:`~agent.lbf.PaperLaw`, which is built
    from the spec's ``params``: :func:`load_law`). Raises :class:`LawError` saying why it
    cannot be used."""
    if law == PAPER:
        return PaperLaw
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


def law_models(law: str) -> tuple[str, ...]:
    """The robot models the law ``law`` drives: its class's ``MODELS`` (a law that declares
    none drives the paper's unicycle only). Raises :class:`LawError` as :func:`law_class`."""
    return tuple(getattr(law_class(law), "MODELS", ("unicycle",)))


def load_law(law: str, spec: LawSpec) -> Law:
    """The law ``law`` names, built for the agent ``spec`` describes: the one loader.
    Raises :class:`LawError` saying why it cannot be used."""
    cls = law_class(law)
    if cls is PaperLaw:
        return PaperLaw(spec.params)
    try:
        built: Law = cls(spec)
    except Exception as err:
        raise LawError(f"{law!r} could not be built: {type(err).__name__}: {err}") from None
    return built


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


#: the name of a law's batched step (the module's docstring)
BATCH_METHOD = "step_many"


def batched(law: Any) -> bool:
    """Does this built law's class offer a batched step?"""
    return callable(getattr(type(law), BATCH_METHOD, None))


def step_batch(
    runners: Sequence[LawRunner],
    t: float,
    poses: Sequence[Sequence[float]],
    nbrs: Sequence[dict[int, tuple[float, float]]],
    ages: Sequence[Sequence[int]],
) -> list[tuple[Command, str | None]]:
    """One batched step of ``runners`` (all of one law class, none failed): each agent's
    command and the error message at the step its law first failed (else None), as
    :meth:`LawRunner.step` gives them."""
    import numpy as np  # here, not at the top: an agent process never loads numpy (~12 MB)

    laws = [r._law for r in runners]
    cls = runners[0].law_class
    dt = runners[0].dt
    x = np.array([p[0] for p in poses], dtype=np.float64)
    y = np.array([p[1] for p in poses], dtype=np.float64)
    theta = np.array([p[2] for p in poses], dtype=np.float64)
    near = [neighbours_of(n, a, dt) for n, a in zip(nbrs, ages, strict=True)]
    try:
        out = list(getattr(cls, BATCH_METHOD)(laws, t, x, y, theta, near))
        if len(out) != len(laws):
            raise ValueError(f"{BATCH_METHOD} returned {len(out)} commands for {len(laws)} agents")
    except Exception as err:  # the law's own failure: these agents stop, the run goes on
        why = f"{type(err).__name__}: {err}"[:500]
        for r in runners:
            r.failed = why
        return [(FAILED, why)] * len(runners)
    res: list[tuple[Command, str | None]] = []
    for r, o in zip(runners, out, strict=True):
        try:
            res.append((as_command(o), None))
        except ValueError as err:
            r.failed = f"ValueError: {err}"[:500]
            res.append((FAILED, r.failed))
    return res


class LawRunner:
    """An agent's law as the sim and the agent process call it, every step: the paper's law
    given the positions by id (its own fast path, the same floats as ever), any other through
    the interface; a law that raises stops the agent for good."""

    def __init__(self, law: str, spec: LawSpec) -> None:
        self.law = law
        self.paper = law == PAPER
        self.dt = spec.dt
        self._law: Any = load_law(law, spec)
        self.failed: str | None = None
        #: the law offers a batched step (the scalar engine calls :func:`step_batch`)
        self.batched = not self.paper and batched(self._law)
        #: the built law's class (the agents of one class step in one batch)
        self.law_class: type = type(self._law)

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
                c: Command = self._law.step(t, x, y, theta, nbrs)
                return c, None
            out = self._law.step(t, x, y, theta, neighbours_of(nbrs, age_steps, self.dt))
            return as_command(out), None
        except Exception as err:  # the law's own failure: this agent stops, the run goes on
            self.failed = f"{type(err).__name__}: {err}"[:500]
            return FAILED, self.failed
