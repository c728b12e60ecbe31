"""What security costs: lockstep steps per second of ``fleet up --secure`` against ``fleet up``.

    python bench/secure_speed.py [CONFIG] [--steps 3000] [--reps 3]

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
import importlib.metadata
import math
import os
import platform
import resource
import secrets
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = ROOT / "configs" / "paper.toml"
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


def machine() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    try:
        zv = importlib.metadata.version("eclipse-zenoh")
    except importlib.metadata.PackageNotFoundError:
        zv = "not installed"
    return (
        f"machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}, {platform.system()} {platform.release()}, "
        f"eclipse-zenoh {zv}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at start"
    )


def scenario(src: Path, steps: int, dst: Path) -> Path:
    from fleet.core.config import dumps_toml

    data = tomllib.loads(src.read_text(encoding="utf-8"))
    dt = float(data.get("run", {}).get("dt", 0.01))
    data.setdefault("run", {}).update({"horizon": steps * dt, "stop_when_done": False})
    dst.write_text(dumps_toml(data), encoding="utf-8")
    return dst


def fleet_up(cfg: Path, out: Path, keys: Path | None) -> Run:
    from fleet.record.reader import read_record

    argv = [sys.executable, "-m", "fleet.cli", "up", str(cfg), "--out", str(out), "--quiet"]
    argv += ["--run-id", f"bench-{secrets.token_hex(4)}"]
    if keys is not None:
        argv += ["--secure", str(keys)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    res = subprocess.run(argv, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, check=False)
    took = time.monotonic() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the launcher waited for its workers
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    if res.returncode not in (0, 1):
        raise SystemExit(f"fleet up failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    rec = read_record(out)
    if rec.summary is None or not rec.complete:
        raise SystemExit(f"{out}: the record is incomplete\n{res.stderr}")
    mode = "secure" if keys else "insecure"
    return Run(mode, len(rec.steps), rec.summary.wall_s or 0.0, took, cpu)


def same_trajectories(a: Path, b: Path) -> bool:
    from fleet.record.reader import read_record

    ra, rb = read_record(a), read_record(b)
    keys = ("k", "t", "x", "y", "theta", "cmd", "heard", "age_steps", "stopped")
    return len(ra.steps) == len(rb.steps) and all(
        getattr(x, f) == getattr(y, f)
        for x, y in zip(ra.steps, rb.steps, strict=True)
        for f in keys
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="bench/secure_speed.py",
        description="Lockstep steps per second of fleet up --secure against fleet up, "
        "measured side by side in one run.",
    )
    p.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG), metavar="CONFIG")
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
        cfg = scenario(Path(args.config), args.steps, tmp / "bench.toml")
        sc = load_scenario(cfg)
        keys = tmp / "keys"
        make_keys(sc, keys, days=1)
        print(
            f"scenario: {args.config} ({len(sc.agents)} agents), {args.steps} lockstep steps a "
            f"run, {args.reps} round(s); credentials made once (fleet keys)"
        )
        runs: dict[str, list[Run]] = {"insecure": [], "secure": []}
        ratios: list[float] = []
        for r in range(args.reps):
            order = ["insecure", "secure"] if r % 2 == 0 else ["secure", "insecure"]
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
