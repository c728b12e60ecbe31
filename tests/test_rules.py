"""The suite's own rules (tests/conftest.py), each shown on a small suite of its own that
pytest runs under them (``pytester``): the rule must stop what it is for, and let the rest by."""

from __future__ import annotations

from pathlib import Path

import pytest

RULES = (Path(__file__).resolve().parent / "conftest.py").read_text(encoding="utf-8")


def suite(pytester: pytest.Pytester, body: str, *, helper: str = "") -> pytest.Pytester:
    pytester.makeconftest(RULES)
    if helper:
        pytester.makepyfile(helpers=helper)
    pytester.makepyfile(test_it=body)
    pytester.syspathinsert()
    return pytester


def test_a_test_that_asserts_nothing_fails_collection(pytester: pytest.Pytester) -> None:
    suite(pytester, "def test_nothing():\n    x = 1 + 1\n")
    res = pytester.runpytest("-q")
    assert res.ret != 0
    res.stderr.fnmatch_lines(["*test_nothing: it asserts nothing*"])


def test_asserting_in_any_of_the_accepted_ways_collects(pytester: pytest.Pytester) -> None:
    helper = (
        "def assert_even(n):\n    assert n % 2 == 0\n\n"
        "def deeper(n):\n    check(n)\n\n"
        "def check(n):\n    if n < 0:\n        raise AssertionError(n)\n"
    )
    body = (
        "import pytest\nimport helpers\nfrom helpers import deeper\n\n"
        "def test_assert():\n    assert 1\n\n"
        "def test_raises():\n    with pytest.raises(ZeroDivisionError):\n        1 / 0\n\n"
        "def test_helper():\n    helpers.assert_even(2)\n\n"
        "def test_helper_two_deep():\n    deeper(3)\n\n"
        "@pytest.fixture\ndef checked():\n    yield 1\n    assert True\n\n"
        "def test_fixture_asserts(checked):\n    checked + 1\n"
    )
    res = suite(pytester, body, helper=helper).runpytest("-q")
    res.assert_outcomes(passed=5)


def test_a_project_function_that_raises_is_not_a_check(pytester: pytest.Pytester) -> None:
    # code under test raising on bad input proves nothing by itself: only the suite's helpers
    # count by what they contain
    body = "from fleet.core.config import load_scenario\n\ndef test_smoke():\n    load_scenario\n"
    res = suite(pytester, body).runpytest("-q")
    res.stderr.fnmatch_lines(["*test_smoke: it asserts nothing*"])


def test_a_loose_or_run_time_xfail_fails_collection(pytester: pytest.Pytester) -> None:
    body = (
        "import pytest\n\n"
        "@pytest.mark.xfail(reason='x')\ndef test_loose():\n    assert 0\n\n"
        "def test_runtime():\n    if True:\n        pytest.xfail('x')\n    assert 1\n\n"
        "@pytest.mark.xfail(strict=True, reason='x')\ndef test_strict():\n    assert 0\n"
    )
    res = suite(pytester, body).runpytest("-q")
    assert res.ret != 0
    res.stderr.fnmatch_lines(
        ["*test_loose: an xfail mark without strict=True*", "*test_runtime: pytest.xfail()*"]
    )
    assert "test_strict" not in res.stderr.str()


@pytest.mark.parametrize("ci", ["true", ""])
def test_a_skip_is_a_failure_on_ci_only(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch, ci: str
) -> None:
    monkeypatch.setenv("CI", ci)
    body = (
        "import pytest\n\n"
        "def test_skipped():\n    pytest.skip('no frobnicator here')\n    assert 1\n\n"
        "@pytest.mark.skipif(True, reason='no widget')\ndef test_marked():\n    assert 1\n\n"
        "@pytest.mark.xfail(strict=True, reason='known')\ndef test_known():\n    assert 0\n"
    )
    res = suite(pytester, body).runpytest("-q", "-rfs")
    if ci:
        # the skip in the test's body fails the test; a skip mark fails it at setup (an error)
        res.assert_outcomes(failed=1, errors=1, xfailed=1)
        res.stdout.fnmatch_lines(
            ["*skipped on CI*no widget*", "*skipped on CI*no frobnicator here*"]
        )
    else:
        res.assert_outcomes(skipped=2, xfailed=1)


def test_a_module_skipped_whole_is_a_failure_on_ci(
    pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("CI", "true")
    body = "import pytest\n\npytest.importorskip('nosuchmodule_xyz')\n\ndef test_x():\n    assert 1"
    res = suite(pytester, body).runpytest("-q")
    assert res.ret != 0
    res.stdout.fnmatch_lines(["*skipped on CI*nosuchmodule_xyz*"])
