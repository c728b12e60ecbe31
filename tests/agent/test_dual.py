"""Forward-mode dual numbers (agent.dual): every operation's derivative against a central
finite difference of the same expression on plain floats."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent.dual import Dual, dlog

SETTINGS = settings(max_examples=100, derandomize=True, deadline=None, database=None)

moderate = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False, allow_infinity=False)
positive = st.floats(min_value=0.05, max_value=20.0, allow_nan=False, allow_infinity=False)
away_from_zero = moderate.filter(lambda v: abs(v) > 0.05)


def central_difference(f: Callable[[float], float], t: float, h: float = 1e-6) -> float:
    return (f(t + h) - f(t - h)) / (2.0 * h)


def dual_derivative(f: Callable[[Any], Any], t: float) -> tuple[float, float]:
    """(f(t), f'(t)) from one evaluation on Dual(t, 1)."""
    out = f(Dual(t, 1.0))
    assert isinstance(out, Dual)
    return out.re, out.eps


def check(f: Callable[[Any], Any], t: float, rel: float = 1e-6, abs_: float = 1e-7) -> None:
    re, eps = dual_derivative(f, t)
    assert re == pytest.approx(f(t), rel=1e-12, abs=1e-12)
    assert eps == pytest.approx(central_difference(f, t), rel=rel, abs=abs_)


# --- single operations, Dual with float and Dual with Dual ------------------------------------


@SETTINGS
@given(a=moderate, b=moderate, c=moderate, t=moderate)
def test_add_sub_neg(a: float, b: float, c: float, t: float) -> None:
    check(lambda s: (a * s + b) + c, t)  # Dual + float
    check(lambda s: c + (a * s + b), t)  # float + Dual
    check(lambda s: (a * s + b) - c, t)  # Dual - float
    check(lambda s: c - (a * s + b), t)  # float - Dual
    check(lambda s: -(a * s + b), t)
    check(lambda s: (a * s + b) + (c * s - a), t)  # Dual + Dual
    check(lambda s: (a * s + b) - (c * s - a), t)  # Dual - Dual


@SETTINGS
@given(a=moderate, b=moderate, c=moderate, t=moderate)
def test_mul(a: float, b: float, c: float, t: float) -> None:
    check(lambda s: (a * s + b) * c, t)
    check(lambda s: c * (a * s + b), t)
    check(lambda s: (a * s + b) * (c * s + a), t, abs_=1e-6)
    check(lambda s: s * s * s, t, abs_=1e-5)


@SETTINGS
@given(a=moderate, b=moderate, t=moderate)
def test_div(a: float, b: float, t: float) -> None:
    # denominators kept away from zero: s*s + 1 >= 1
    check(lambda s: (a * s + b) / 3.0, t)
    check(lambda s: (a * s + b) / (s * s + 1.0), t)
    check(lambda s: a / (s * s + 1.0), t)  # float / Dual
    check(lambda s: 1.0 / (s * s + 0.5 + abs(b)), t)


@SETTINGS
@given(t=positive, p=st.floats(min_value=-3.0, max_value=4.0))
def test_pow(t: float, p: float) -> None:
    check(lambda s: s**p, t, rel=1e-5, abs_=1e-6)
    check(lambda s: (s * s + 1.0) ** p, t, rel=1e-5, abs_=1e-5)


def test_pow_special_cases() -> None:
    # p == 0: the constant 1
    z = Dual(2.5, 7.0) ** 0.0
    assert (z.re, z.eps) == (1.0, 0.0)
    # at re == 0: x^2 has derivative 0, x^1 has derivative eps
    sq = Dual(0.0, 3.0) ** 2.0
    assert (sq.re, sq.eps) == (0.0, 0.0)
    one = Dual(0.0, 3.0) ** 1.0
    assert (one.re, one.eps) == (0.0, 3.0)
    # derivative of x^p at 0 for p > 1 is the limit of p x^(p-1) = 0
    f = Dual(0.0, 1.0) ** 1.5
    assert f.re == 0.0
    assert f.eps == pytest.approx(central_difference(lambda s: abs(s) ** 1.5, 0.0, 1e-8), abs=1e-3)


@SETTINGS
@given(t=positive, a=st.floats(min_value=0.1, max_value=5.0))
def test_dlog(t: float, a: float) -> None:
    check(lambda s: dlog(s), t)
    check(lambda s: dlog(a * s * s + 1.0), t)
    check(lambda s: dlog(s / (s + a)), t)
    # on floats dlog is the plain log
    assert dlog(t) == math.log(t)
    assert isinstance(dlog(t), float)


@SETTINGS
@given(a=moderate, b=moderate)
def test_comparisons_use_the_value(a: float, b: float) -> None:
    da, db = Dual(a, 123.0), Dual(b, -55.0)
    assert (da < db) == (a < b)
    assert (da <= db) == (a <= b)
    assert (da > db) == (a > b)
    assert (da >= db) == (a >= b)
    assert (da < b) == (a < b)
    assert (da >= b) == (a >= b)
    assert float(da) == a


@SETTINGS
@given(t=st.floats(min_value=0.2, max_value=5.0), a=st.floats(min_value=0.5, max_value=3.0))
def test_composite_expression(t: float, a: float) -> None:
    """A barrier-like expression mixing every operation, as the LBF code does."""

    def f(s: Any) -> Any:
        c = (s - a) * (s - a) + 1.0  # > 0
        rho = -dlog(c / (a * a + 1.0)) - (2.0 * a / (a * a + 1.0)) * (s - 0.0)
        return (rho * rho + 1.0) ** 1.5 / (1.0 + c) - 1.0 / c

    check(f, t, rel=1e-5, abs_=1e-6)


def test_eps_default_and_repr() -> None:
    d = Dual(1.5)
    assert d.eps == 0.0
    assert "1.5" in repr(d)
    # a constant dual has zero derivative through any expression
    out = dlog((d * d + 2.0) / (d - 0.5)) ** 2.0
    assert isinstance(out, Dual)
    assert out.eps == 0.0
