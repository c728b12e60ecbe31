"""The scenario's ``[[faults]]`` as a schedule of steps, with no I/O.

A fault at sim time ``at`` starts at step ``round(at / dt)`` (halves round up) and one with a
``duration`` lasts ``max(1, round(duration / dt))`` steps: it is on at steps
``[start, start + n)``. The world, ``fleet sim``, the launcher and the monitor all read this
one schedule, so they agree on the step of every fault.

What each kind does while it is on (the emulated robot's radio is software in its process, so a
killed or frozen agent neither sends nor receives):

  kill       from its step on, for good: the agent's process is SIGKILLed; the world stops it
             (u = omega = 0) and its radio is off.
  freeze     the process is SIGSTOPped, then SIGCONTed: no observation reaches it and no
             command comes from it (it is stopped), and its radio is off; then it goes on.
  blackout   the agent's radio is off: nothing it sends or would receive goes through.
  partition  no message crosses between different groups (an agent in no group is unaffected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fleet.core.config import Scenario

#: process faults, carried out with signals by ``fleet up``
PROCESS_KINDS = ("kill", "freeze")


def to_steps(seconds: float, dt: float) -> int:
    """A time as a whole number of steps: the nearest, halves up."""
    return math.floor(seconds / dt + 0.5)


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: ``index`` is its place in ``[[faults]]``."""

    index: int
    kind: str
    start: int
    end: int  # the first step it is off again (kill: never, a step past any run)
    agent: int | None
    groups: tuple[frozenset[int], ...]

    def on(self, k: int) -> bool:
        """Is it on at step k? (A kill's end is past any step of the run.)"""
        return self.start <= k < self.end

    @property
    def agents(self) -> list[int]:
        """The agents it strikes: its agent, or every agent of a partition's groups."""
        if self.agent is not None:
            return [self.agent]
        return sorted(a for g in self.groups for a in g)

    def describe(self) -> str:
        if self.kind == "partition":
            return "partition " + " | ".join(
                ",".join(str(a) for a in sorted(g)) for g in self.groups
            )
        return f"{self.kind} agent {self.agent}"

    def cuts(self, i: int, j: int) -> bool:
        """Does this fault, while on, stop a message between agents i and j? (A killed,
        frozen or blacked-out agent neither sends nor receives.)"""
        if self.kind == "partition":
            gi = next((n for n, g in enumerate(self.groups) if i in g), None)
            gj = next((n for n, g in enumerate(self.groups) if j in g), None)
            return gi is not None and gj is not None and gi != gj
        return i == self.agent or j == self.agent


@dataclass(frozen=True)
class Action:
    """What a process fault asks of ``fleet up`` at a step: ``kill``, ``stop`` or ``cont``."""

    fault: int
    action: str
    agent: int


class FaultSchedule:
    """Every fault of a scenario by step: which agents are dead, frozen or off the air, which
    links are cut, and what the launcher must do."""

    def __init__(self, faults: list[Fault]) -> None:
        self.faults = faults
        self._changes = sorted({f.start for f in faults} | {f.end for f in faults})

    @classmethod
    def for_scenario(cls, sc: Scenario) -> FaultSchedule:
        dt = sc.run.dt
        out: list[Fault] = []
        never = sc.steps + 2
        for n, f in enumerate(sc.faults):
            start = to_steps(f.at, dt)
            end = never if f.duration is None else start + max(1, to_steps(f.duration, dt))
            groups = tuple(frozenset(g) for g in f.groups or ())
            out.append(Fault(n, f.kind, start, end, f.agent, groups))
        return cls(out)

    def __bool__(self) -> bool:
        return bool(self.faults)

    def change_steps(self) -> list[int]:
        """The steps at which a fault starts or ends, in order."""
        return self._changes

    def changes_at(self, k: int) -> bool:
        """Does any fault start or end at step k?"""
        return k in self._changes

    def dead(self, k: int) -> set[int]:
        """Agents killed at or before step k."""
        return {
            f.agent
            for f in self.faults
            if f.kind == "kill" and f.start <= k and f.agent is not None
        }

    def frozen(self, k: int) -> set[int]:
        return {
            f.agent for f in self.faults if f.kind == "freeze" and f.on(k) and f.agent is not None
        }

    def silent(self, k: int) -> set[int]:
        """Agents whose radio is off at step k: killed, frozen or blacked out."""
        return {f.agent for f in self.faults if f.agent is not None and f.on(k)}

    def cut(self, k: int, i: int, j: int) -> Fault | None:
        """The fault that stops a message from j to i at step k (None: it may go)."""
        return next((f for f in self.faults if f.on(k) and f.cuts(i, j)), None)

    def actions(self, k: int) -> list[Action]:
        """The signals ``fleet up`` sends at step k, in fault order."""
        out: list[Action] = []
        for f in self.faults:
            if f.agent is None:
                continue
            if f.kind == "kill" and f.start == k:
                out.append(Action(f.index, "kill", f.agent))
            elif f.kind == "freeze":
                if f.start == k:
                    out.append(Action(f.index, "stop", f.agent))
                elif f.end == k:
                    out.append(Action(f.index, "cont", f.agent))
        return out

    def starting(self, k: int) -> list[Fault]:
        return [f for f in self.faults if f.start == k]

    def ending(self, k: int) -> list[Fault]:
        return [f for f in self.faults if f.kind != "kill" and f.end == k]
