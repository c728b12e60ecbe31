"""Rules every test of the suite is held to, checked by pytest itself.

* **A test asserts.** At collection, a test function whose body (or a fixture it uses) neither
  asserts, raises, calls ``pytest.raises``/``warns``/``fail``, nor calls a helper that does
  (followed through the module's names, a few calls deep) is an error: a test that cannot fail
  hides what it was written to show.
* **No loose expected failures.** An ``xfail`` mark without ``strict=True``, or a call to
  ``pytest.xfail`` at run time, is an error at collection: an expected failure that may pass,
  or that a test decides on by itself, can hide any regression that looks like it.
* **The system tests one at a time.** Under pytest-xdist they form one ``xdist_group``, so
  that two multi-process runs never compete with each other for the machine (the Docker test,
  its own group, runs beside them).
* **No silent skips on CI.** With ``CI`` set (``.ci/run`` sets it), a skipped test is a
  failure that gives the skip's reason: CI's machine has every package of the ``[test]`` extra
  and every tool ``.ci/run`` installs, so a skip there means something is broken. Outside CI a
  skip is fine and says why (``pytest -ra`` lists them).
"""

from __future__ import annotations

import ast
import functools
import inspect
import os
import sys
import textwrap
from collections.abc import Callable, Iterator
from types import FunctionType, ModuleType
from typing import Any

import pytest

#: the suite's shared helper modules (nodehelp) import from here
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
#: tests/test_rules.py runs small suites under these rules (pytester); nodehelp's fixtures
#: (``launches``) are everyone's
pytest_plugins = ["pytester", "nodehelp"]

#: pytest's own calls that are checks
_PYTEST_CHECKS = {"raises", "warns", "fail", "deprecated_call"}
#: methods that check wherever they are called (pytester's output matchers)
_CHECK_METHODS = {"fnmatch_lines", "re_match_lines", "no_fnmatch_line", "no_re_match_line"}
#: how many helper calls deep a check is looked for
_DEPTH = 4
#: the suite's own code: only helpers defined here count as checks by what they contain (a
#: function of the project under test that raises on bad input is not a test's check)
TESTS = os.path.dirname(os.path.abspath(__file__))


def on_ci() -> bool:
    """Is this a CI run (``CI`` set to anything but empty, 0 or false)?"""
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def _source_tree(fn: Callable[..., Any]) -> ast.AST | None:
    try:
        src = inspect.getsource(fn)
    except (OSError, TypeError):
        return None
    try:
        return ast.parse(textwrap.dedent(src))
    except SyntaxError:
        return None


def _resolve(node: ast.expr, scope: dict[str, Any]) -> Any:
    """The object a call's function expression names, where it can be found statically."""
    if isinstance(node, ast.Name):
        return scope.get(node.id, getattr(__builtins__, node.id, None))
    if isinstance(node, ast.Attribute):
        base = _resolve(node.value, scope)
        if base is None:
            return None
        try:
            return inspect.getattr_static(base, node.attr)
        except AttributeError:
            return None
    return None


def _callable_of(obj: Any) -> Callable[..., Any] | None:
    if isinstance(obj, staticmethod | classmethod):
        obj = obj.__func__
    if isinstance(obj, functools.partial):
        obj = obj.func
    if isinstance(obj, type):
        return None  # building an object is not a check
    obj = inspect.unwrap(obj) if callable(obj) else obj
    if not isinstance(obj, FunctionType):
        return None
    try:
        where = os.path.abspath(inspect.getsourcefile(obj) or "")
    except TypeError:
        return None
    return obj if where.startswith(TESTS + os.sep) else None


def _inner(fn: Any) -> Any:
    """The test's own function under decorators (hypothesis keeps it as ``inner_test``)."""
    hyp = getattr(fn, "hypothesis", None)
    if hyp is not None and getattr(hyp, "inner_test", None) is not None:
        fn = hyp.inner_test
    return inspect.unwrap(fn)


@functools.cache
def _checks(fn: Callable[..., Any], depth: int = _DEPTH) -> bool:
    """Does ``fn`` assert, raise, or call pytest's checks or a helper that does?"""
    tree = _source_tree(fn)
    if tree is None:
        return False
    scope: dict[str, Any] = dict(getattr(fn, "__globals__", {}))
    closure = getattr(fn, "__closure__", None) or ()
    for name, cell in zip(fn.__code__.co_freevars, closure, strict=False):
        try:
            scope[name] = cell.cell_contents
        except ValueError:
            continue
    # functions defined inside the test are checked as its own body
    for node in ast.walk(tree):
        if isinstance(node, ast.Assert | ast.Raise):
            return True
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        if name.startswith(("assert", "_assert")) or name in _CHECK_METHODS:
            return True
        if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name):
            mod = scope.get(f.value.id)
            if isinstance(mod, ModuleType) and mod.__name__ == "pytest" and name in _PYTEST_CHECKS:
                return True
        if depth > 0:
            target = _callable_of(_resolve(f, scope))
            if target is not None and target is not fn and _checks(target, depth - 1):
                return True
    return False


def _fixture_functions(item: pytest.Function) -> Iterator[Callable[..., Any]]:
    info = getattr(item, "_fixtureinfo", None)
    if info is None:
        return
    for name in info.names_closure:
        for fdef in info.name2fixturedefs.get(name, ()):
            func = getattr(fdef, "func", None)
            if func is not None and getattr(func, "__module__", "").split(".")[0] != "_pytest":
                yield _inner(func)


def _xfail_calls(fn: Callable[..., Any]) -> bool:
    tree = _source_tree(fn)
    if tree is None:
        return False
    return any(
        isinstance(n, ast.Call)
        and isinstance(n.func, ast.Attribute)
        and n.func.attr == "xfail"
        and isinstance(n.func.value, ast.Name)
        and n.func.value.id == "pytest"
        for n in ast.walk(tree)
    )


def problems_of(item: pytest.Item) -> list[str]:
    """What breaks the suite's rules in this test (empty: nothing)."""
    if not isinstance(item, pytest.Function):
        return []
    out = []
    fn = _inner(item.obj)
    for mark in item.iter_markers("xfail"):
        if mark.kwargs.get("strict") is not True:
            out.append("an xfail mark without strict=True")
    if _xfail_calls(fn):
        out.append("pytest.xfail() called at run time (mark it xfail(strict=True), or fix it)")
    if not (_checks(fn) or any(_checks(f) for f in _fixture_functions(item))):
        out.append(
            "it asserts nothing: no assert, no raise, no pytest.raises/warns/fail, and no "
            "helper it calls does"
        )
    return out


#: the multi-process system tests: with pytest-xdist (``-n 2 --dist loadgroup``, the README's
#: test command) they run one after another on one worker, never two at once, while the other
#: workers take the rest; each runs beside at most one busy worker (their second pass in
#: .ci/run, beside two CPU hogs, asks more of them). The Docker test (minutes of image build,
#: its roles in containers) is a group of its own, so that it runs beside them, not after.
SYSTEM = os.path.join(TESTS, "system")
SYSTEM_GROUP = "system"
DOCKER = os.path.join(SYSTEM, "test_docker.py")
DOCKER_GROUP = "docker"


def pytest_collection_modifyitems(
    session: pytest.Session, config: pytest.Config, items: list[pytest.Item]
) -> None:
    bad = []
    for item in items:
        if str(item.path) == DOCKER:
            item.add_marker(pytest.mark.xdist_group(DOCKER_GROUP))
        elif str(item.path).startswith(SYSTEM + os.sep):
            item.add_marker(pytest.mark.xdist_group(SYSTEM_GROUP))
        for why in problems_of(item):
            bad.append(f"{item.nodeid}: {why}")
    if bad:
        raise pytest.UsageError("tests that break the suite's rules:\n  " + "\n  ".join(bad))


def _ci_failure(reason: str) -> str:
    return (
        f"skipped on CI, which must run every test: {reason}\n"
        "(CI has the [test] extra and every tool .ci/run installs; outside CI, with CI unset, "
        "this would be a skip)"
    )


def _reason(report: pytest.TestReport | pytest.CollectReport) -> str:
    lr = report.longrepr
    return str(lr[2]) if isinstance(lr, tuple) and len(lr) == 3 else str(lr)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    report: pytest.TestReport = outcome.get_result()
    if on_ci() and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        report.longrepr = _ci_failure(_reason(report))


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector) -> Iterator[None]:
    """A whole module skipped (``pytest.importorskip`` at its top) is a failure on CI too."""
    outcome = yield
    report: pytest.CollectReport = outcome.get_result()
    if on_ci() and report.skipped:
        report.outcome = "failed"
        report.longrepr = _ci_failure(_reason(report))
