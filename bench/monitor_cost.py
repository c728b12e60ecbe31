"""The supervisor's safety monitor, per step, beside the decode of the step's state.

    python -m bench.monitor_cost [--ns 4 50 100] [--steps 200] [--reps 5]

For each fleet (``fleet gen`` with ``hears = "all"``, the leader hearing nobody, every agent at
its start), one step as the supervisor sees it: every link in range, each hearer reporting every
neighbour it may hear, each position one step old. It times, per step, the median of ``--reps``
blocks of ``--steps`` steps:

* ``observe``: ``Monitor.observe`` with the heard lists and ages (what fleet/supervisor/node.py
  calls every step): the constraints, the links' states and their age statistics, the events;
* its parts: ``constraints`` (every pair, obstacle and the disc O), ``links`` (the states of
  every link, as arrays), ``heard + ages`` (the heard lists as link numbers, and the ages
  counted per link);
* as a yardstick, what the supervisor does with each step anyway: decoding the world's
  ``State`` of that step (msgpack, validated), and the ratio of ``observe`` to it.

It only prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

from bench.common import machine
from fleet.core.config import Scenario, parse_scenario
from fleet.core.control import Command
from fleet.core.wire import Codec, State, encode
from fleet.gen import generate, parse_spec
from fleet.supervisor.monitor import Monitor


def fleet(n: int) -> Scenario:
    return parse_scenario(generate(parse_spec({"agents": n, "hears": "all"})))


def step_inputs(sc: Scenario, m: Monitor) -> tuple[list[Any], list[bool], dict[int, list[int]]]:
    pos = [(a.start[0], a.start[1]) for a in sc.agents]
    up = m.rf.up(pos)
    heard: dict[int, list[int]] = {i: [] for i in sc.ids}
    for (i, j), ok in zip(m.links, up, strict=True):
        if ok:
            heard[i].append(j)
    return pos, up, heard


def per_step(fn: Callable[[int], object], steps: int, reps: int) -> float:
    """The median over ``reps`` blocks of ``steps`` calls, in ms per call."""
    fn(0)
    out = []
    k = 1
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn(k)
            k += 1
        out.append((time.perf_counter() - t0) / steps * 1e3)
    return statistics.median(out)


def case(n: int, steps: int, reps: int) -> dict[str, float]:
    sc = fleet(n)
    m = Monitor(sc)
    pos, up, heard = step_inputs(sc, m)
    ages = {i: [1] * len(v) for i, v in heard.items()}
    dt = sc.run.dt
    ids = list(sc.ids)
    state = State(
        k=1,
        t=dt,
        x=[p[0] for p in pos],
        y=[p[1] for p in pos],
        theta=[0.0] * n,
        cmd=[Command(0.1, 0.0, 0.0, 0.0, 0)] * n,
        heard=[heard[i] for i in ids],
        links=up,
        age_steps=[ages[i] for i in ids],
    )
    data = encode(state)
    codec = Codec(State)

    def observe(k: int) -> None:
        m.observe(k, k * dt, pos, heard, up, age_steps=ages)

    def links(k: int) -> None:
        m._links(k, k * dt, pos, None, up, [])

    def counts(k: int) -> None:
        nums, lens = m._heard_numbers(heard)
        m._count_ages(heard, ages, nums, lens)

    return {
        "links": float(len(m.links)),
        "state KB": len(data) / 1e3,
        "observe": per_step(observe, steps, reps),
        "constraints": per_step(lambda k: m.constraints(pos), steps, reps),
        "links states": per_step(links, steps, reps),
        "heard + ages": per_step(counts, steps, reps),
        "decode": per_step(lambda k: codec.decode(data), steps, reps),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.monitor_cost", description=__doc__)
    ap.add_argument("--ns", type=int, nargs="+", default=[4, 50, 100])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--reps", type=int, default=5)
    args = ap.parse_args(argv)
    print(machine())
    print(
        "ms per step (median block); ratio = observe / decode of the step's State\n"
        "     N   links  state KB   observe  constraints  link states  heard+ages   decode  ratio"
    )
    for n in args.ns:
        r = case(n, args.steps, args.reps)
        print(
            f"{n:>6} {int(r['links']):>7} {r['state KB']:>9.1f} {r['observe']:>9.3f}"
            f" {r['constraints']:>12.3f} {r['links states']:>12.3f} {r['heard + ages']:>11.3f}"
            f" {r['decode']:>8.3f} {r['observe'] / r['decode']:>6.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
