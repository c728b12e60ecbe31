"""The one command type: what a controller returns, what an agent sends, what the world applies
and what the record holds, in this one shape from end to end."""

from __future__ import annotations

import sys
from typing import Annotated, NamedTuple

import msgspec

#: a float that must be finite where it arrives from the wire (NaN and infinities fail)
Finite = Annotated[float, msgspec.Meta(ge=-sys.float_info.max, le=sys.float_info.max)]


class Command(NamedTuple):
    """One control update: eqs. (10)/(11) plus what the caller records.

    On the wire and in the record it is the array ``[u, omega, V, phi, status]``; the wire's
    ``Cmd`` refuses one that is not finite, the record keeps whatever was applied."""

    u: float
    omega: float
    V: float
    phi: float
    status: int


#: what an agent without a fresh command is given for a step (and recorded with)
STOP = Command(0.0, 0.0, 0.0, 0.0, 0)
