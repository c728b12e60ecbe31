"""The evidence for the laws beyond the paper: a sweep's table, per law, side by side.

Reads the table of ``fleet sweep configs/sweep_laws.toml`` (any sweep with a
``controller.law`` axis over generated scenarios) and prints, per law and per hearing set:

* runs, and runs that failed to run at all;
* **safe (heard)**: runs with no violation except between two agents of which neither may hear
  the other (no law can protect those): the safe rate over pairs where at least one hears the
  other, obstacles and the disc O included;
* **covered**: runs with a violation that law = "safe"'s proof covers (an obstacle, the disc O,
  or a pair that hear each other);
* **one-way**: runs with a violation between a pair of which only one hears the other (the
  other is non-cooperative for it: the leader, or a follower that does not hear it);
* **reached**, with Wilson 95% intervals, and the median time to converge;
* **vs paper**: the median, over scenarios where both converge, of this law's time to
  converge over the paper law's on the same scenario.

Then it checks the goals of law = "safe" (none covered, one-way in at most 1% of runs,
reached in at least 95%, median time within 1.1x the paper's) and, with ``--plot``, draws the
safe (heard) and reached rates against N, per hearing set, one line per law.

    python -m bench.law_evidence runs/laws.csv --plot docs/laws.png
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from fleet.sweep import wilson

LAW = "controller.law"
SCENARIO = ("scenario", "generate.agents", "generate.obstacles", "generate.hears")


def _int(v: str) -> int:
    return int(v) if v not in ("", None) else 0


def load(path: Path, by: str = "generate.hears") -> list[dict[str, Any]]:
    """The table's rows; ``by``: the column each law's rows are grouped by (the hearing set,
    or another axis: ``generate.models`` for the robots' sweep)."""
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    if not rows or LAW not in rows[0]:
        raise SystemExit(f"{path}: not a sweep table with a {LAW!r} axis")
    out = []
    for r in rows:
        ok = not r.get("error")
        out.append(
            {
                "law": r[LAW],
                "scenario": tuple(r.get(k, "") for k in SCENARIO),
                "agents": _int(r.get("generate.agents", "0")),
                "hears": r.get(by, "") or "-",
                "ok": ok,
                "reached": ok and r["reached"] == "true",
                "t": float(r["t_converge"]) if ok and r["t_converge"] else None,
                "covered": ok
                and (
                    _int(r["violations_obstacles"])
                    + _int(r["violations_region"])
                    + _int(r["violations_mutual"])
                )
                > 0,
                "one_way": ok and _int(r["violations_one_way"]) > 0,
                "unheard": ok and _int(r["violations_unheard"]) > 0,
            }
        )
    return out


def _rate(k: int, n: int) -> str:
    if not n:
        return "n/a"
    lo, hi = wilson(k, n)
    return f"{k / n:6.1%} [{lo:.1%}, {hi:.1%}]"


def summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r["ok"]]
    heard_safe = sum(1 for r in ok if not r["covered"] and not r["one_way"])
    ts = [r["t"] for r in ok if r["t"] is not None]
    return {
        "runs": len(ok),
        "failed": len(rows) - len(ok),
        "safe_heard": heard_safe,
        "covered": sum(1 for r in ok if r["covered"]),
        "one_way": sum(1 for r in ok if r["one_way"]),
        "reached": sum(1 for r in ok if r["reached"]),
        "t_median": statistics.median(ts) if ts else None,
    }


def paired_ratio(rows: Sequence[dict[str, Any]], law: str, base: str = "paper") -> float | None:
    t: dict[tuple[str, tuple[Any, ...]], float] = {}
    for r in rows:
        if r["t"] is not None:
            t[(r["law"], r["scenario"])] = r["t"]
    ratios = [
        t[(law, s)] / t[(base, s)]
        for (lw, s) in t
        if lw == law and (base, s) in t and t[(base, s)] > 0
    ]
    return statistics.median(ratios) if ratios else None


def table(
    rows: Sequence[dict[str, Any]], by: str = "hears"
) -> tuple[str, dict[str, dict[str, Any]]]:
    laws = sorted({r["law"] for r in rows}, key=lambda s: (s != "paper", s))
    sets = sorted({r["hears"] for r in rows})
    w = max(6, *(len(s) for s in sets))
    head = (
        f"{'law':<8} {by:<{w}} {'runs':>5} {'failed':>6}  {'safe (heard) 95% CI':<24} "
        f"{'covered':>7} {'one-way':>7}  {'reached 95% CI':<24} {'t median':>8} {'vs paper':>8}"
    )
    lines = [head]
    overall: dict[str, dict[str, Any]] = {}
    for law in laws:
        for hs in [*sets, "all sets"]:
            sub = [r for r in rows if r["law"] == law and (hs == "all sets" or r["hears"] == hs)]
            pool = [r for r in rows if hs == "all sets" or r["hears"] == hs]
            s = summary(sub)
            ratio = paired_ratio(pool, law) if law != "paper" else 1.0
            s["ratio"] = ratio
            if hs == "all sets":
                overall[law] = s
            tm = "n/a" if s["t_median"] is None else f"{s['t_median']:.2f} s"
            rt = "n/a" if ratio is None else f"{ratio:.3f}x"
            lines.append(
                f"{law:<8} {hs:<{w}} {s['runs']:>5} {s['failed']:>6}  "
                f"{_rate(s['safe_heard'], s['runs']):<24} {s['covered']:>7} {s['one_way']:>7}  "
                f"{_rate(s['reached'], s['runs']):<24} {tm:>8} {rt:>8}"
            )
    return "\n".join(lines), overall


def goals(overall: dict[str, dict[str, Any]]) -> list[tuple[str, bool]]:
    s = overall.get("safe")
    if s is None or not s["runs"]:
        return []
    n = s["runs"]
    ratio = s["ratio"]
    shown = "n/a" if ratio is None else f"{ratio:.3f}x"
    return [
        (f"no covered violation in any run ({s['covered']} runs)", s["covered"] == 0),
        (f"one-way violations in <= 1% of runs ({s['one_way'] / n:.2%})", s["one_way"] <= 0.01 * n),
        (f"reached in >= 95% of runs ({s['reached'] / n:.1%})", s["reached"] >= 0.95 * n),
        (
            f"median time to converge <= 1.1x the paper's ({shown})",
            ratio is not None and ratio <= 1.1,
        ),
    ]


def plot(rows: Sequence[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    laws = sorted({r["law"] for r in rows}, key=lambda s: (s != "paper", s))
    sets = sorted({r["hears"] for r in rows})
    ns = sorted({r["agents"] for r in rows})
    fig, axes = plt.subplots(2, len(sets), figsize=(5.2 * len(sets), 7.0), squeeze=False)
    for col, hs in enumerate(sets):
        for row, (key, label) in enumerate(
            (("safe_heard", "safe (pairs where one hears the other)"), ("reached", "reached"))
        ):
            ax = axes[row][col]
            for law in laws:
                ys, lo, hi = [], [], []
                for n in ns:
                    s = summary(
                        [r for r in rows if (r["law"], r["hears"], r["agents"]) == (law, hs, n)]
                    )
                    k, m = s[key], s["runs"]
                    a, b = wilson(k, m) if m else (0.0, 0.0)
                    ys.append(k / m if m else float("nan"))
                    lo.append(a)
                    hi.append(b)
                ax.plot(ns, ys, marker="o", label=law)
                ax.fill_between(ns, lo, hi, alpha=0.15)
            ax.set_ylim(-0.02, 1.02)
            ax.set_xlabel("agents N")
            ax.set_ylabel(label)
            ax.set_title(f"followers hear {hs}")
            ax.grid(alpha=0.3)
            ax.legend(loc="lower left")
    fig.suptitle("paper, safe and cbf_qp on the same generated scenarios (95% Wilson bands)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("table", type=Path, help="the sweep's table (CSV)")
    ap.add_argument("--plot", type=Path, metavar="PNG", help="draw the rates against N here")
    ap.add_argument(
        "--by",
        default="generate.hears",
        metavar="COLUMN",
        help="group each law's runs by this column (default generate.hears; the robots' "
        "sweep: generate.models); failed runs are those refused or that could not run",
    )
    args = ap.parse_args(argv)
    rows = load(args.table, args.by)
    text, overall = table(rows, args.by.rsplit(".", 1)[-1])
    print(text)
    checks = goals(overall) if args.by == "generate.hears" else []
    if checks:
        print("\ngoals of law = 'safe':")
        for what, ok in checks:
            print(f"  [{'met' if ok else 'NOT met'}] {what}")
    by_law: dict[str, int] = defaultdict(int)
    for r in rows:
        by_law[r["law"]] += 1
    if args.plot:
        plot(rows, args.plot)
        print(f"\nwrote {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
