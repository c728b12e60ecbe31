"""How fast ``fleet up`` steps in lockstep, against a bare Zenoh round trip of the same shape.

(Written for the OLD wire, one message per link and a peer mesh: "bare same" is that old
pattern. For the current wire (one Obs per agent per step, a router star) and for N up to 100,
use bench/scale.py with bench/bare_star.py.)

    python bench/up_speed.py [CONFIG] [--steps 3000] [--reps 3]

Four measurements, interleaved round by round (so that a busy machine hurts all of them
alike), ``--reps`` times each, median reported:

  fleet up        the real ``fleet up`` (world, supervisor, 4 agents); steps and wall time
                  from the record (``len(rec.steps)`` and ``summary.wall_s``, the world's
                  stepping time; if the record holds fewer steps than the world's log says
                  it ran, that is printed and the world's count is used); peak RSS and CPU
                  of each process (children of the launcher) polled from /proc.
  fleet no-sup    ``fleet world --no-supervisor`` and one ``fleet agent`` per agent started
                  by hand (with ``--no-supervisor`` where the build has it); timing from the
                  world's "done after step K (...), W s wall" line.
  bare same       bench/bare_echo.py: one publisher and N echoers, the same keys, message
                  count and payload sizes per step as the fleet world (see that file).
  bare minimal    bench/bare_echo.py --minimal: one message out and one back per agent.

CPU per step is read from /proc/<pid>/stat when the world (or the bare publisher) logs
"all ready" and again at "done after", so it covers the stepping phase only. On a machine
shared with other work the median moves a lot from run to run; the best run and the CPU per
step are the steadier figures. bench/up_probe.py holds the experiments behind the advice.

CONFIG (default configs/paper.toml) is copied with ``stop_when_done = false`` and a horizon
of ``--steps`` steps. No process here opens Zenoh: every Zenoh user is a child process
started with subprocess; every wait has a deadline; stragglers are ended by pid. It only
prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.metadata
import json
import os
import platform
import re
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
BENCH = Path(__file__).resolve().parent
DEFAULT_CONFIG = ROOT / "configs" / "paper.toml"
RUN_TIMEOUT_S = 90.0
GOAL_STEPS_PER_S = 1000.0
GOAL_RATIO = 2.0
DONE_RE = re.compile(r"done after step (\d+) \(([^)]*)\), ([\d.]+) s wall")
CLK_TCK = os.sysconf("SC_CLK_TCK")


# ---- processes ----------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def fleet_cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "fleet.cli", *args]


_AGENT_FLAGS: list[str] | None = None


def agent_no_sup_flags() -> list[str]:
    """``["--no-supervisor"]`` if this build's ``fleet agent`` has it (agents then do not wait
    for a supervisor's token), else ``[]``."""
    global _AGENT_FLAGS
    if _AGENT_FLAGS is None:
        out = subprocess.run(
            fleet_cli("agent", "--help"), capture_output=True, text=True, timeout=60, check=False
        ).stdout
        _AGENT_FLAGS = ["--no-supervisor"] if "--no-supervisor" in out else []
    return _AGENT_FLAGS


def _read_proc(pid: int) -> tuple[float, float, float] | None:
    """(VmHWM MB, VmRSS MB, CPU s) of a live process, or None."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    kb = {}
    for line in status.splitlines():
        if line.startswith(("VmHWM:", "VmRSS:")):
            name, val = line.split(":", 1)
            kb[name] = int(val.split()[0])
    fields = stat.rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime
    return kb.get("VmHWM", 0) / 1024, kb.get("VmRSS", 0) / 1024, cpu


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        with contextlib.suppress(OSError):
            out += [int(x) for x in f.read_text().split()]
    return out


def _role_of(pid: int) -> str:
    """world / supervisor / agent i, from a fleet child's command line."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return f"pid {pid}"
    args = [a.decode(errors="replace") for a in argv]
    for role in ("world", "supervisor", "agent"):
        if role in args:
            if role == "agent" and "--id" in args:
                return f"agent {args[args.index('--id') + 1]}"
            if role == "agent" and "--plan" in args:  # python -m agent --plan .../agent-3...
                return f"agent {Path(args[args.index('--plan') + 1]).name.split('.')[0]}"
            return role
    return f"pid {pid}"


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] not in ("Z", "X")


@dataclass
class Watch:
    """Polls peak RSS and CPU of named processes (and, optionally, a parent's children).

    With ``tail``, it also follows that log file and snapshots every process's CPU time when the
    line ``ready_mark`` and then ``done_mark`` appear: the CPU of the stepping phase alone."""

    named: dict[int, str] = field(default_factory=dict)
    parent: int | None = None
    tail: Path | None = None
    ready_mark: str = "all ready"
    done_mark: str = "done after"
    period: float = 0.05
    peak_mb: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    cpu_ready: dict[str, float] | None = None
    cpu_done: dict[str, float] | None = None
    _seen: int = 0
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def _poll(self) -> None:
        if self.parent is not None:
            for c in _children(self.parent):
                if c not in self.named:
                    self.named[c] = _role_of(c)
        now: dict[str, float] = {}
        for pid, name in list(self.named.items()):
            r = _read_proc(pid)
            if r is None:
                continue
            hwm, rss, cpu = r
            now[name] = cpu
            self.peak_mb[name] = max(self.peak_mb.get(name, 0.0), hwm, rss)
            self.cpu_s[name] = max(self.cpu_s.get(name, 0.0), cpu)
        if self.tail is not None and self.cpu_done is None:
            try:
                text = self.tail.read_text(errors="replace")
            except OSError:
                return
            if self.cpu_ready is None and self.ready_mark in text:
                self.cpu_ready = dict(now)
            if self.cpu_ready is not None and self.done_mark in text:
                self.cpu_done = dict(now)

    def stepping_cpu(self) -> dict[str, float]:
        """CPU seconds of each process between the ready and done marks ({} if not seen)."""
        if self.cpu_ready is None or self.cpu_done is None:
            return {}
        return {k: self.cpu_done[k] - self.cpu_ready.get(k, 0.0) for k in self.cpu_done}

    def __enter__(self) -> Watch:
        start_polling(self, self._poll)
        return self

    def __exit__(self, *exc: Any) -> None:
        stop_polling(self)


def start_polling(w: Any, poll: Any) -> None:
    """Call ``poll()`` every ``w.period`` s in a thread until :func:`stop_polling` (``w`` holds
    ``period``, a ``_stop`` event and a ``_thread`` slot): the process samplers' one loop."""

    def run() -> None:
        while not w._stop.is_set():
            poll()
            w._stop.wait(w.period)

    w._thread = threading.Thread(target=run, daemon=True)
    w._thread.start()


def stop_polling(w: Any) -> None:
    w._stop.set()
    if w._thread is not None:
        w._thread.join(timeout=10)


def end_by_pid(pids: list[int]) -> None:
    """SIGTERM, then SIGKILL, each process by its pid (only ones this script started)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        live = []
        for pid in pids:
            if not _alive(pid):
                continue
            try:
                os.kill(pid, sig)
                live.append(pid)
            except (ProcessLookupError, PermissionError):
                pass
        if not live:
            return
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and any(_alive(p) for p in live):
            time.sleep(0.05)  # waiting for an exit after a signal; not a readiness wait


def wait_all(
    procs: list[subprocess.Popen[bytes]], timeout: float, extra: Sequence[int] = ()
) -> bool:
    """Wait for every process by one shared deadline; on timeout end them all by pid."""
    deadline = time.monotonic() + timeout
    ok = True
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            ok = False
    if not ok:
        end_by_pid([p.pid for p in procs if p.poll() is None] + list(extra))
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)
    return ok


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

    def take(self, w: Watch) -> None:
        self.peak_mb, self.cpu_s, self.step_cpu_s = w.peak_mb, w.cpu_s, w.stepping_cpu()


def bench_config(src: Path, steps: int, dest: Path) -> Path:
    """A copy of ``src`` that runs exactly ``steps`` steps (plus step 0)."""
    import tomllib

    text = src.read_text(encoding="utf-8")
    dt = float(tomllib.loads(text)["run"]["dt"])
    text, n1 = re.subn(r"(?m)^stop_when_done\s*=.*$", "stop_when_done = false", text)
    text, n2 = re.subn(r"(?m)^horizon\s*=.*$", f"horizon = {steps * dt!r}", text)
    if not (n1 and n2):
        raise SystemExit(f"{src}: no stop_when_done / horizon line to rewrite")
    dest.write_text(text, encoding="utf-8")
    return dest


def spawn(
    argv: list[str],
    stdout: Any = subprocess.DEVNULL,
    stderr: Any = subprocess.DEVNULL,
) -> subprocess.Popen[bytes]:
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=stdout, stderr=stderr)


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
        with Watch(named={proc.pid: "launcher"}, parent=proc.pid, tail=logs / "world.log") as w:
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
    ep = f"tcp/127.0.0.1:{free_port()}"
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
                        *agent_no_sup_flags(),
                    )
                )
            )
            names[procs[-1].pid] = f"agent {i}"
        with Watch(named=names, tail=err_path) as w:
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
    """bench/bare_echo.py: one publisher and ``n`` echoers."""
    rid = f"b{secrets.token_hex(4)}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    extra = ["--minimal"] if minimal else []
    script = str(BENCH / "bare_echo.py")
    common = ["--n", str(n), "--rid", rid, *extra]
    res = Result()
    out_path = tmp / f"{rid}.out"
    err_path = tmp / f"{rid}.err"
    names: dict[int, str] = {}
    with open(out_path, "wb") as out, open(err_path, "wb") as err:
        procs = [
            spawn(
                [sys.executable, script, "pub", "--steps", str(steps), "--listen", ep, *common],
                stdout=out,
                stderr=err,
            )
        ]
        names[procs[0].pid] = "publisher"
        for i in range(1, n + 1):
            procs.append(
                spawn([sys.executable, script, "echo", "--id", str(i), "--connect", ep, *common])
            )
            names[procs[-1].pid] = f"echo {i}"
        with Watch(named=names, tail=err_path) as w:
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
    good = [r for r in rs if not r.error and r.rate == r.rate]
    if not good:
        return rs[0] if rs else Result(error="no runs")
    good.sort(key=lambda r: r.rate)
    return good[len(good) // 2]


def machine() -> str:
    try:
        zv = importlib.metadata.version("eclipse-zenoh")
    except importlib.metadata.PackageNotFoundError:
        zv = "?"
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    return (
        f"{os.cpu_count()} cores ({len(os.sched_getaffinity(0))} usable), "
        f"Python {platform.python_version()}, eclipse-zenoh {zv}, "
        f"{platform.system()} {platform.release()}, load avg {load}"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG))
    p.add_argument("--steps", type=int, default=3000, help="steps per run (default 3000)")
    p.add_argument("--reps", type=int, default=3, help="repetitions of each (default 3)")
    a = p.parse_args(argv)

    print(f"machine: {machine()}")
    kinds = ["fleet up", "fleet no-sup", "bare same", "bare minimal"]
    results: dict[str, list[Result]] = {k: [] for k in kinds}
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="up-speed-") as td:
        tmp = Path(td)
        cfg = bench_config(Path(a.config), a.steps, tmp / "bench.toml")
        from fleet.core.config import load_scenario

        n = len(load_scenario(cfg).ids)
        for rep in range(a.reps):
            for kind in kinds:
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
    print(
        f"({time.monotonic() - t_start:.0f} s in all; "
        f"machine after: {machine().rsplit(', ', 1)[-1]})"
    )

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
            cap = len(os.sched_getaffinity(0)) * steps / tot_step
            print(
                f"    CPU-bound ceiling: {len(os.sched_getaffinity(0))} cores / "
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
