"""How exact the wall clock's delays are: the age of the positions an agent uses, ``fleet up
--clock realtime`` against ``fleet sim``.

    python -m bench.realtime_delay [--reps 3] [--horizon 3.0]

The set-up of the system test ``test_realtime_delays_are_exact_wall_clock_delays``
(tests/system/test_faults.py): configs/paper.toml with ``[run] horizon = 3.0``, ``[links]
latency = 0.053`` and ``[network] control_rate = 1000.0`` (the agents answer each observation
as it comes). A 53 ms latency is 5.3 steps of 10 ms: on the wall clock a position sent at step
k arrives 3 ms after step k + 5's observation went out, so an agent answering at once uses it
first at step k + 6; lockstep and ``fleet sim`` round the delay to 5 steps.

It runs ``fleet sim`` once and ``fleet up --clock realtime`` ``--reps`` times, reads each
record, and prints the distribution of agent 4's ``age_steps`` after step 20 (the positions it
used, by their age in steps, from its commands as the record holds them raw; for ``fleet sim``,
which has no wire, each step's oldest age) and the share at 6 steps. That share is the figure
the test asserted (at least 0.8) before it moved here: it depends on how fast the agents
answer on this machine, under its load, not only on fleet. It asserts nothing (a run that
fails, or a record that is incomplete, makes it exit 1).
"""

from __future__ import annotations

import argparse
import collections
import secrets
import statistics
import sys
import tempfile
from pathlib import Path

from bench.common import PAPER, fleet_cli, machine, run_timed, scenario_copy

AGENT = 4
AFTER_STEP = 20
LATENCY_S = 0.053
CONTROL_RATE_HZ = 1000.0
#: the age a position has when an agent uses it first: on the wall clock, and in fleet sim
AGE_UP, AGE_SIM = 6, 5
#: the share at AGE_UP that the test asserted
BAR = 0.8
RUN_TIMEOUT_S = 180.0

Ages = collections.Counter[int]


def ages(record: Path) -> Ages:
    """The ages (in steps) of the positions agent 4 used after step 20, counted."""
    from fleet.record.reader import read_record

    rec = read_record(record)
    if not rec.complete:
        raise SystemExit(f"{record}: the record is incomplete")
    from fleet.core.wire import Cmd, decode
    from fleet.record.reader import iter_messages

    # every age the agent used, from its commands as the record holds them raw (its steps
    # keep only the oldest age of each step)
    suffix = f"/agent/{AGENT}/cmd"
    out: Ages = collections.Counter()
    for topic, msg in iter_messages(record):
        if topic.startswith("/raw/") and topic.endswith(suffix):
            cmd = decode(msg.data)
            if isinstance(cmd, Cmd) and cmd.k >= AFTER_STEP:
                out.update(cmd.age_steps)
    if rec.config.mode == "sim":  # no wire: each step's oldest age used, step by step
        n = rec.ids.index(AGENT)
        out.update(int(a) for a in rec.steps.oldest[AFTER_STEP:, n] if a >= 0)
    if not out:
        raise SystemExit(f"{record}: no position agent {AGENT} used after step {AFTER_STEP}")
    return out


def run(argv: list[str], record: Path) -> Ages:
    """Run a fleet command that writes ``record``; the ages in it."""
    res = run_timed(argv, RUN_TIMEOUT_S, capture=True)
    if res.returncode not in (0, 1):  # 1: a goal missed (the short horizon), not a failure
        raise SystemExit(f"{' '.join(argv[2:])} failed ({res.returncode}):\n{res.stderr}")
    return ages(record)


def share(c: Ages, age: int) -> float:
    total = sum(c.values())
    return c[age] / total if total else float("nan")


def describe(c: Ages, age: int) -> str:
    dist = ", ".join(f"{a}: {c[a]}" for a in sorted(c)) or "none"
    return f"ages {dist} ({sum(c.values())} positions); at {age}: {share(c, age):.1%}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    p.add_argument("--reps", type=int, default=3, help="runs of fleet up (default 3)")
    p.add_argument("--horizon", type=float, default=3.0, help="seconds a run (default 3)")
    a = p.parse_args(argv)
    if a.reps < 1 or not a.horizon > 0:
        p.error("--reps: expected a number >= 1; --horizon: a time > 0")
    print(machine())
    with tempfile.TemporaryDirectory(prefix="fleet-bench-delay-") as tmp_s:
        tmp = Path(tmp_s)
        cfg = scenario_copy(
            PAPER,
            tmp / "late.toml",
            run={"horizon": a.horizon},
            links={"latency": LATENCY_S},
            network={"control_rate": CONTROL_RATE_HZ},
        )
        print(
            f"scenario: configs/paper.toml, horizon {a.horizon:g} s, [links] latency "
            f"{LATENCY_S:g} s, [network] control_rate {CONTROL_RATE_HZ:g}; the positions agent "
            f"{AGENT} used after step {AFTER_STEP}, by their age in steps"
        )
        sim = run(
            fleet_cli("sim", str(cfg), "--out", str(tmp / "sim.mcap"), "--quiet"), tmp / "sim.mcap"
        )
        print(f"  fleet sim:                    {describe(sim, AGE_SIM)}")
        runs: list[Ages] = []
        for r in range(a.reps):
            out = tmp / f"up-{r}.mcap"
            rid = f"bench-delay-{secrets.token_hex(4)}"
            up = fleet_cli("up", str(cfg), "--out", str(out), "--clock", "realtime", "--quiet")
            runs.append(run([*up, "--run-id", rid], out))
            print(f"  fleet up --clock realtime, {r + 1}: {describe(runs[-1], AGE_UP)}", flush=True)
    shares = [share(c, AGE_UP) for c in runs]
    pooled = sum(runs, collections.Counter())
    met = sum(s >= BAR for s in shares)
    print(
        f"fleet up --clock realtime: at {AGE_UP} steps {statistics.median(shares):.1%} (median "
        f"of {len(shares)} run(s): {', '.join(f'{s:.1%}' for s in shares)}; pooled "
        f"{share(pooled, AGE_UP):.1%}, youngest {min(pooled, default='none')}); the test's old "
        f"bar, >= {BAR:.0%}: met in {met} of {len(shares)}"
    )
    print(
        f"fleet sim: at {AGE_SIM} steps {share(sim, AGE_SIM):.1%} (the delay rounded to whole "
        "steps)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
