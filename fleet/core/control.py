"""The one command type: what a controller returns, what an agent sends, what the world applies
and what the record holds, in this one shape from end to end."""

from __future__ import annotations

from typing import NamedTuple


class Command(NamedTuple):
    """One control update: eqs. (10)/(11) plus what the caller records."""

    u: float
    omega: float
    V: float
    phi: float
    status: int
