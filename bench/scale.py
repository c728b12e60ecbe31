"""How ``fleet up`` scales with the number of agents, against a bare Zenoh star of the same shape.

    python -m bench.scale [--ns 4,12,24,50,100] [--reps R] [--no-realtime] [--profile]
                          [--plot docs/scaling.png]

For each N, interleaved rep by rep (so that a busy machine hurts both alike):

  fleet up   ``fleet up CONFIG`` (lockstep, the supervisor recording to MCAP). N = 4 is
             configs/paper.toml; other N are ``fleet gen --agents N --hears all --no-leader
             --seed 0`` (everyone hears everyone). Each copy gets ``stop_when_done = false``
             and a short horizon (STEPS below). steps/s = record steps / ``summary.wall_s``
             (the world's stepping time); ready = from the spawn of ``fleet up`` to the
             supervisor's receipt of step 0's ``world/state`` (its ``/raw/`` publish time).
  bare       bench.bare_star: a router hub (the world), N client agents and a client
             supervisor that keeps a minimal record; one obs per agent per step with the same
             bytes, one cmd back, one state; same hearing lists (paper for N = 4, all else).
             ready = spawn of the hub to its step 0.

RSS: VmRSS of every agent process (the launcher's direct children; the bare agents are ours)
sampled from /proc every 0.25 s during the run; the peak of each, then max and median over
agents. CPU per step: /proc/<pid>/stat between the world's "all ready" and "done after" log
lines, summed by role (world / supervisor / agents / launcher).

Then the realtime case: N = 100 at dt = 0.05 for 60 s (``--clock realtime``, horizon 60,
``stop_when_done = false``): late % = ``summary.late`` / (N x steps). With ``--profile``:
an N = 50 run of fleet up with py-spy (``record --format raw``) on the world and the
supervisor for a few seconds of stepping; the top functions by own and total samples.

No process here opens Zenoh; every Zenoh user is a child process (subprocess, no fork);
every wait has a deadline; stragglers are ended by the pids this script started. It only
prints (and draws the plot); it asserts nothing.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import re
import secrets
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from bench.common import (
    PAPER,
    ROOT,
    ProcSampler,
    alive,
    bench_module,
    cpu_between,
    end_by_pid,
    fleet_cli,
    lockstep_copy,
    machine,
    middle,
    rounds,
    scenario_copy,
    spawn,
    tcp_endpoint,
    usable_cores,
    wait_all,
)

NS = (4, 12, 24, 50, 100)
#: steps per lockstep run, by N (a few seconds each at the goal rates)
STEPS = {4: 3000, 12: 1500, 24: 800, 50: 400, 100: 200}
#: default repetitions by N (the median is reported)
REPS = {4: 3, 12: 2, 24: 2, 50: 2, 100: 1}
#: issue 19's goals: (N, steps/s); N = 4's rate as a share of the bare star's; realtime late
#: share; start-up to step 0 at N = 100; RSS per agent
GOAL_RATE = {4: 1500.0, 50: 100.0, 100: 35.0}
GOAL_SHARE = 0.7
GOAL_LATE = 0.01
GOAL_READY_S = 4.0
GOAL_RSS_MB = 40.0
RT_N, RT_DT, RT_HORIZON = 100, 0.05, 60.0
PROFILED_AGENTS = ("agent 7", "agent 23", "agent 41")


# ---- configs ------------------------------------------------------------------------------


def make_config(n: int, steps: int, tmp: Path, dt: float | None = None, tag: str = "") -> Path:
    """The scenario for N agents, with ``steps`` steps (plus step 0), at its dt or ``dt``."""
    if n == 4:
        src = PAPER
    else:
        src = tmp / f"gen-{n}.toml"
        if not src.is_file():
            r = subprocess.run(
                fleet_cli(
                    "gen",
                    "--agents",
                    str(n),
                    "--hears",
                    "all",
                    "--no-leader",
                    "--seed",
                    "0",
                    "--out",
                    str(src),
                ),
                capture_output=True,
                text=True,
                timeout=120,
                check=False,
            )
            if r.returncode != 0:
                raise SystemExit(f"fleet gen failed: {r.stderr or r.stdout}")
    return lockstep_copy(src, tmp / f"bench-{n}{tag}.toml", steps, dt)


# ---- watching processes -------------------------------------------------------------------


def by_role(cpu: dict[str, float]) -> dict[str, float]:
    """Per process to per role: the agents' figures summed under "agent" (the zygote's with
    them: its imports are every agent's start-up, paid once)."""
    out: dict[str, float] = collections.defaultdict(float)
    for k, v in cpu.items():
        out[k.split()[0] if k.startswith("agent") or k == "zygote" else k] += v
    return dict(out)


def startup_cpu(s: ProcSampler) -> dict[str, float]:
    """CPU s of each role, summed, up to the world's "all ready" line."""
    return by_role(s.ready.cpu if s.ready is not None else {})


def agent_rss(s: ProcSampler) -> list[float]:
    """The peak sampled VmRSS of each agent process, MB."""
    return [v for k, v in s.rss_mb.items() if k.startswith("agent")]


def step_cpu_by_role(s: ProcSampler) -> dict[str, float]:
    """CPU s per wall s while stepping (between two polls inside it), by role; {} when the
    stepping phase was not seen, or was too short for two polls."""
    ready, last = s.ready, s.last
    if s.done is None or ready is None or last is None or last.t <= ready.t:
        return {}
    span = last.t - ready.t
    return by_role({k: v / span for k, v in cpu_between(ready, last).items()})


# ---- one run ------------------------------------------------------------------------------


@dataclass
class Run:
    kind: str
    n: int
    steps: int = 0
    wall_s: float = float("nan")
    ready_s: float = float("nan")
    rss: list[float] = field(default_factory=list)
    step_cpu: dict[str, float] = field(default_factory=dict)  # CPU s per wall s, stepping
    start_cpu: dict[str, float] = field(default_factory=dict)
    load: float = 0.0
    late: int | None = None
    stopped: int = 0
    rtf: float | None = None
    error: str = ""
    note: str = ""

    @property
    def rate(self) -> float:
        return self.steps / self.wall_s if self.steps and self.wall_s > 0 else float("nan")

    def cpu_ms_per_step(self, role: str) -> float:
        """ms of CPU per step: CPU s per wall s while stepping / steps per wall s."""
        return 1e3 * self.step_cpu.get(role, float("nan")) / self.rate

    @property
    def rss_max(self) -> float:
        return max(self.rss) if self.rss else float("nan")

    @property
    def rss_med(self) -> float:
        return statistics.median(self.rss) if self.rss else float("nan")


def first_state_ns(path: Path, run_id: str) -> int | None:
    from fleet.record.reader import iter_messages

    topic = f"/raw/fleet/{run_id}/world/state"
    times = [m.publish_time for t, m in iter_messages(path) if t == topic]
    return min(times) if times else None


def run_fleet(
    cfg: Path,
    n: int,
    tmp: Path,
    clock: str | None = None,
    timeout: float = 300.0,
    on_ready: Callable[[ProcSampler, Path], None] | None = None,
) -> Run:
    from fleet.record.reader import read_record

    tag = secrets.token_hex(3)
    rid = f"scale-{n}-{tag}"
    out, logs = tmp / f"up-{tag}.mcap", tmp / f"logs-{tag}"
    res = Run("fleet up", n, load=os.getloadavg()[0])
    argv = fleet_cli(
        "up", str(cfg), "--out", str(out), "--quiet", "--logs", str(logs), "--run-id", rid
    )
    if clock:
        argv += ["--clock", clock]
    with open(tmp / f"up-{tag}.log", "wb") as log:
        t_spawn = time.time_ns()
        proc = spawn(argv, stdout=log, stderr=log)
        sampler = ProcSampler(named={proc.pid: "launcher"}, parent=proc.pid, log=logs / "world.log")
        with sampler as s:
            if on_ready is not None:
                on_ready(s, logs)
            ok = wait_all([proc], timeout, [])
        if not ok:
            res.error = f"fleet up did not end within {timeout:g} s"
        end_by_pid([p for p in s.named if p != proc.pid and alive(p)])
    res.rss, res.step_cpu, res.start_cpu = agent_rss(s), step_cpu_by_role(s), startup_cpu(s)
    if not out.is_file():
        res.error = res.error or f"no record (fleet up exit {proc.returncode}); see {logs}"
        return res
    rec = read_record(out)
    sm = rec.summary
    res.steps = len(rec.steps)
    res.wall_s = float(sm.wall_s) if sm is not None and sm.wall_s is not None else float("nan")
    if sm is not None:
        res.late, res.rtf = sm.late, sm.rtf
        if sm.world_k is not None and sm.world_k + 1 != res.steps:
            res.note = f"record {res.steps} steps, world ran {sm.world_k + 1}"
    res.stopped = sum(len(st.stopped) for st in rec.steps)
    t0 = first_state_ns(out, rid)
    if t0 is not None:
        res.ready_s = (t0 - t_spawn) / 1e9
    if proc.returncode not in (0, 1):  # 1: the scenario's goals missed (short horizon)
        res.note = (res.note + "; " if res.note else "") + f"fleet up exit {proc.returncode}"
    return res


def run_bare(n: int, steps: int, tmp: Path, timeout: float = 300.0) -> Run:
    rid = f"b{secrets.token_hex(4)}"
    ep = tcp_endpoint()
    hears = "paper" if n == 4 else "all"
    common = ["--n", str(n), "--rid", rid, "--hears", hears]
    res = Run("bare", n, load=os.getloadavg()[0])
    out_path, err_path = tmp / f"{rid}.out", tmp / f"{rid}.err"
    others_path = tmp / f"{rid}-others.err"
    names: dict[int, str] = {}
    with (
        open(out_path, "wb") as out,
        open(err_path, "wb") as err,
        open(others_path, "ab") as others,
    ):
        t_spawn = time.time_ns()
        procs = [
            spawn(
                bench_module("bare_star", "hub", "--steps", str(steps), "--listen", ep, *common),
                stdout=out,
                stderr=err,
            )
        ]
        names[procs[0].pid] = "world"
        procs.append(
            spawn(
                bench_module(
                    "bare_star",
                    "sup",
                    "--steps",
                    str(steps),
                    "--connect",
                    ep,
                    "--out",
                    str(tmp / f"{rid}.rec"),
                    *common,
                ),
                stderr=others,
            )
        )
        names[procs[1].pid] = "supervisor"
        for i in range(1, n + 1):
            procs.append(
                spawn(
                    bench_module("bare_star", "agent", "--id", str(i), "--connect", ep, *common),
                    stderr=others,
                )
            )
            names[procs[-1].pid] = f"agent {i}"
        with ProcSampler(named=names, log=err_path) as s:
            if not wait_all(procs, timeout, []):
                res.error = f"bare run did not end within {timeout:g} s"
    res.rss, res.step_cpu, res.start_cpu = agent_rss(s), step_cpu_by_role(s), startup_cpu(s)
    try:
        d = json.loads(out_path.read_text().strip().splitlines()[-1])
        res.steps, res.wall_s = int(d["steps"]), float(d["wall_s"])
        res.ready_s = (int(d["first_step_ns"]) - t_spawn) / 1e9
    except (IndexError, ValueError, KeyError):
        res.error = res.error or "no result line from the hub: " + err_path.read_text()[-300:]
    if res.error:
        res.error += " | " + others_path.read_text(errors="replace")[-300:]
    with_rec = tmp / f"{rid}.rec"
    if with_rec.exists():
        with_rec.unlink()
    return res


# ---- profile ------------------------------------------------------------------------------


def pyspy() -> str | None:
    exe = Path(sys.executable).parent / "py-spy"
    return str(exe) if exe.is_file() else shutil.which("py-spy")


def _frame_name(frame: str) -> str:
    # "func (path/to/file.py:123)" -> "func (file.py)"
    m = re.match(r"(.*?) \((.*?):\d+\)$", frame.strip())
    if not m:
        return frame.strip()
    return f"{m.group(1)} ({'/'.join(Path(m.group(2)).parts[-2:])})"


def summarize_raw(paths: list[Path], top: int = 10) -> list[str]:
    own: collections.Counter[str] = collections.Counter()
    incl: collections.Counter[str] = collections.Counter()
    total = 0
    lines: list[str] = []
    for path in paths:
        with contextlib.suppress(OSError):
            lines += path.read_text(errors="replace").splitlines()
    for line in lines:
        stack, _, cnt = line.rpartition(" ")
        if not cnt.isdigit():
            continue
        c = int(cnt)
        frames = [_frame_name(f) for f in stack.split(";") if f]
        frames = [f for f in frames if not f.startswith(("process ", "thread "))]
        if not frames:
            continue
        total += c
        own[frames[-1]] += c
        for f in set(frames):
            incl[f] += c
    if not total:
        return ["  (no samples)"]
    out = [f"  {total} samples (active threads only); own time:"]
    out += [f"    {100 * v / total:5.1f}%  {k}" for k, v in own.most_common(top)]
    out.append("  total time (self + callees):")
    skip = ("<module>", "main", "run ", "_run_module", "_run_code", "run_path")
    shown = [(k, v) for k, v in incl.most_common(60) if not k.startswith(skip)][:top]
    out += [f"    {100 * v / total:5.1f}%  {k}" for k, v in shown]
    return out


def profile(tmp: Path, n: int = 50, seconds: float = 6.0) -> None:
    exe = pyspy()
    if exe is None:
        print("profile: py-spy not found (.venv/bin/pip install py-spy)")
        return
    cfg = make_config(n, 2000, tmp, tag="-prof")
    outs: dict[str, Path] = {}
    spies: list[subprocess.Popen[bytes]] = []

    def on_ready(s: ProcSampler, logs: Path) -> None:
        deadline = time.monotonic() + 120
        while s.ready is None and time.monotonic() < deadline:
            time.sleep(0.1)  # polling the sampler's view of the world log, with a deadline
        time.sleep(0.5)
        want = ("world", "supervisor", *PROFILED_AGENTS)
        targets = {v: k for k, v in s.named.items() if v in want}
        for role, pid in targets.items():
            o = tmp / f"spy-{role.replace(' ', '')}.txt"
            outs[role] = o
            spies.append(
                spawn(
                    [
                        exe,
                        "record",
                        "--pid",
                        str(pid),
                        "--duration",
                        str(int(seconds)),
                        "--rate",
                        "200",
                        "--format",
                        "raw",
                        "--nonblocking",
                        "--output",
                        str(o),
                    ]
                )
            )
        for p in spies:
            try:
                p.wait(timeout=seconds + 30)
            except subprocess.TimeoutExpired:
                end_by_pid([p.pid])

    r = run_fleet(cfg, n, tmp, on_ready=on_ready, timeout=400)
    cpu = r.step_cpu
    print(
        f"\nprofile: fleet up N = {n}, {r.rate:.0f} steps/s under py-spy (load {r.load:.1f}); "
        "CPU per step: " + ", ".join(f"{k} {r.cpu_ms_per_step(k):.2f} ms" for k in sorted(cpu))
    )
    for role in ("world", "supervisor"):
        if role in outs:
            print(f" {role}:")
            print("\n".join(summarize_raw([outs[role]])))
    print(f" {', '.join(PROFILED_AGENTS)}, together:")
    print("\n".join(summarize_raw([outs[a] for a in PROFILED_AGENTS if a in outs])))


# ---- report -------------------------------------------------------------------------------


def median_run(rs: list[Run]) -> Run:
    """The run of median rate among those without an error (else the first, or an error)."""
    good = middle([r for r in rs if not r.error], lambda r: r.rate)
    return good or (rs[0] if rs else Run("?", 0, error="no runs"))


def plot(path: Path, ns: list[int], med: dict[tuple[str, int], Run]) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for kind, style in (("fleet up", "o-"), ("bare", "s--")):
        xs = [n for n in ns if (kind, n) in med and med[(kind, n)].rate == med[(kind, n)].rate]
        ax.plot(
            xs,
            [med[(kind, n)].rate for n in xs],
            style,
            label=kind if kind == "fleet up" else "bare Zenoh star (bench/bare_star.py)",
        )
    gx = [n for n in GOAL_RATE if n in ns]
    ax.plot(gx, [GOAL_RATE[n] for n in gx], "r*", markersize=11, label="goal")
    ax.set_yscale("log")
    ax.set_xscale("log")
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.minorticks_off()
    ax.set_yticks([10, 30, 100, 300, 1000, 3000], ["10", "30", "100", "300", "1000", "3000"])
    ax.set_xlabel("agents N (one process each)")
    ax.set_ylabel("lockstep steps/s")
    ax.set_title("fleet up vs bare Zenoh, lockstep, supervisor recording")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(path))


def lockstep_runs(ns: list[int], reps: int, tmp: Path) -> dict[tuple[str, int], list[Run]]:
    """fleet up and the bare star for each N, interleaved rep by rep; each run printed."""
    runs: dict[tuple[str, int], list[Run]] = collections.defaultdict(list)
    for n in ns:
        steps = STEPS.get(n, 200)
        cfg = make_config(n, steps, tmp)
        for rep, kinds in rounds(("fleet up", "bare"), reps or REPS.get(n, 1)):
            for kind in kinds:
                r = run_fleet(cfg, n, tmp) if kind == "fleet up" else run_bare(n, steps + 1, tmp)
                runs[(kind, n)].append(r)
                print(
                    f"  N={n:3d} rep {rep + 1} {kind:8s} {r.rate:7.1f} steps/s  "
                    f"ready {r.ready_s:5.1f} s  agent RSS max {r.rss_max:5.1f} MB  "
                    f"load {r.load:4.1f}"
                    + (f"  ERROR {r.error}" if r.error else "")
                    + (f"  NOTE {r.note}" if r.note else ""),
                    flush=True,
                )
    return runs


def realtime_run(rt_rate: float, tmp: Path) -> Run:
    """N = RT_N at dt = RT_DT for RT_HORIZON s on the wall clock (``rt_rate``: the agents'
    control_rate, 0 for the config's); printed."""
    cfg = make_config(RT_N, round(RT_HORIZON / RT_DT), tmp, dt=RT_DT, tag="-rt")
    if rt_rate:
        scenario_copy(cfg, cfg, network={"control_rate": rt_rate})
    rt = run_fleet(cfg, RT_N, tmp, clock="realtime", timeout=RT_HORIZON + 300)
    rate = f" control_rate={rt_rate:g}" if rt_rate else ""
    print(
        f"  realtime N={RT_N} dt={RT_DT}{rate}: {rt.steps} steps, late {rt.late}, "
        f"stopped agent-steps {rt.stopped}, rtf {rt.rtf}, ready {rt.ready_s:.1f} s"
        + (f"  ERROR {rt.error}" if rt.error else ""),
        flush=True,
    )
    return rt


def print_rates(ns: list[int], med: dict[tuple[str, int], Run]) -> None:
    print("lockstep, supervisor recording; median run; ratio = bare / fleet (time per step)")
    print(
        f"{'N':>4} {'steps':>5} | {'fleet/s':>8} {'bare/s':>8} {'ratio':>6} | "
        f"{'ready fleet':>11} {'bare':>5} | {'RSS/agent MB: fleet max (med)':>29} {'bare':>5}"
    )
    for n in ns:
        f, b = med.get(("fleet up", n)), med.get(("bare", n))
        if f is None or b is None:
            continue
        print(
            f"{n:4d} {f.steps:5d} | {f.rate:8.1f} {b.rate:8.1f} {b.rate / f.rate:6.2f} | "
            f"{f.ready_s:10.1f}s {b.ready_s:4.1f}s | "
            f"{f.rss_max:21.1f} ({f.rss_med:4.1f}) {b.rss_max:5.1f}"
        )


def print_cpu(ns: list[int], med: dict[tuple[str, int], Run], rt: Run | None) -> None:
    print("\nCPU while stepping, ms per step (agents: all of them; µs/ag: per agent-step);")
    print("ceil = cores / (world + sup + agents): the steps/s a CPU-bound run cannot beat;")
    print("start-up: CPU s per agent process up to the world's 'all ready'. fleet | bare")
    print(
        f"{'N':>4} | {'world':>6} {'sup':>6} {'agents':>7} {'µs/ag':>6} {'ceil':>6} | "
        f"{'world':>6} {'sup':>6} {'agents':>7} {'µs/ag':>6} {'ceil':>6} | start-up s/agent"
    )
    for n in ns:
        f, b = med.get(("fleet up", n)), med.get(("bare", n))
        if f is None or b is None:
            continue

        def cols(r: Run, n: int = n) -> str:
            w, s, ag = (r.cpu_ms_per_step(k) for k in ("world", "supervisor", "agent"))
            ceil = 1e3 * usable_cores() / (w + s + ag)
            return f"{w:6.2f} {s:6.2f} {ag:7.2f} {1e3 * ag / n:6.0f} {ceil:6.0f}"

        su = [r.start_cpu.get("agent", float("nan")) / n for r in (f, b)]
        print(f"{n:4d} | {cols(f)} | {cols(b)} | {su[0]:.2f} | {su[1]:.2f}")
    if rt is not None and rt.steps:
        cmds = RT_N * rt.steps
        late = rt.late or 0
        print(
            f"realtime N={RT_N} dt={RT_DT} {RT_HORIZON:g} s: {rt.steps} steps, late "
            f"{late}/{cmds} = {100 * late / cmds:.2f}%, stopped agent-steps {rt.stopped} "
            f"({100 * rt.stopped / cmds:.2f}%), rtf {rt.rtf}, ready {rt.ready_s:.1f} s, "
            f"agent RSS max {rt.rss_max:.1f} MB"
        )
        print(
            "  realtime CPU, cores busy (CPU s per wall s): "
            + ", ".join(f"{k} {v:.2f}" for k, v in sorted(rt.step_cpu.items()))
        )


def print_goals(med: dict[tuple[str, int], Run], rt: Run | None) -> None:
    print("\ngoals:")

    def verdict(ok: bool) -> str:
        return "met    " if ok else "NOT met"

    for n, goal in GOAL_RATE.items():
        f = med.get(("fleet up", n))
        if f is not None:
            print(f"  {verdict(f.rate >= goal)} N={n} >= {goal:g} steps/s: {f.rate:.1f}")
    f, b = med.get(("fleet up", 4)), med.get(("bare", 4))
    if f is not None and b is not None:
        print(
            f"  {verdict(f.rate / b.rate >= GOAL_SHARE)} N=4 >= {GOAL_SHARE:g} x the bare "
            f"star's steps/s: {f.rate / b.rate:.2f} x"
        )
    f = med.get(("fleet up", 100))
    if f is not None:
        print(
            f"  {verdict(f.ready_s <= GOAL_READY_S)} N=100 ready <= {GOAL_READY_S:g} s: "
            f"{f.ready_s:.1f} s"
        )
    if rt is not None and rt.steps:
        share = (rt.late or 0) / (RT_N * rt.steps)
        print(
            f"  {verdict(share < GOAL_LATE)} realtime late < {100 * GOAL_LATE:g}%: "
            f"{100 * share:.2f}%"
        )
    rss = [r.rss_max for (k, _), r in med.items() if k == "fleet up" and r.rss]
    if rss:
        print(
            f"  {verdict(max(rss) <= GOAL_RSS_MB)} RSS per agent <= {GOAL_RSS_MB:g} MB: "
            f"max {max(rss):.1f} MB"
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--ns", default=",".join(map(str, NS)))
    p.add_argument("--reps", type=int, default=0, help="repetitions for every N (default by N)")
    p.add_argument("--no-realtime", action="store_true")
    p.add_argument(
        "--rt-rate",
        type=float,
        default=0.0,
        help="realtime case: set [network] control_rate (default: the config's)",
    )
    p.add_argument("--profile", action="store_true", help="py-spy the world and supervisor, N=50")
    p.add_argument("--plot", default=str(ROOT / "docs" / "scaling.png"))
    a = p.parse_args(argv)
    ns = [int(x) for x in a.ns.split(",") if x.strip()]
    up = subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    print(f"uptime before: {up}")
    print(machine())
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="scale-") as td:
        tmp = Path(td)
        runs = lockstep_runs(ns, a.reps, tmp)
        rt = None if a.no_realtime else realtime_run(a.rt_rate, tmp)
        med = {key: median_run(v) for key, v in runs.items()}
        print(
            f"({time.monotonic() - t_start:.0f} s of runs; load after "
            f"{'/'.join(f'{x:.1f}' for x in os.getloadavg())})\n"
        )
        print_rates(ns, med)
        print_cpu(ns, med, rt)
        print_goals(med, rt)
        plot(Path(a.plot), ns, med)
        print(f"plot: {a.plot}")
        if a.profile:
            profile(tmp)
    print(f"({time.monotonic() - t_start:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
