"""``fleet compile``: the fast engine's loops built into numba's cache, so that a real run of
each kind (the paper's loop, the loop with the link model and the other laws, the air's)
then compiles nothing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from fleet.fast import kernel
from fleet.fast.warm import LOOPS, Loop, compile_parallel, groups, scenario_for, wanted

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
LINE = r"(run|run_all|run_air|run_par|run_all_par): (compiled|in the cache) \(\d+\.\d s\)"


def fleet(*args: str, prelude: str = "") -> subprocess.CompletedProcess[str]:
    code = f"import sys\n{prelude}from fleet.cli import main\nsys.exit(main({list(args)!r}))\n"
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
        timeout=850,
    )


def test_each_loop_has_a_scenario_the_engine_runs_it_for() -> None:
    from fleet.fast.arrays import scenario_arrays

    for loop in LOOPS:
        arrays = scenario_arrays(scenario_for(loop))
        assert kernel.loop_for(arrays, loop.threads) is getattr(kernel, loop.name), loop


@pytest.mark.timeout(900)  # a cold cache compiles every loop: minutes; a warm one: seconds
def test_after_fleet_compile_a_run_of_each_kind_compiles_nothing() -> None:
    import re

    first = fleet("compile", "--threads")  # two processes side by side: as each is done
    assert first.returncode == 0, first.stderr
    names = [line.split(":")[0] for line in first.stdout.splitlines()]
    assert sorted(names) == sorted(loop.name for loop in LOOPS)
    assert all(re.fullmatch(LINE, line) for line in first.stdout.splitlines()), first.stdout
    again = fleet("compile", "--jobs", "1")  # no --threads: the loops without threads only
    assert again.returncode == 0, again.stderr
    lines = again.stdout.splitlines()
    assert [line.split(":")[0] for line in lines] == ["run", "run_all", "run_air"]
    assert all(": in the cache (" in line for line in lines), again.stdout
    # real scenarios, one a loop: numba loads each from the cache and compiles nothing
    for config, loop in [("paper", "run"), ("crowd", "run_all"), ("warehouse", "run_air")]:
        res = subprocess.run(
            [sys.executable, "-m", "bench.sim_scale", "--probe", str(CONFIGS / f"{config}.toml"),
             "--engine", "fast"],
            capture_output=True, text=True, cwd=ROOT, check=False, timeout=300,
        )  # fmt: skip
        assert res.returncode == 0, res.stderr
        got = json.loads(res.stdout.splitlines()[-1])
        misses = {name: k["misses"] for name, k in got["kernels"].items() if k["misses"]}
        assert (config, misses, got["compile"]) == (config, {}, {})
        assert got["kernels"][loop]["hits"] == 1, (config, got["kernels"][loop])


def test_the_groups_hold_each_loop_once() -> None:
    for threads in (False, True):
        loops = wanted(threads)
        assert groups(loops, 1) == [loops]
        parts = groups(loops, 2)
        assert len(parts) == 2
        assert sorted(loop.name for part in parts for loop in part) == sorted(
            loop.name for loop in loops
        )


def test_a_child_that_fails_is_an_error_naming_its_loops(monkeypatch: pytest.MonkeyPatch) -> None:
    """Loops the child does not know: it fails at once (a KeyError), and the parent says
    which loops and why."""
    from fleet.core.errors import LaunchError
    from fleet.fast import warm

    monkeypatch.setattr(warm, "GROUPS", (("nope",), ("also",)))
    with pytest.raises(LaunchError, match=r"compiling (nope|also) failed: .*KeyError"):
        list(compile_parallel([Loop("nope", {}), Loop("also", {})], 2))


def test_a_compile_past_its_deadline_is_an_error_and_its_children_end(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import subprocess as sp

    from fleet.core.errors import LaunchError
    from fleet.fast import warm

    started: list[sp.Popen[str]] = []

    class Recorded(sp.Popen[str]):
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            started.append(self)

    monkeypatch.setattr(warm.subprocess, "Popen", Recorded)
    monkeypatch.setattr(warm, "DEADLINE_S", 0.0)  # nothing can be done by then
    with pytest.raises(LaunchError, match="compiling took more than 0 s: given up"):
        list(compile_parallel(wanted(False), 2))
    assert len(started) == 2
    assert all(child.poll() is not None for child in started)  # ended, not left running


def test_jobs_must_be_positive() -> None:
    res = fleet("compile", "--jobs", "0")
    assert res.returncode == 2
    assert "--jobs" in res.stderr and "0" in res.stderr
    assert "Traceback" not in res.stderr


def test_without_numba_there_is_nothing_to_compile() -> None:
    res = fleet("compile", prelude="sys.modules['numba'] = None\n")
    assert res.returncode == 3
    assert res.stdout == ""
    assert "nothing to compile: numba cannot be imported" in res.stderr
    assert "Traceback" not in res.stderr


def test_fleet_sim_says_when_its_first_call_of_the_loop_is_compiling() -> None:
    """A first call of the compiled loop that runs past the notice's threshold (here 0 s, so
    that a load from the cache counts too) is told to the user on stderr, once, naming the
    loop; the run is the same."""
    args = ["sim", str(CONFIGS / "crowd.toml"), "--engine", "fast", "--no-record", "--quiet"]
    plain = fleet(*args)
    told = fleet(*args, prelude="import fleet.fast.engine as e\ne.COMPILE_NOTICE_S = 0.0\n")
    assert told.returncode == plain.returncode and told.stdout == plain.stdout
    notes = [line for line in told.stderr.splitlines() if "compiling" in line]
    assert notes == [
        "fleet: note: numba is compiling the fast engine's loop run_all, once after an install "
        "or an upgrade (1 to 3 minutes); `fleet compile` does it ahead"
    ]


def test_a_loop_already_in_this_process_is_not_timed(monkeypatch: pytest.MonkeyPatch) -> None:
    """The notice's timer starts only for a loop with no signature in this process yet."""
    import fleet.fast.engine as engine

    class Told:
        def __init__(self) -> None:
            self.loops: list[str] = []

        def __call__(self, k: int, last: int) -> None: ...

        def compiling(self, loop: str) -> None:
            self.loops.append(loop)

    sc = scenario_for(LOOPS[1])
    told = Told()
    engine.run_fast(sc, None, told, backend="numba")  # the loop loaded (or compiled) here
    assert kernel.run_all.signatures
    before = list(told.loops)  # the first run's notice, if it took that long
    monkeypatch.setattr(engine, "COMPILE_NOTICE_S", 0.0)
    engine.run_fast(sc, None, told, backend="numba")
    assert told.loops == before
