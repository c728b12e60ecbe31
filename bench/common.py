"""What the benchmarks share: machine facts, /proc samplers, processes, ports, interleaved runs.

* **Machine facts**: :func:`machine`, the one line every benchmark prints first.
* **/proc**: a process's RSS and CPU time (:func:`proc_stat`, :func:`proc_cpu`), its children and
  its tree, its start time, :class:`Tracker` (every process started and its descendants, and
  which are left), its role in a fleet run (:func:`role_of`), and :class:`ProcSampler`, which polls
  a set of processes (and a parent's children) in a thread and snapshots their CPU time when a
  log shows the stepping phase's first and last lines.
* **Processes**: :func:`spawn` (from the repository's root, so that ``-m bench.<name>`` and
  ``-m fleet.cli`` import), :func:`wait_all` by one deadline, :func:`end_by_pid` and
  :func:`end_groups`, which end only what this process started, :func:`run_timed` (a command's
  wall and CPU time), :func:`tcp_endpoint` (a free port, by ``fleet``'s own rule).
* **Interleaved runs**: :func:`rounds` (A, B, A, B ...: drift and the machine's other load hit
  every variant alike), :func:`run_interleaved` for timed blocks, and medians and ratios.
* **Scenarios**: :func:`scenario_copy` and :func:`lockstep_copy`, a config with tables changed.
* **The bare Zenoh floors** (``bench.bare_echo``, ``bench.bare_star``): their session config,
  SIGTERM as an exit, and the waits for tokens and answers.

Nothing here opens a Zenoh session or keeps state between calls; only the standard library and
``fleet`` are imported at module level (``zenoh`` inside :func:`bare_config`).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib.metadata
import json
import math
import os
import platform
import queue
import random
import re
import resource
import signal
import statistics
import subprocess
import sys
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TypeVar

from fleet.core.config import dumps_toml
from fleet.core.errors import BadInputError
from fleet.net.session import free_tcp_port

T = TypeVar("T")

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "configs" / "paper.toml"
CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
#: the world's last line of a run: "done after step K (reason), W s wall, ..."
DONE_RE = re.compile(r"done after step (\d+) \(([^)]*)\), ([\d.]+) s wall")
#: the versions every machine line gives (a script adds its own)
PACKAGES = ("numpy", "numba", "eclipse-zenoh")


# ---- machine facts --------------------------------------------------------------------------


def version(package: str) -> str:
    """An installed distribution's version, or "not installed"."""
    try:
        return importlib.metadata.version(package)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else what :mod:`platform` knows."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text(errors="replace").splitlines():
            name, _, value = line.partition(":")
            if name.strip() == "model name" and value.strip():
                return value.strip()
    return platform.processor() or platform.machine()


def load_average() -> str:
    """``load average 1.00 0.90 0.80`` (1, 5 and 15 minutes), or ``nan`` where unknown."""
    load = os.getloadavg() if hasattr(os, "getloadavg") else (math.nan,) * 3
    return "load average " + " ".join(f"{x:.2f}" for x in load)


def usable_cores() -> int:
    """The cores this process may run on (its affinity), else all of them."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def machine(*packages: str) -> str:
    """The machine facts, one line: cores, CPU, Python, OS, load average, the versions of
    numpy, numba, eclipse-zenoh and ``packages``, and the date (UTC)."""
    names = [*PACKAGES, *(p for p in packages if p not in PACKAGES)]
    versions = ", ".join(f"{p} {version(p)}" for p in names)
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return (
        f"machine: {os.cpu_count()} cores ({usable_cores()} usable), {cpu_model()}, "
        f"Python {platform.python_version()} ({platform.python_implementation()}), "
        f"{platform.system()} {platform.release()}, {load_average()} at start; {versions}; "
        f"{now}"
    )


# ---- /proc ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class ProcStat:
    """A live process's memory (peak and current resident set, MB) and CPU time (s)."""

    hwm_mb: float
    rss_mb: float
    cpu_s: float


def _stat(pid: int) -> list[str] | None:
    """The fields of /proc/<pid>/stat after the command name (state first), or None."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rsplit(")", 1)[1].split()


def proc_cpu(pid: int) -> float:
    """utime + stime of a live process, in seconds (0 if it is gone)."""
    fields = _stat(pid)
    return (int(fields[11]) + int(fields[12])) / CLK_TCK if fields else 0.0


def proc_stat(pid: int) -> ProcStat | None:
    """VmHWM, VmRSS and CPU time of a live process, or None."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    fields = _stat(pid)
    if fields is None:
        return None
    kb: dict[str, int] = {}
    for line in status.splitlines():
        if line.startswith(("VmHWM:", "VmRSS:")):
            name, val = line.split(":", 1)
            kb[name] = int(val.split()[0])
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK
    return ProcStat(kb.get("VmHWM", 0) / 1024, kb.get("VmRSS", 0) / 1024, cpu)


def alive(pid: int) -> bool:
    """Is the process there and not a zombie?"""
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")


def children(pid: int) -> list[int]:
    """The direct children of a process (none if it is gone)."""
    out: list[int] = []
    for f in Path(f"/proc/{pid}/task").glob("*/children"):
        with contextlib.suppress(OSError, ValueError):
            out += [int(x) for x in f.read_text().split()]
    return out


def tree(pids: Sequence[int]) -> set[int]:
    """The processes and all their descendants."""
    out: set[int] = set()
    todo = list(pids)
    while todo:
        pid = todo.pop()
        if pid not in out:
            out.add(pid)
            todo.extend(children(pid))
    return out


def role_of(pid: int) -> str:
    """world / supervisor / agent i / zygote, from a fleet child's command line (else
    ``pid N``), or for an agent forked by the zygote (agent/zygote.py), its name."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return f"pid {pid}"
    args = [a.decode(errors="replace") for a in argv]
    if "agent.zygote" in args:  # the zygote, or an agent forked from it (named "agent i")
        try:
            comm = Path(f"/proc/{pid}/comm").read_text().strip()
        except OSError:
            return f"pid {pid}"
        return comm if comm.startswith("agent ") else "zygote"
    for role in ("world", "supervisor", "agent"):
        if role in args:
            if role == "agent" and "--id" in args:
                return f"agent {args[args.index('--id') + 1]}"
            if role == "agent" and "--plan" in args:  # python -m agent --plan .../agent-3...
                plan = Path(args[args.index("--plan") + 1]).name
                return f"agent {plan.split('.')[0].removeprefix('agent-')}"
            return role
    return f"pid {pid}"


def start_time(pid: int) -> int | None:
    """A process's start time (clock ticks since boot), to tell a reused pid apart; None if
    it is gone."""
    fields = _stat(pid)
    return int(fields[19]) if fields else None


class Tracker:
    """Every process started from here (by :func:`spawn`, each in a session of its own) and
    every descendant of one seen since, polled in a thread while entered: :meth:`left` names
    those still there once they should all be gone, and :meth:`end` ends them, by process
    group and by pid, never by name."""

    def __init__(self, period: float = 0.2) -> None:
        self.period = period
        self.started: list[subprocess.Popen[Any]] = []
        self.seen: dict[int, int] = {}  # pid -> start time
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def add(self, p: subprocess.Popen[Any]) -> subprocess.Popen[Any]:
        with self._lock:
            self.started.append(p)
        self.poll()
        return p

    def poll(self) -> None:
        with self._lock:
            roots = [p.pid for p in self.started if p.poll() is None]
        for pid in tree(roots):
            st = start_time(pid)
            if st is not None:
                with self._lock:
                    self.seen.setdefault(pid, st)

    def left(self) -> list[int]:
        """The processes seen that still exist (a zombie of ours not reaped counts)."""
        self.poll()
        with self._lock:
            seen = dict(self.seen)
        return sorted(p for p, st in seen.items() if start_time(p) == st and alive(p))

    def end(self) -> None:
        """SIGKILL what is left: each started process's group, then each pid seen."""
        for p in self.started:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(p.pid, signal.SIGKILL)
        for pid in self.left():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGKILL)
        for p in self.started:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)

    def __enter__(self) -> Tracker:
        def run() -> None:
            while not self._stop.wait(self.period):
                self.poll()

        self._thread = threading.Thread(target=run, name="tracker", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)


@dataclass(frozen=True)
class Snapshot:
    """Every sampled process's CPU seconds at one poll, and when (``time.monotonic``)."""

    t: float
    cpu: dict[str, float]


class ProcSampler:
    """Polls named processes (and a parent's direct children, named by :func:`role_of`) every
    ``period`` s in a thread, while it is entered: the peak of each one's sampled VmRSS
    (``rss_mb``), of VmHWM and VmRSS (``peak_mb``), its CPU seconds (``cpu_s``).

    With ``log``, it also reads that file at each poll, for the stepping phase: ``ready`` is
    the first poll after ``ready_mark`` appears (and before ``done_mark``), ``done`` the first
    poll after ``done_mark`` appears, and ``last`` the last poll before it (both inside the
    phase, so no exit work is counted)."""

    def __init__(
        self,
        named: Mapping[int, str] | None = None,
        parent: int | None = None,
        log: Path | None = None,
        period: float = 0.25,
        ready_mark: str = "all ready",
        done_mark: str = "done after",
    ) -> None:
        self.named: dict[int, str] = dict(named or {})
        self.parent = parent
        self.log = log
        self.period = period
        self.ready_mark, self.done_mark = ready_mark, done_mark
        self.rss_mb: dict[str, float] = {}
        self.peak_mb: dict[str, float] = {}
        self.cpu_s: dict[str, float] = {}
        self.ready: Snapshot | None = None
        self.last: Snapshot | None = None
        self.done: Snapshot | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _name_children(self) -> None:
        if self.parent is None:
            return
        kids = [(c, False) for c in children(self.parent)]
        kids += [(g, True) for c, _ in kids if self.named.get(c) == "zygote" for g in children(c)]
        for c, forked in kids:
            old = self.named.get(c)
            if old is None or old.startswith("pid"):
                # "pid N" until the child has exec'd its role's command line (or, forked by
                # the zygote, taken its name); what was sampled before that was not the role
                new = role_of(c)
                self.named[c] = new = f"pid {c}" if forked and new == "zygote" else new
                if old is not None and new != old:
                    for d in (self.rss_mb, self.peak_mb, self.cpu_s):
                        d.pop(old, None)

    def poll(self) -> None:
        self._name_children()
        now: dict[str, float] = {}
        for pid, name in list(self.named.items()):
            st = proc_stat(pid)
            if st is None:
                continue
            now[name] = st.cpu_s
            self.rss_mb[name] = max(self.rss_mb.get(name, 0.0), st.rss_mb)
            self.peak_mb[name] = max(self.peak_mb.get(name, 0.0), st.hwm_mb, st.rss_mb)
            self.cpu_s[name] = max(self.cpu_s.get(name, 0.0), st.cpu_s)
        if self.log is None or self.done is not None:
            return
        try:
            text = self.log.read_text(errors="replace")
        except OSError:
            return
        snap = Snapshot(time.monotonic(), now)
        if self.ready is None:
            if self.ready_mark in text and self.done_mark not in text:
                self.ready = self.last = snap
        elif self.done_mark in text:
            self.done = snap
        else:
            self.last = snap

    def __enter__(self) -> ProcSampler:
        def run() -> None:
            while not self._stop.is_set():
                self.poll()
                self._stop.wait(self.period)

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self.poll()  # a last look at the log: the done line may have come after the last poll


def cpu_between(a: Snapshot | None, b: Snapshot | None) -> dict[str, float]:
    """CPU seconds of each process of ``b`` since ``a`` ({} if either is missing)."""
    if a is None or b is None:
        return {}
    return {k: v - a.cpu.get(k, 0.0) for k, v in b.cpu.items()}


# ---- processes ------------------------------------------------------------------------------


def fleet_cli(*args: str) -> list[str]:
    """The command line of ``fleet ARGS`` through this Python."""
    return [sys.executable, "-m", "fleet.cli", *args]


def bench_module(name: str, *args: str) -> list[str]:
    """The command line of ``python -m bench.NAME ARGS`` (run with :func:`spawn`, from the root)."""
    return [sys.executable, "-m", f"bench.{name}", *args]


def spawn(
    argv: list[str],
    stdout: Any = subprocess.DEVNULL,
    stderr: Any = subprocess.DEVNULL,
    env: Mapping[str, str] | None = None,
    new_session: bool = False,
) -> subprocess.Popen[bytes]:
    """Start a process from the repository's root, stdin closed (never forked after a Zenoh
    session: ``subprocess`` execs). ``new_session``: in a process group of its own, to be
    ended with :func:`end_groups`."""
    return subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=stderr,
        cwd=ROOT,
        env=None if env is None else dict(env),
        start_new_session=new_session,
    )


def end_by_pid(pids: Sequence[int], grace: float = 3.0) -> None:
    """SIGTERM, then SIGKILL, each process by its pid (only ones this script started), waiting
    up to ``grace`` s after each signal for them to go."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        live = []
        for pid in pids:
            if not alive(pid):
                continue
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, sig)
                live.append(pid)
        if not live:
            return
        deadline = time.monotonic() + grace
        while time.monotonic() < deadline and any(alive(p) for p in live):
            time.sleep(0.05)  # waiting for an exit after a signal; not a readiness wait


def wait_all(
    procs: Sequence[subprocess.Popen[Any]], timeout: float, extra: Sequence[int] = ()
) -> bool:
    """Wait for every process by one shared deadline; on timeout end them (and ``extra``) by
    pid. Whether all ended in time."""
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


def end_groups(procs: Sequence[subprocess.Popen[Any]], timeout: float) -> None:
    """End processes started with ``new_session`` by their process groups, last first: SIGTERM,
    up to ``timeout`` s each, then SIGKILL; then SIGKILL each group once more, for a child
    that outlived its parent (the group is still the one this script made)."""
    for p in reversed(procs):
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
    for p in reversed(procs):
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(p.pid, signal.SIGKILL)


def children_cpu() -> float:
    """User + system seconds of this process's reaped children so far."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ch.ru_utime + ch.ru_stime


@dataclass(frozen=True)
class Ran:
    """A finished command: its exit code, its output (when captured), its wall time and the
    CPU time of all its processes (those it waited for)."""

    returncode: int
    stdout: str
    stderr: str
    wall_s: float
    cpu_s: float


def run_timed(argv: list[str], timeout: float, capture: bool = False) -> Ran:
    """Run a command from the repository's root to its end (killed, and TimeoutExpired raised,
    after ``timeout`` s); its output is captured or thrown away."""
    out = subprocess.PIPE if capture else subprocess.DEVNULL
    before = children_cpu()
    t0 = time.perf_counter()
    res = subprocess.run(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=out,
        stderr=out,
        text=True,
        timeout=timeout,
        check=False,
        cwd=ROOT,
    )
    wall = time.perf_counter() - t0
    cpu = children_cpu() - before
    return Ran(res.returncode, res.stdout or "", res.stderr or "", wall, cpu)


def tcp_endpoint() -> str:
    """``tcp/127.0.0.1:PORT`` on a port free now, drawn below the ephemeral range (fleet's
    ``free_tcp_port``: the run's ``:0`` listeners cannot take it before its listener opens)."""
    return f"tcp/127.0.0.1:{free_tcp_port()}"


# ---- interleaved runs -----------------------------------------------------------------------


def rounds(names: Sequence[T], reps: int, order: str = "same") -> Iterator[tuple[int, list[T]]]:
    """The rounds of an interleaved run: ``(rep, names in that round's order)``, every name once
    a round. ``same``: A B C, A B C; ``rotate``: A B C, B C A, C A B (none always first or
    last); ``shuffle``: an order drawn from a generator seeded by the round's number."""
    if order not in ("same", "rotate", "shuffle"):
        raise BadInputError(f"rounds: unknown order {order!r} (same, rotate or shuffle)")
    for rep in range(reps):
        this = list(names)
        if order == "rotate" and this:
            k = rep % len(this)
            this = this[k:] + this[:k]
        elif order == "shuffle":
            random.Random(rep).shuffle(this)
        yield rep, this


@dataclass(frozen=True)
class Timing:
    """Medians over timed blocks of a unit of work (a call, a message), by the wall clock and
    by the process's CPU time, in the caller's unit (``run_interleaved``'s ``unit``)."""

    wall: float
    cpu: float

    def by(self, clock: str) -> float:
        return self.cpu if clock == "cpu" else self.wall


def add_clock_option(ap: argparse.ArgumentParser) -> None:
    """``--clock cpu|wall``: the clock of a table of timed blocks and its ratios."""
    ap.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="the clock of the table and its ratios (default cpu: the process's CPU time)",
    )


def run_interleaved(
    blocks: Mapping[str, Callable[[], int]], reps: int, unit: float = 1e6
) -> dict[str, Timing]:
    """Time ``reps`` calls of each block, interleaved (A, B, A, B ...); a block returns the
    units of work it did. The medians of the time a unit, in seconds times ``unit``
    (1e6: µs, 1e9: ns)."""
    wall: dict[str, list[float]] = {name: [] for name in blocks}
    cpu: dict[str, list[float]] = {name: [] for name in blocks}
    for _, names in rounds(list(blocks), reps):
        for name in names:
            w0, c0 = time.perf_counter(), time.process_time()
            n = blocks[name]()
            w, c = time.perf_counter() - w0, time.process_time() - c0
            wall[name].append(unit * w / n)
            cpu[name].append(unit * c / n)
    return {n: Timing(statistics.median(wall[n]), statistics.median(cpu[n])) for n in blocks}


def median_ratio(num: Sequence[float], den: Sequence[float]) -> float:
    """The median of the paired ratios ``num[i] / den[i]`` (pairs with ``den[i] <= 0`` left out;
    NaN if none is left)."""
    ratios = [n / d for n, d in zip(num, den, strict=True) if d > 0]
    return statistics.median(ratios) if ratios else math.nan


def middle(items: Sequence[T], key: Callable[[T], float]) -> T | None:
    """The item of median ``key`` (the upper one of an even count) among those whose key is a
    number (not NaN), or None."""
    good = sorted((x for x in items if not math.isnan(key(x))), key=key)
    return good[len(good) // 2] if good else None


# ---- scenarios ------------------------------------------------------------------------------


def scenario_copy(src: Path, dest: Path, **tables: Mapping[str, Any]) -> Path:
    """``src``'s scenario with the keys of some tables set (``run={"horizon": 3.0}``; a table
    it does not have is added), written to ``dest``."""
    doc = tomllib.loads(src.read_text(encoding="utf-8"))
    for name, values in tables.items():
        doc.setdefault(name, {}).update(values)
    dest.write_text(dumps_toml(doc), encoding="utf-8")
    return dest


def lockstep_copy(src: Path, dest: Path, steps: int, dt: float | None = None) -> Path:
    """A copy of ``src`` that runs exactly ``steps`` steps (plus step 0) to its horizon
    (``stop_when_done = false``), at its own dt or at ``dt``."""
    run = tomllib.loads(src.read_text(encoding="utf-8")).get("run", {})
    step = float(run.get("dt", 0.01)) if dt is None else dt
    changes: dict[str, Any] = {"horizon": steps * step, "stop_when_done": False}
    if dt is not None:
        changes["dt"] = dt
    return scenario_copy(src, dest, run=changes)


# ---- the bare Zenoh floors ------------------------------------------------------------------

#: how a bare client or peer retries its connection
RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}


def bare_config(
    mode: str, listen: Sequence[str], connect: Sequence[str], connect_timeout_ms: int | None = None
) -> Any:
    """A ``zenoh.Config`` as fleet makes one: ``mode``, multicast scouting off, explicit
    listen and connect endpoints (with retries)."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if connect_timeout_ms is not None:
            c.insert_json5("connect/timeout_ms", json.dumps(connect_timeout_ms))
        c.insert_json5("connect/retry", json.dumps(RETRY))
    return c


def _exit(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """SIGTERM raises SystemExit (Python's default skips cleanup), so every ``with`` session
    is closed on the way out."""
    signal.signal(signal.SIGTERM, _exit)


def await_tokens(
    events: queue.SimpleQueue[tuple[str, str]], want: set[str], timeout: float
) -> set[str]:
    """Take liveliness events ``(kind, key)`` until every key of ``want`` has been PUT, or
    ``timeout`` s; the keys still missing (other events are passed over)."""
    seen: set[str] = set()
    deadline = time.monotonic() + timeout
    while not want <= seen:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            kind, key = events.get(timeout=left)
        except queue.Empty:
            break
        if "PUT" in kind:
            seen.add(key)
    return want - seen


def await_answers(
    answers: queue.SimpleQueue[bytes],
    n: int,
    k: int,
    step_of: Callable[[bytes], int],
    timeout: float,
) -> int:
    """Take answers until ``n`` of step ``k`` are in, or ``timeout`` s; how many came (answers
    of other steps are passed over)."""
    got = 0
    deadline = time.monotonic() + timeout
    while got < n:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        try:
            data = answers.get(timeout=left)
        except queue.Empty:
            break
        if step_of(data) == k:
            got += 1
    return got
