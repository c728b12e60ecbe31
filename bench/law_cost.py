"""The cost of one agent's control step under each built-in law, side by side.

    python -m bench.law_cost [--laws paper safe cbf_qp] [--sizes 4 50 200] [--reps 9]
                             [--calls 2000] [--clock cpu]

One agent (radius 0.2, k = 1, lambda = 5, at the origin facing +x, its goal 5 m ahead) with
N - 1 neighbours in view (the fleet of N: it hears them all and they all hear it, as
``hears = "all"`` makes them), inside a disc O of radius 100 with one obstacle 3 m to its
left; every law is built by ``load_law(law, spec)`` from that ``LawSpec`` and its
``step(t, x, y, theta, neighbours)`` is called over and over, the clock moving on by dt = 0.01
s each call and nothing else changing. Two placements of the neighbours:

* ``unconstrained``: on a ring 40 m away, beyond any barrier's reach (the CBF-QP's nominal
  meets every constraint: its fast path, no solve);
* ``crowded``: on a golden-angle spiral from 0.55 m straight ahead, 0.25 m further out per
  square-root step (N = 200 fills a 4 m disc), none touching the agent (nor its CBF-QP
  point's inflated disc) but the first in its way: the CBF-QP solves its QP every call.

Each law runs ``--reps`` blocks of ``--calls`` calls, interleaved with the others so drift hits
all alike; the table gives the median block, in us per call by CPU time of the process
(``--clock cpu``, the default) or by wall clock, the other clock beside it, the ratio to the
paper's law and the status bits of the last command. A law that cannot be loaded (say
``safe`` before agent/safe.py exists) is skipped with the reason. It only prints; it asserts
nothing.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

from agent.law import LawError, LawSpec, Neighbour, as_command, load_law
from agent.lbf import PaperParams
from bench.common import add_clock_option, machine, run_interleaved

LAWS = ("paper", "safe", "cbf_qp")
SIZES = (4, 50, 200)
CASES = ("unconstrained", "crowded")
RADIUS = 0.2
DT = 0.01
GOLDEN = math.pi * (3.0 - math.sqrt(5.0))


def neighbours(n: int, case: str) -> list[Neighbour]:
    """The agent's ``n - 1`` neighbours (ids 2..n), fresh (age 0)."""
    out = []
    for m in range(1, n):
        if case == "unconstrained":
            a = 2.0 * math.pi * m / max(1, n - 1)
            r = 40.0
        else:
            a = GOLDEN * (m - 1)
            r = 0.55 + 0.25 * math.sqrt(m - 1)
        out.append(Neighbour(m + 1, r * math.cos(a), r * math.sin(a), 0.0))
    return out


def spec(n: int) -> LawSpec:
    others = tuple(range(2, n + 1))
    params = PaperParams(
        goal=(5.0, 0.0),
        k=1.0,
        lam=5.0,
        radius=RADIUS,
        delta=1.5,
        inverse=False,
        phi_dot="finite_difference",
        hold_gradient=1e-12,
        static=((0.0, 0.0, 100.0 - RADIUS, -1.0), (0.0, 3.0, RADIUS + 0.2, 1.0)),
        neighbour_radius=dict.fromkeys(others, RADIUS),
    )
    return LawSpec(id=1, hears=others, dt=DT, params=params, heard_by=others)


class Case:
    """One law for one N and placement: a block of calls, timed by the caller."""

    def __init__(self, law: str, n: int, case: str, calls: int) -> None:
        self.law: Any = load_law(law, spec(n))
        self.nbrs = neighbours(n, case)
        self.calls = calls
        self.k = 0
        self.status = 0
        self.block(max(10, calls // 10))  # warm-up: caches, the first solve

    def block(self, calls: int | None = None) -> int:
        """A block of calls (``calls``, else the case's); how many."""
        step = self.law.step
        nbrs = self.nbrs
        k = self.k
        out: Any = None
        n = self.calls if calls is None else calls
        for _ in range(n):
            out = step(k * DT, 0.0, 0.0, 0.0, nbrs)
            k += 1
        self.k = k
        if out is not None:
            self.status = as_command(out).status
        return n


def build(laws: Sequence[str], n: int, case: str, calls: int) -> tuple[dict[str, Case], list[str]]:
    """The cases of the laws that load, and a note for each that does not."""
    cases: dict[str, Case] = {}
    notes: list[str] = []
    for law in laws:
        try:
            cases[law] = Case(law, n, case, calls)
        except LawError as err:
            notes.append(f"{law}: skipped ({err})")
        except Exception as err:  # a law that builds but fails its first calls
            notes.append(f"{law}: skipped ({type(err).__name__}: {err})")
    return cases, notes


def report(n: int, case: str, args: argparse.Namespace) -> None:
    cases, notes = build(args.laws, n, case, args.calls)
    clock, other = args.clock, "wall" if args.clock == "cpu" else "cpu"
    print()
    print(
        f"N={n} ({n - 1} neighbours in view), {case}: {args.reps} blocks of {args.calls} calls; "
        f"per call, median, by {clock} time (and by {other}):"
    )
    print(f"  {'law':<10}{'us/call':>10}{other + ' us':>10}{'x paper':>9}{'status':>8}")
    # the median block of each law, us a call
    res = run_interleaved({n: c.block for n, c in cases.items()}, args.reps) if cases else {}
    base = res["paper"].by(clock) if "paper" in res else math.nan
    for name, r in res.items():
        v = r.by(clock)
        print(f"  {name:<10}{v:>10.2f}{r.by(other):>10.2f}{v / base:>9.2f}{cases[name].status:>8d}")
    for note in notes:
        print(f"  {note}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument(
        "--laws", nargs="+", default=list(LAWS), help="the laws (default paper safe cbf_qp)"
    )
    ap.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=list(SIZES),
        help="N, the agent and its neighbours in view (default 4 50 200)",
    )
    ap.add_argument("--reps", type=int, default=9, help="timed blocks of each law (default 9)")
    ap.add_argument("--calls", type=int, default=2000, help="calls in a block (default 2000)")
    add_clock_option(ap)
    args = ap.parse_args(argv)
    if args.reps < 1 or args.calls < 1:
        ap.error("--reps and --calls: expected numbers >= 1")
    if any(n < 1 for n in args.sizes):
        ap.error("--sizes: expected sizes >= 1")
    t0 = time.perf_counter()
    print(machine())
    print(
        "(a call: one agent's step(t, x, y, theta, neighbours) through the controller "
        "interface; 'x paper': its cost over the paper law's)"
    )
    for n in args.sizes:
        for case in CASES:
            report(n, case, args)
    print()
    print(f"({time.perf_counter() - t0:.1f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
