"""bench/secure_speed.py runs, with a tiny size, and prints its table (no timing is checked)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _bench() -> ModuleType:
    name = "bench_secure_speed"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / "secure_speed.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.timeout(240)
def test_it_runs_tiny(capsys: pytest.CaptureFixture[str]) -> None:
    assert _bench().main(["--steps", "40", "--reps", "1"]) == 0
    out = capsys.readouterr().out
    assert "machine: " in out and "load average" in out
    assert "40 lockstep steps a run, 1 round(s)" in out
    assert "round 1: insecure " in out and "trajectories identical" in out
    for row in ("  insecure ", "  secure "):
        assert row in out
    assert "secure / insecure steps/s: " in out


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        _bench().main(["--help"])
    assert e.value.code == 0
    assert "steps per second of fleet up --secure" in capsys.readouterr().out
