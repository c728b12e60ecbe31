"""Which engine ``fleet sim`` runs, and on what: numba (a dependency), and the numpy fallback
only where numba cannot be imported, which ``fleet sim`` says; numba's compile cache reused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import fleet.sim
from fleet.cli import main
from fleet.core.config import Scenario, dumps_toml, parse_scenario
from fleet.gen import GenSpec, generate
from fleet.sim import choose_engine, engine_label, fast_backend

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"
#: numba hidden from a child process: an import of it raises ImportError, as where it is broken
HIDE_NUMBA = "import sys; sys.modules['numba'] = None\n"
FALLBACK = (
    "engine fast (numpy: numba cannot be imported: import of numba halted; None in sys.modules)"
)


def fleet_child(prelude: str, args: list[str], after: str = "") -> subprocess.CompletedProcess[str]:
    """``fleet ARGS`` in a child process, after ``prelude`` (and ``after`` it, printing)."""
    code = f"{prelude}from fleet.cli import main\nrc = main({args!r})\n{after}sys.exit(rc)\n"
    return subprocess.run(
        [sys.executable, "-c", "import sys\n" + code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
        timeout=170,
    )


def fleet_of(n: int) -> Scenario:
    return parse_scenario(generate(GenSpec(agents=n, hears=3, seed=1)))


def test_without_numba_fleet_sim_runs_numpy_and_says_why(tmp_path: Path) -> None:
    args = ["sim", str(PAPER), "--engine", "fast", "--no-record", "--quiet"]
    after = "from fleet.fast import kernel\nprint('HAVE_NUMBA', kernel.HAVE_NUMBA)\n"
    res = fleet_child(HIDE_NUMBA, args, after)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[-1] == "HAVE_NUMBA False"  # the kernels really ran without numba
    assert lines[-2].startswith("paper: 1619 steps (all_reached), 4/4 agents at their goals")
    assert lines[-2].endswith(f"{FALLBACK}; no record")
    assert f"fleet: warning: {FALLBACK}; the compiled kernels need it (pip install numba)" in (
        res.stderr
    )
    # a recorded run says so too (the report's last line is the result), on stderr
    out = tmp_path / "p.mcap"
    res = fleet_child(HIDE_NUMBA, ["sim", str(PAPER), "--engine", "fast", "--out", str(out)])
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-1] == "result: OK" and out.is_file()
    assert f"fleet: warning: {FALLBACK}" in res.stderr


def test_without_numba_auto_picks_the_numpy_engine_from_24_agents(tmp_path: Path) -> None:
    code = (
        HIDE_NUMBA + "from fleet.core.config import parse_scenario\n"
        "from fleet.gen import GenSpec, generate\n"
        "from fleet.sim import choose_engine\n"
        "for n in (8, 23, 24):\n"
        "    sc = parse_scenario(generate(GenSpec(agents=n, hears=3, seed=1)))\n"
        "    print(n, choose_engine(sc))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert res.stdout.split("\n")[:3] == ["8 scalar", "23 scalar", "24 fast"]


def test_with_numba_fleet_sim_names_the_compiled_kernels(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert fast_backend() == "numba"  # numba is a dependency: it must import here
    assert main(["sim", str(PAPER), "--engine", "fast", "--no-record", "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert out.splitlines()[-1].endswith("engine fast (numba); no record")
    assert "warning" not in err
    assert main(["sim", str(PAPER), "--engine", "scalar", "--no-record", "--quiet"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].endswith("engine scalar; no record")


def test_a_numba_that_is_there_but_does_not_import_counts_as_none(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert choose_engine(fleet_of(10)) == "fast"  # numba: from 8 agents
    monkeypatch.setattr(fleet.sim, "numba_problem", lambda: "numba needs NumPy < 3")
    assert fleet.sim.numba_found()  # found, but broken: the numpy rule, from 24 agents
    assert choose_engine(fleet_of(10)) == "scalar"
    assert choose_engine(fleet_of(30)) == "fast"
    assert engine_label("fast") == "fast (numpy: numba cannot be imported: numba needs NumPy < 3)"
    assert engine_label("scalar") == "scalar"


def test_a_scalar_run_does_not_import_numba() -> None:
    """The paper scenario runs on the scalar engine (too little work for the kernels), and
    pays nothing for numba: it is looked for, not imported (~0.6 s of CPU)."""
    args = ["sim", str(PAPER), "--no-record", "--quiet"]
    res = fleet_child("", args, "print('numba' in sys.modules)\n")
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines()[-2].endswith("engine scalar; no record")
    assert res.stdout.splitlines()[-1] == "False"


def probe(env: dict[str, str] | None = None) -> dict[str, object]:
    res = subprocess.run(
        [sys.executable, "-m", "bench.sim_scale", "--probe", str(PAPER), "--engine", "fast"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
        env=env,
        timeout=170,
    )
    assert res.returncode == 0, res.stderr
    got: dict[str, object] = json.loads(res.stdout.splitlines()[-1])
    return got


def test_a_second_run_loads_the_kernels_from_numbas_cache_and_compiles_nothing() -> None:
    """numba's cache where a user's install keeps it (beside the kernels' source, or the
    user's cache directory): after one run, whether it compiled or not, the next compiles
    nothing and loads the loop kernel's one signature (whatever it inlines comes with it)."""
    probe()  # compiles, if the cache is cold or stale, and writes the cache
    got = probe()
    kernels = got["kernels"]
    assert isinstance(kernels, dict)
    assert got["backend"] == "numba" and got["engine"] == "fast"
    assert {name: k["misses"] for name, k in kernels.items() if k["misses"]} == {}
    assert kernels["run"] == {"signatures": 1, "hits": 1, "misses": 0}
    assert got["compile"] == {}  # no compile event at all


def test_the_medium_and_the_air_run_on_the_fast_engine(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """configs/medium.toml (duplicates, line of sight, path loss with shadowing) and
    configs/warehouse.toml (the air: 250 kbit/s, ALOHA, bit errors) run on the fast engine,
    which ``auto`` picks for the warehouse's 30 robots."""
    medium = ROOT / "configs" / "medium.toml"
    assert main(["sim", str(medium), "--engine", "fast", "--no-record", "--quiet"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].endswith("engine fast (numba); no record")
    air = ROOT / "configs" / "warehouse.toml"
    main(["sim", str(air), "--no-record", "--quiet"])
    out = capsys.readouterr()
    assert out.out.splitlines()[-1].endswith("engine fast (numba); no record"), out


def test_auto_says_why_a_big_mixed_fleet_runs_on_the_scalar_engine(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from fleet.gen import generate, parse_spec
    from fleet.sim import AUTO_AGENTS

    doc = generate(parse_spec({"agents": AUTO_AGENTS, "models": "unicycle,diff_drive"}))
    doc["run"]["horizon"] = 0.02
    cfg = tmp_path / "mixed.toml"
    cfg.write_text(dumps_toml(doc), encoding="utf-8")
    assert main(["sim", str(cfg), "--no-record", "--quiet"]) == 1  # no goal in 2 steps
    out = capsys.readouterr()
    assert out.out.splitlines()[-1].endswith("engine scalar; no record")
    assert "engine scalar: the fast engine does not run robots other than the unicycle" in out.err
    doc["agents"] = doc["agents"][:4]  # a small fleet: scalar anyway, nothing to say
    cfg.write_text(dumps_toml(doc), encoding="utf-8")
    main(["sim", str(cfg), "--no-record", "--quiet"])
    assert "engine scalar:" not in capsys.readouterr().err
