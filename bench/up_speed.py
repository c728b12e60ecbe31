"""How fast ``fleet up`` steps in lockstep, against a bare Zenoh round trip of the same shape.

(Written for the OLD wire, one message per link and a peer mesh: "bare same" is that old
pattern. For the current wire (one Obs per agent per step, a router star) and for N up to 100,
use bench.scale with bench.bare_star.)

    python -m bench.up_speed [CONFIG] [--steps 3000] [--reps 3]

Four measurements, interleaved round by round (so that a busy machine hurts all of them
alike), ``--reps`` times each, median reported:

  fleet up        the real ``fleet up`` (world, supervisor, 4 agents); steps and wall time
                  from the record (``len(rec.steps)`` and ``summary.wall_s``, the world's
                  stepping time; if the record holds fewer steps than the world's log says
                  it ran, that is printed and the world's count is used); peak RSS and CPU
                  of each process (children of the launcher) polled from /proc.
  fleet no-sup    ``fleet world --no-supervisor`` and one ``fleet agent`` per agent started
                  by hand (with ``--no-supervisor``); timing from the world's "done after
                  step K (...), W s wall" line.
  bare same       bench.bare_echo: one publisher and N echoers, the same keys, message
                  count and payload sizes per step as the fleet world (see that file).
  bare minimal    bench.bare_echo --minimal: one message out and one back per agent.

CPU per step is read from /proc/<pid>/stat when the world (or the bare publisher) logs
"all ready" and again at "done after", so it covers the stepping phase only. On a machine
shared with other work the median moves a lot from run to run; the best run and the CPU per
step are the steadier figures.

CONFIG (default configs/paper.toml) is copied with ``stop_when_done = false`` and a horizon
of ``--steps`` steps. No process here opens Zenoh: every Zenoh user is a child process
started with subprocess; every wait has a deadline; stragglers are ended by pid. It only
prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import secrets
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from bench.common import (
    DONE_RE,
    PAPER,
    ProcSampler,
    bench_module,
    cpu_between,
    end_by_pid,
    fleet_cli,
    load_average,
    lockstep_copy,
    machine,
    middle,
    rounds,
    spawn,
    tcp_endpoint,
    usable_cores,
    wait_all,
)

RUN_TIMEOUT_S = 90.0
GOAL_STEPS_PER_S = 1000.0
GOAL_RATIO = 2.0
#: how often the processes' /proc entries are sampled (s)
PERIOD_S = 0.05


# ---- the four measurements ----------------------------------------------------------------


@dataclass
class Result:
    steps: int = 0
    wall_s: float = float("nan")
    peak_mb: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)  # whole life, start-up included
    step_cpu_s: dict[str, float] = field(default_factory=dict)  # stepping phase only
    error: str = ""
    note: str = ""

    @property
    def rate(self) -> float:
        return self.steps / self.wall_s if self.steps and self.wall_s > 0 else float("nan")

    def take(self, w: ProcSampler) -> None:
        """The sampler's peaks and CPU, and the CPU between the ready and the done lines."""
        self.peak_mb, self.cpu_s = w.peak_mb, w.cpu_s
        self.step_cpu_s = cpu_between(w.ready, w.done)


def run_fleet_up(cfg: Path, tmp: Path) -> Result:
    """``fleet up``; the world's log (kept with --logs) marks the stepping phase."""
    from fleet.record.reader import read_record

    tag = secrets.token_hex(3)
    out = tmp / f"up-{tag}.mcap"
    logs = tmp / f"logs-{tag}"
    res = Result()
    with open(tmp / f"up-{tag}.log", "wb") as log:
        proc = spawn(
            fleet_cli("up", str(cfg), "--out", str(out), "--quiet", "--logs", str(logs)),
            stdout=log,
            stderr=log,
        )
        with ProcSampler(
            named={proc.pid: "launcher"}, parent=proc.pid, log=logs / "world.log", period=PERIOD_S
        ) as w:
            ok = wait_all([proc], RUN_TIMEOUT_S)
        if not ok:
            end_by_pid(list(w.named))
            res.error = f"fleet up did not end within {RUN_TIMEOUT_S:g} s"
    res.take(w)
    if out.is_file():
        rec = read_record(out)
        summary = rec.summary
        res.steps = len(rec.steps)
        wall = summary.wall_s if summary is not None else None
        res.wall_s = float("nan") if wall is None else float(wall)
        try:
            m = DONE_RE.search((logs / "world.log").read_text(errors="replace"))
        except OSError:
            m = None
        if m and int(m.group(1)) + 1 != res.steps:
            # the world's wall time covers the steps it ran, not those the record holds
            res.note = (
                f"record holds {res.steps} steps, the world ran {int(m.group(1)) + 1} "
                f"({m.group(2)}; summary reason {summary.reason if summary else None!r}); "
                "rate from the world's count"
            )
            res.steps = int(m.group(1)) + 1
    elif not res.error:
        res.error = f"no record (fleet up exit {proc.returncode})"
    return res


def run_fleet_nosup(cfg: Path, tmp: Path) -> Result:
    """``fleet world --no-supervisor`` and the agents, by hand."""
    from fleet.core.config import load_scenario

    ids = load_scenario(cfg).ids
    rid = f"bench-{secrets.token_hex(4)}"
    ep = tcp_endpoint()
    err_path = tmp / f"{rid}-world.err"
    res = Result()
    names: dict[int, str] = {}
    with open(err_path, "wb") as werr:
        procs = [
            spawn(
                fleet_cli("world", str(cfg), "--run-id", rid, "--listen", ep, "--no-supervisor"),
                stderr=werr,
            )
        ]
        names[procs[0].pid] = "world"
        for i in ids:
            procs.append(
                spawn(
                    fleet_cli(
                        "agent",
                        str(cfg),
                        "--id",
                        str(i),
                        "--run-id",
                        rid,
                        "--connect",
                        ep,
                        "--listen",
                        "tcp/127.0.0.1:0",
                        "--no-supervisor",
                    )
                )
            )
            names[procs[-1].pid] = f"agent {i}"
        with ProcSampler(named=names, log=err_path, period=PERIOD_S) as w:
            if not wait_all(procs, RUN_TIMEOUT_S):
                res.error = f"world/agents did not end within {RUN_TIMEOUT_S:g} s"
    res.take(w)
    m = DONE_RE.search(err_path.read_text(errors="replace"))
    if m:
        res.steps = int(m.group(1)) + 1
        res.wall_s = float(m.group(3))
    elif not res.error:
        res.error = "no 'done after step' line from the world"
    return res


def run_bare(n: int, steps: int, minimal: bool, tmp: Path) -> Result:
    """bench.bare_echo: one publisher and ``n`` echoers."""
    rid = f"b{secrets.token_hex(4)}"
    ep = tcp_endpoint()
    extra = ["--minimal"] if minimal else []
    common = ["--n", str(n), "--rid", rid, *extra]
    res = Result()
    out_path = tmp / f"{rid}.out"
    err_path = tmp / f"{rid}.err"
    names: dict[int, str] = {}
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        procs = [
            spawn(
                bench_module("bare_echo", "pub", "--steps", str(steps), "--listen", ep, *common),
                stdout=out,
                stderr=err,
            )
        ]
        names[procs[0].pid] = "publisher"
        for i in range(1, n + 1):
            procs.append(
                spawn(bench_module("bare_echo", "echo", "--id", str(i), "--connect", ep, *common))
            )
            names[procs[-1].pid] = f"echo {i}"
        with ProcSampler(named=names, log=err_path, period=PERIOD_S) as w:
            if not wait_all(procs, RUN_TIMEOUT_S):
                res.error = f"bare run did not end within {RUN_TIMEOUT_S:g} s"
    res.take(w)
    try:
        d = json.loads(out_path.read_text().strip().splitlines()[-1])
        res.steps, res.wall_s = int(d["steps"]), float(d["wall_s"])
    except (IndexError, ValueError, KeyError):
        res.error = res.error or "no result line from the publisher"
    return res


# ---- report -------------------------------------------------------------------------------


def median_result(rs: list[Result]) -> Result:
    """The run of median rate among those without an error (else the first, or an error)."""
    good = middle([r for r in rs if not r.error], lambda r: r.rate)
    return good or (rs[0] if rs else Result(error="no runs"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("config", nargs="?", default=str(PAPER))
    p.add_argument("--steps", type=int, default=3000, help="steps per run (default 3000)")
    p.add_argument("--reps", type=int, default=3, help="repetitions of each (default 3)")
    a = p.parse_args(argv)

    print(machine())
    kinds = ["fleet up", "fleet no-sup", "bare same", "bare minimal"]
    results: dict[str, list[Result]] = {k: [] for k in kinds}
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="up-speed-") as td:
        tmp = Path(td)
        cfg = lockstep_copy(Path(a.config), tmp / "bench.toml", a.steps)
        from fleet.core.config import load_scenario

        n = len(load_scenario(cfg).ids)
        for rep, order in rounds(kinds, a.reps):
            for kind in order:
                if kind == "fleet up":
                    r = run_fleet_up(cfg, tmp)
                elif kind == "fleet no-sup":
                    r = run_fleet_nosup(cfg, tmp)
                else:
                    r = run_bare(n, a.steps, kind == "bare minimal", tmp)
                results[kind].append(r)
                print(
                    f"  rep {rep + 1} {kind:13s} {r.rate:8.0f} steps/s"
                    f"  ({r.steps} steps in {r.wall_s:.2f} s)"
                    + (f"  ERROR {r.error}" if r.error else "")
                    + (f"  NOTE {r.note}" if r.note else ""),
                    flush=True,
                )
    print(f"({time.monotonic() - t_start:.0f} s in all; machine after: {load_average()})")

    med = {k: median_result(v) for k, v in results.items()}
    print()
    print(f"lockstep steps/s ({a.steps} steps, {n} agents), median of {a.reps}, and the best run")
    print("(the best run is the one least slowed by anything else on the machine):")
    for k in kinds:
        rates = ", ".join(f"{r.rate:.0f}" for r in results[k])
        best = max((r.rate for r in results[k] if r.rate == r.rate), default=float("nan"))
        print(f"  {k:13s} {med[k].rate:7.0f}  best {best:5.0f}   (runs: {rates})")
    up, nosup = med["fleet up"].rate, med["fleet no-sup"].rate
    bare, bmin = med["bare same"].rate, med["bare minimal"].rate
    print()
    print(f"ratios of time per step (goal: fleet up within {GOAL_RATIO:g}x of bare same):")
    for k, rate in (("fleet up", up), ("fleet no-sup", nosup)):
        print(f"  {k:13s} / bare same {bare / rate:5.2f}x    / bare minimal {bmin / rate:5.2f}x")
    print(f"  fleet up / fleet no-sup {nosup / up:5.2f}x   (what the supervisor costs)")
    print()
    print(
        f"goal >= {GOAL_STEPS_PER_S:g} steps/s through fleet up: "
        f"{'met' if up >= GOAL_STEPS_PER_S else 'NOT met'} ({up:.0f} steps/s)"
    )
    print(
        f"goal within {GOAL_RATIO:g}x of the bare same-pattern round trip: "
        f"{'met' if bare / up <= GOAL_RATIO else 'NOT met'} ({bare / up:.2f}x)"
    )
    print()
    print("per process, median run: peak RSS; CPU per step while stepping (between the world's")
    print("'all ready' and 'done' lines); CPU over the whole life, start-up and exit included")
    for k in kinds:
        m = med[k]
        if not m.peak_mb:
            continue
        steps = max(m.steps, 1)
        print(f"  {k}:")
        for name in sorted(m.peak_mb, key=_order):
            st = m.step_cpu_s.get(name)
            per = f"{1e6 * st / steps:6.0f} µs/step" if st is not None else "      - µs/step"
            print(f"    {name:11s} {m.peak_mb[name]:6.1f} MB  {per}  {m.cpu_s.get(name, 0):6.2f} s")
        tot_step = sum(m.step_cpu_s.values())
        print(
            f"    {'all':11s} {sum(m.peak_mb.values()):6.1f} MB  "
            f"{1e6 * tot_step / steps:6.0f} µs/step  {sum(m.cpu_s.values()):6.2f} s"
        )
        if tot_step > 0:
            cap = usable_cores() * steps / tot_step
            print(
                f"    CPU-bound ceiling: {usable_cores()} cores / "
                f"{1e6 * tot_step / steps:.0f} µs per step = {cap:.0f} steps/s "
                f"(this run: {m.rate:.0f})"
            )
    return 0


def _order(name: str) -> tuple[int, str]:
    for n, p in enumerate(("pid", "launcher", "world", "publisher", "supervisor", "agent", "echo")):
        if name.startswith(p):
            return n, name.rjust(12)
    return 9, name


if __name__ == "__main__":
    sys.exit(main())
