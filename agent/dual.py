"""Forward-mode dual numbers, for exact directional derivatives of the LBF gradient.

``Dual(re, eps)`` carries a value and its derivative along one direction. The
LBF gradient in :mod:`agent.lbf` is written once for any number type; evaluated
on duals whose ``eps`` parts are the velocities, it yields ``d/dt grad v``
exactly, which the analytic phi-dot method needs (Hessian times velocity,
without forming the Hessian).
"""

from __future__ import annotations

import math
from typing import Union

Num = Union[float, "Dual"]


class Dual:
    __slots__ = ("eps", "re")

    def __init__(self, re: float, eps: float = 0.0) -> None:
        self.re = re
        self.eps = eps

    def __repr__(self) -> str:
        return f"Dual({self.re!r}, {self.eps!r})"

    def __float__(self) -> float:
        return self.re

    def __add__(self, o: Num) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.re + o.re, self.eps + o.eps)
        return Dual(self.re + o, self.eps)

    __radd__ = __add__

    def __sub__(self, o: Num) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.re - o.re, self.eps - o.eps)
        return Dual(self.re - o, self.eps)

    def __rsub__(self, o: float) -> Dual:
        return Dual(o - self.re, -self.eps)

    def __neg__(self) -> Dual:
        return Dual(-self.re, -self.eps)

    def __mul__(self, o: Num) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.re * o.re, self.re * o.eps + self.eps * o.re)
        return Dual(self.re * o, self.eps * o)

    __rmul__ = __mul__

    def __truediv__(self, o: Num) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.re / o.re, (self.eps * o.re - self.re * o.eps) / (o.re * o.re))
        return Dual(self.re / o, self.eps / o)

    def __rtruediv__(self, o: float) -> Dual:
        return Dual(o / self.re, -o * self.eps / (self.re * self.re))

    def __pow__(self, p: float) -> Dual:
        if p == 0.0:
            return Dual(1.0, 0.0)
        if self.re == 0.0:
            # d/dx x^p at 0 is 0 for p > 1, undefined below; the LBF only uses p >= 0 here
            return Dual(0.0, 0.0 if p > 1.0 else (self.eps if p == 1.0 else 0.0))
        val = self.re**p
        return Dual(val, p * val / self.re * self.eps)

    def __lt__(self, o: Num) -> bool:
        return self.re < float(o)

    def __le__(self, o: Num) -> bool:
        return self.re <= float(o)

    def __gt__(self, o: Num) -> bool:
        return self.re > float(o)

    def __ge__(self, o: Num) -> bool:
        return self.re >= float(o)


def dlog(x: Num) -> Num:
    """Natural log for floats and duals."""
    if isinstance(x, Dual):
        return Dual(math.log(x.re), x.eps / x.re)
    return math.log(x)
