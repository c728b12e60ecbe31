"""bench/sim_scale.py runs every case in its quick mode and prints each figure beside its goal
(no timing is checked), and its probe counts numba's compiles and cache loads."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from bench import sim_scale

#: a figure's line: label: value unit; goal >= or <= G; ratio R (met|not met)...
FIGURE = re.compile(
    r"^  (?P<label>.+?): (?P<value>[\d,.]+) (?P<unit>\S+); goal (?P<sign>>=|<=) "
    r"(?P<goal>[\d,.]+); ratio (?P<ratio>[\d.e+-]+) \((?P<met>met|not met)\)"
)

#: a rate the bench could not tell from the noise (the long horizon no longer than the short)
NOISE = re.compile(
    r"^  (?P<label>.+?): not run \(the long horizon took no longer than the short: below the "
    r"noise; "
)
#: every case's label, in the order printed
WANT = [
    "paper, recorded with the default channels (20 s - 5 s horizon), --engine auto",
    "paper, recorded with the default channels (20 s - 5 s horizon), --engine scalar",
    "N = 60, every follower hears all, recorded",
    "N = 300, each follower hears 8, 3 obstacles, recorded",
    "N = 300: peak RSS",
    "N = 300: start-up to step 0",
    "8 runs of 0.5 s, fleet sweep --jobs 2",
    "fleet sim configs/paper.toml, right after install",
    "fleet sim configs/paper.toml, again",
]
#: the cases that are rates (long minus short horizon)
RATES = set(WANT[:4])


@pytest.mark.timeout(600)
def test_every_case_runs_quick_and_prints_its_figure_goal_and_ratio(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert sim_scale.main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("machine: ") and "load average" in out and "scipy" in out
    figures = {m["label"]: m for line in out.splitlines() if (m := FIGURE.match(line))}
    # a rate is long minus short horizon: on a busy machine (the suite's other worker) the
    # difference can drown in the noise, and the bench says so instead of printing a figure;
    # that is the only "not run" allowed (a command that failed or was capped is another)
    noise = [m["label"] for line in out.splitlines() if (m := NOISE.match(line))]
    assert out.count("not run") == len(noise) and set(noise) <= RATES, out
    printed = [m["label"] for ln in out.splitlines() if (m := FIGURE.match(ln) or NOISE.match(ln))]
    assert printed == WANT, out
    for m in figures.values():
        value, goal = float(m["value"].replace(",", "")), float(m["goal"].replace(",", ""))
        ratio = value / goal if m["sign"] == ">=" else goal / value
        assert float(m["ratio"]) == pytest.approx(ratio, rel=0.01), m.group(0)
        assert (m["met"] == "met") == (ratio >= 1.0), m.group(0)
    assert figures["N = 300: peak RSS"]["unit"] == "MB"
    assert "to the first status line, at step " in out
    # the install case's probe: numba's cache where the install keeps it, loaded, not compiled
    assert "1 loaded (cache hits); backend numba" in out


def test_a_command_past_its_cap_is_ended_by_its_pid() -> None:
    argv = [sys.executable, "-c", "import time; time.sleep(60)"]
    run = sim_scale.run_command(argv, cap_s=0.5, mem_cap_mb=1e6)
    assert not run.ok and run.ended is not None and "--cap" in run.why()
    assert run.code == -15  # ended by SIGTERM, not waited for


def test_the_probe_says_what_ran_and_numbas_counts() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "bench.sim_scale", "--probe", str(sim_scale.PAPER)],
        capture_output=True,
        text=True,
        cwd=sim_scale.ROOT,
        check=True,
        timeout=170,
    )
    got = json.loads(res.stdout.splitlines()[-1])
    assert (got["engine"], got["backend"]) == ("fast", "numba")
    assert set(got["kernels"]) >= {"run", "commands", "scan", "lbf"}
    assert got["kernels"]["run"]["signatures"] == 1


def test_help_describes_it(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        sim_scale.main(["--help"])
    assert e.value.code == 0
    assert "as a new user sees them" in capsys.readouterr().out
