"""bench/law_cost.py runs, with tiny sizes, and prints its table (no timing is checked)."""

from __future__ import annotations

import re

import pytest

from bench import law_cost

TINY = ["--reps", "1", "--calls", "3", "--sizes", "1", "4", "--clock", "wall"]
ROW = re.compile(r"^  (\S+)\s+(\d+\.\d\d)\s+(\d+\.\d\d)\s+(\d+\.\d\d|nan)\s+(\d+)$")


def tables(out: str) -> dict[str, dict[str, tuple[float, int]]]:
    """Each table's heading, and its rows: law -> (us per call, status)."""
    found: dict[str, dict[str, tuple[float, int]]] = {}
    rows: dict[str, tuple[float, int]] = {}
    for line in out.splitlines():
        if line.startswith("N="):
            rows = found.setdefault(line.split(":")[0], {})
        elif m := ROW.match(line):
            rows[m[1]] = (float(m[2]), int(m[5]))
    return found


def test_it_runs_tiny_and_its_tables_parse(capsys: pytest.CaptureFixture[str]) -> None:
    assert law_cost.main([*TINY, "--laws", "paper", "cbf_qp"]) == 0
    out = capsys.readouterr().out
    assert "machine: " in out and "load average" in out
    got = tables(out)
    want = [f"N={n} ({n - 1} neighbours in view), {c}" for n in (1, 4) for c in law_cost.CASES]
    assert list(got) == want
    for rows in got.values():
        assert set(rows) == {"paper", "cbf_qp"}
        assert all(us > 0.0 for us, _ in rows.values())
    # the CBF-QP's fast path far from everyone; its QP, status CBF_ACTIVE, when crowded
    from agent.cbf_qp import CBF_ACTIVE

    assert got["N=4 (3 neighbours in view), unconstrained"]["cbf_qp"][1] == 0
    assert got["N=4 (3 neighbours in view), crowded"]["cbf_qp"][1] == CBF_ACTIVE


def test_a_law_that_does_not_load_is_skipped_saying_why(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = [*TINY, "--sizes", "2", "--laws", "paper", "nosuchmodule_xyz:Law", "cbf_qp"]
    assert law_cost.main(args) == 0
    out = capsys.readouterr().out
    assert "nosuchmodule_xyz:Law: skipped (cannot import module 'nosuchmodule_xyz'" in out
    assert all(set(rows) == {"paper", "cbf_qp"} for rows in tables(out).values())


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        law_cost.main(["--help"])
    assert e.value.code == 0
    assert "per call" in capsys.readouterr().out
