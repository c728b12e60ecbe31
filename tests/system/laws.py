"""Control laws for the tests: importable as ``laws:Name`` with this folder on the path."""

from __future__ import annotations

from collections.abc import Sequence

from agent.law import LawSpec, Neighbour

#: RaisesLate raises from this sim time on
RAISE_AT = 1.0


class RaisesLate:
    """Drives straight at k (no avoidance) and raises at RAISE_AT: a user law's bug."""

    def __init__(self, spec: LawSpec) -> None:
        self.k = spec.params.k

    def step(
        self, t: float, x: float, y: float, theta: float, neighbours: Sequence[Neighbour]
    ) -> tuple[float, float]:
        if t >= RAISE_AT:
            raise ZeroDivisionError("a bug in the user's law")
        return self.k, 0.0


class NotALaw:
    """No step method."""

    def __init__(self, spec: LawSpec) -> None:
        pass


class RaisesAtBuild:
    def __init__(self, spec: LawSpec) -> None:
        raise RuntimeError("no config for me")

    def step(self) -> None:
        pass
