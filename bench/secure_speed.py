"""What security costs: lockstep steps per second of ``fleet up --secure`` against ``fleet up``.

    python -m bench.secure_speed [CONFIG] [--steps 3000] [--reps 3]

The same scenario (default configs/paper.toml, copied with ``stop_when_done = false`` and a
horizon of ``--steps`` steps) runs through the real ``fleet up``, insecure (TCP, no access
control) and secure (TLS with mutual authentication, user and password, the world enforcing
the generated access control, origin tags on every state, observation, command and ack), in
turns within each of ``--reps`` rounds (the order alternates), so that a busy machine hurts
both alike. The credentials are made once, beforehand (``fleet keys``), and given with
``--secure DIR``.

steps/s is the record's steps over the world's stepping time (``summary.wall_s``); the wall
time of the whole command (start-up, TLS handshakes and shutdown included) and the CPU time of
all its processes (steadier than wall time on a shared machine) follow.
Each round checks that the two records hold the same trajectories. It prints the medians and
the median of the per-round ratios secure / insecure; it asserts nothing about speed.
"""

from __future__ import annotations

import argparse
import math
import secrets
import statistics
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from bench.common import PAPER, fleet_cli, lockstep_copy, machine, rounds, run_timed

RUN_TIMEOUT_S = 300.0


@dataclass
class Run:
    mode: str
    steps: int
    wall_s: float  # the world's stepping time
    command_s: float  # the whole fleet up command, start-up and shutdown included
    cpu_s: float  # CPU of every process of it (user + system), start-up included

    @property
    def rate(self) -> float:
        return self.steps / self.wall_s if self.wall_s > 0 else math.nan


def fleet_up(cfg: Path, out: Path, keys: Path | None) -> Run:
    from fleet.record.reader import read_record

    argv = fleet_cli("up", str(cfg), "--out", str(out), "--quiet")
    argv += ["--run-id", f"bench-{secrets.token_hex(4)}"]
    if keys is not None:
        argv += ["--secure", str(keys)]
    # the CPU of every process of it: the launcher waited for its workers
    res = run_timed(argv, RUN_TIMEOUT_S, capture=True)
    if res.returncode not in (0, 1):
        raise SystemExit(f"fleet up failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    rec = read_record(out)
    if rec.summary is None or not rec.complete:
        raise SystemExit(f"{out}: the record is incomplete\n{res.stderr}")
    mode = "secure" if keys else "insecure"
    return Run(mode, len(rec.steps), rec.summary.wall_s or 0.0, res.wall_s, res.cpu_s)


def same_trajectories(a: Path, b: Path) -> bool:
    from fleet.record.reader import read_record

    ra, rb = read_record(a), read_record(b)
    keys = ("k", "t", "x", "y", "theta", "cmd", "heard", "oldest", "stopped")
    return len(ra.steps) == len(rb.steps) and all(
        getattr(x, f) == getattr(y, f)
        for x, y in zip(ra.steps, rb.steps, strict=True)
        for f in keys
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.secure_speed",
        description="Lockstep steps per second of fleet up --secure against fleet up, "
        "measured side by side in one run.",
    )
    p.add_argument("config", nargs="?", default=str(PAPER), metavar="CONFIG")
    p.add_argument("--steps", type=int, default=3000, help="steps per run (default 3000)")
    p.add_argument("--reps", type=int, default=3, help="rounds of both (default 3)")
    args = p.parse_args(argv)
    if args.steps < 1 or args.reps < 1:
        p.error("--steps and --reps must be at least 1")
    from fleet.core.config import load_scenario
    from fleet.net.pki import make_keys

    print(machine())
    with tempfile.TemporaryDirectory(prefix="fleet-bench-secure-") as tmp_s:
        tmp = Path(tmp_s)
        cfg = lockstep_copy(Path(args.config), tmp / "bench.toml", args.steps)
        sc = load_scenario(cfg)
        keys = tmp / "keys"
        make_keys(sc, keys, days=1)
        print(
            f"scenario: {args.config} ({len(sc.agents)} agents), {args.steps} lockstep steps a "
            f"run, {args.reps} round(s); credentials made once (fleet keys)"
        )
        runs: dict[str, list[Run]] = {"insecure": [], "secure": []}
        ratios: list[float] = []
        for r, order in rounds(list(runs), args.reps, "rotate"):  # the order alternates
            got: dict[str, Run] = {}
            for mode in order:
                got[mode] = fleet_up(
                    cfg, tmp / f"{mode}-{r}.mcap", keys if mode == "secure" else None
                )
                runs[mode].append(got[mode])
            same = same_trajectories(tmp / f"secure-{r}.mcap", tmp / f"insecure-{r}.mcap")
            ratio = got["secure"].rate / got["insecure"].rate
            ratios.append(ratio)
            print(
                f"  round {r + 1}: insecure {got['insecure'].rate:,.0f} steps/s, secure "
                f"{got['secure'].rate:,.0f} steps/s, ratio {ratio:.3f}; trajectories "
                f"{'identical' if same else 'DIFFERENT'}"
            )
        print(
            f"{'fleet up, lockstep':<22} {'steps/s (median)':>17} {'command wall s':>15} "
            f"{'CPU s, all processes':>21}"
        )
        for mode, rs in runs.items():
            print(
                f"  {mode:<20} {statistics.median(x.rate for x in rs):>17,.0f} "
                f"{statistics.median(x.command_s for x in rs):>15.2f} "
                f"{statistics.median(x.cpu_s for x in rs):>21.2f}"
            )
        print(
            f"secure / insecure steps/s: {statistics.median(ratios):.3f} (median of "
            f"{len(ratios)} round(s): {', '.join(f'{x:.3f}' for x in ratios)})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
