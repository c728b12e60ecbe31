"""Helpers for the multi-process system tests: processes, /proc, configs and records.

Every process a test starts goes through :class:`Procs`, which starts it in its own session
(so its process group is its pid), remembers it and every descendant seen while waiting, and
at teardown ends what is left of them, by process group and by pid, never by name.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from fleet.core.config import dumps_toml
from fleet.core.errors import RecordError
from fleet.core.wire import Event
from fleet.record.format import TOPIC_STEPS
from fleet.record.reader import RecordData, read_record

ROOT = Path(__file__).resolve().parents[2]
CONFIGS = ROOT / "configs"
PAPER = CONFIGS / "paper.toml"
COLLISION = CONFIGS / "collision.toml"
OUT_OF_RANGE = CONFIGS / "out_of_range.toml"
LOSSY = CONFIGS / "lossy.toml"
MEDIUM = CONFIGS / "medium.toml"
WAREHOUSE = CONFIGS / "warehouse.toml"
LOSSY_COLLISION = CONFIGS / "lossy_collision.toml"
FAKE_AGENT = Path(__file__).resolve().with_name("fake_agent.py")

_script = shutil.which("fleet", path=str(Path(sys.executable).parent))
#: the installed console script (or the module when the script is missing)
FLEET = [_script] if _script else [sys.executable, "-m", "fleet.cli"]

#: the per-step columns a networked lockstep run need not reproduce: its real-time factor
#: and late commands (and the laws' errors, whose words may differ); every other column of
#: the record's steps (fleet.record.columns) it must, exactly
NOT_REPRODUCED = ("rtf", "late", "errors")
#: the events a lockstep run must reproduce exactly (step, kind, agents, detail, value, ...)
SAME_EVENTS = ("goal_reached", "violation", "link_drop", "link_restored")

T = TypeVar("T")


# ---- waiting -------------------------------------------------------------------------------


def wait_for(
    what: str,
    probe: Callable[[], T | None],
    timeout: float,
    interval: float = 0.05,
    alive: Callable[[], str | None] | None = None,
) -> T:
    """Poll ``probe`` until it returns something other than None/False, or fail at the deadline.

    ``alive`` (optional) returns a reason to stop waiting early (e.g. the process died).
    """
    deadline = time.monotonic() + timeout
    while True:
        got = probe()
        if got is not None and got is not False:
            return got
        if alive is not None:
            why = alive()
            if why:
                raise AssertionError(f"gave up waiting for {what}: {why}")
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)  # polling a condition with a deadline, not a fixed sleep


# ---- /proc -----------------------------------------------------------------------------------


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, start time) of a process from /proc/<pid>/stat, or None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    rest = text[text.rindex(")") + 2 :].split()
    return rest[0], int(rest[1]), int(rest[19])


def start_time(pid: int) -> int | None:
    st = _stat(pid)
    return None if st is None else st[2]


def children(pid: int) -> set[int]:
    out: set[int] = set()
    try:
        tasks = list(Path(f"/proc/{pid}/task").glob("*"))
    except (FileNotFoundError, ProcessLookupError):
        return out  # the process is gone (or going) while we look
    for task in tasks:
        try:
            out.update(int(c) for c in (task / "children").read_text().split())
        except (FileNotFoundError, ProcessLookupError, ValueError):
            continue
    return out


def descendants(pid: int) -> dict[int, int]:
    """Every descendant of ``pid`` now, as pid -> start time (to tell a reused pid apart)."""
    found: dict[int, int] = {}
    todo = [pid]
    while todo:
        for c in children(todo.pop()):
            if c not in found:
                st = start_time(c)
                if st is not None:
                    found[c] = st
                    todo.append(c)
    return found


def is_gone(pid: int, started: int) -> bool:
    """Has the process (pid, start time) ended? A zombie counts as ended unless it is our own
    child (then we forgot to reap it). A pid now used by another process counts as ended."""
    st = _stat(pid)
    if st is None or st[2] != started:
        return True
    state, ppid, _ = st
    return state == "Z" and ppid != os.getpid()


def describe(pid: int) -> str:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        cmd = "?"
    return f"pid {pid} ({cmd.strip()[:160]})"


# ---- processes -----------------------------------------------------------------------------


@dataclass
class Proc:
    """One process a test started, with its output in files."""

    name: str
    argv: list[str]
    popen: subprocess.Popen[bytes]
    out_path: Path
    err_path: Path
    seen: dict[int, int] = field(default_factory=dict)  # descendants ever seen: pid -> start

    @property
    def pid(self) -> int:
        return self.popen.pid

    @property
    def stdout(self) -> str:
        return self.out_path.read_text(encoding="utf-8", errors="replace")

    @property
    def stderr(self) -> str:
        return self.err_path.read_text(encoding="utf-8", errors="replace")

    def poll(self) -> int | None:
        rc = self.popen.poll()
        if rc is None:
            self.snapshot()
        return rc

    def snapshot(self) -> dict[int, int]:
        now = descendants(self.pid)
        self.seen.update(now)
        return now

    def wait(self, timeout: float) -> int:
        """The exit code; fails the test (with the output) at the deadline."""
        deadline = time.monotonic() + timeout
        while True:
            rc = self.poll()
            if rc is not None:
                return rc
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(
                    f"{self.name} (pid {self.pid}) still running after {timeout:g} s\n"
                    f"--- stdout ---\n{self.stdout[-3000:]}\n--- stderr ---\n{self.stderr[-3000:]}"
                )
            try:
                return self.popen.wait(timeout=min(left, 0.2))
            except subprocess.TimeoutExpired:
                continue

    def output(self) -> str:
        return (
            f"--- {self.name} stdout ---\n{self.stdout[-4000:]}\n"
            f"--- {self.name} stderr ---\n{self.stderr[-4000:]}"
        )

    def left_over(self) -> list[int]:
        """Descendants seen while it ran that still exist."""
        return [p for p, st in sorted(self.seen.items()) if not is_gone(p, st)]


class Procs:
    """Starts processes for a test and ends, at teardown, whatever of them is left."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.procs: list[Proc] = []

    def start(
        self,
        name: str,
        argv: Sequence[str | os.PathLike[str]],
        env: Mapping[str, str] | None = None,
    ) -> Proc:
        self.workdir.mkdir(parents=True, exist_ok=True)
        slug = "".join(ch if ch.isalnum() else "-" for ch in name)
        out_path = self.workdir / f"{slug}.out"
        err_path = self.workdir / f"{slug}.err"
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        if env:
            full_env.update(env)
        args = [str(a) for a in argv]
        with open(out_path, "wb") as out, open(err_path, "wb") as err:
            popen = subprocess.Popen(
                args,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=err,
                cwd=ROOT,
                start_new_session=True,
                env=full_env,
            )
        p = Proc(name, args, popen, out_path, err_path)
        self.procs.append(p)
        return p

    def fleet(self, name: str, *args: str | os.PathLike[str]) -> Proc:
        return self.start(name, [*FLEET, *args])

    def cleanup(self) -> None:
        """SIGKILL the groups (and pids) of everything started here that is still there."""
        for p in self.procs:
            if p.popen.poll() is None:
                p.snapshot()
        for p in self.procs:
            targets = [(p.pid, start_time(p.pid))] if p.popen.poll() is None else []
            targets += [(pid, st) for pid, st in p.seen.items() if not is_gone(pid, st)]
            for pid, st in targets:
                if st is None or is_gone(pid, st):
                    continue
                for kill in (os.killpg, os.kill):
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        kill(pid, signal.SIGKILL)
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.popen.wait(timeout=10)


# ---- configs -------------------------------------------------------------------------------


def config_copy(src: Path, dst: Path, **sections: Mapping[str, Any]) -> Path:
    """Write ``src`` to ``dst`` with some keys of some sections replaced, e.g.
    ``config_copy(PAPER, p, run={"horizon": 600.0}, network={"command_timeout": 0.2})``."""
    data = tomllib.loads(src.read_text(encoding="utf-8"))
    for section, values in sections.items():
        data.setdefault(section, {}).update(values)
    dst.write_text(dumps_toml(data), encoding="utf-8")
    return dst


# ---- records -------------------------------------------------------------------------------


def has_a_step(path: Path, raw: bool = False) -> bool:
    """Does the record on disk already hold a batch of steps (flushed: what a SIGKILL of the
    supervisor leaves)? With ``raw``, a world's state as the supervisor received it counts
    too: raw messages are written as they come, where the steps are batched (a short run's
    first batch is written only at its end). Reads only that far."""
    wanted: set[int] = set()
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel) and (
                    rec.topic == TOPIC_STEPS
                    or (
                        raw and rec.topic.startswith("/raw/") and rec.topic.endswith("/world/state")
                    )
                ):
                    wanted.add(rec.id)
                elif isinstance(rec, Message) and rec.channel_id in wanted:
                    return True
    except Exception:
        return False
    return False


def world_k(path: Path) -> int | None:
    """The last step the world had stepped, as the world states the record on disk holds raw
    say (raw messages are written as they come; the steps are batched), or None (none yet)."""
    from fleet.core.wire import State, decode

    wanted: set[int] = set()
    k: int | None = None
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel) and rec.topic.startswith("/raw/"):
                    if rec.topic.endswith("/world/state"):
                        wanted.add(rec.id)
                elif isinstance(rec, Message) and rec.channel_id in wanted:
                    msg = decode(rec.data)
                    if isinstance(msg, State):
                        k = msg.k if k is None else max(k, msg.k)
    except Exception:  # a record being written: what it holds so far
        pass
    return k


def try_read(path: Path) -> RecordData | None:
    """The record as it is now (finished or not), or None while it has no config message."""
    try:
        return read_record(path)
    except RecordError:
        return None


def events(rec: RecordData, kind: str) -> list[Event]:
    return [e for e in rec.events if e.kind == kind]


def assert_same_run(up: RecordData, sim: RecordData) -> None:
    """Every step column identical (the same floats: poses, commands, how many positions
    each agent used and the oldest one's age, stopped, each agent's least c over agents,
    obstacles and c_i0, the near pairs and their c), the same step count, and the same goal,
    violation and link events (which carry every link's drops and restorations, and what
    each agent of a violating pair heard)."""
    assert len(up.steps) == len(sim.steps), (
        f"fleet up recorded {len(up.steps)} steps, fleet sim {len(sim.steps)}"
    )
    diff = up.steps.differences(sim.steps, skip=NOT_REPRODUCED)
    if diff:
        name = diff[0]
        a, b = getattr(up.steps, name, None), getattr(sim.steps, name, None)
        raise AssertionError(f"{diff} differ; {name}:\n  up : {a!r}\n  sim: {b!r}")
    for kind in SAME_EVENTS:
        key_up = [(e.step, e.t, e.agents, e.value, e.detail, e.cause) for e in events(up, kind)]
        key_sim = [(e.step, e.t, e.agents, e.value, e.detail, e.cause) for e in events(sim, kind)]
        assert key_up == key_sim, f"{kind} events differ"


def raw_topic(run_id: str, key: str) -> str:
    return f"/raw/fleet/{run_id}/{key}"


#: the first line of a hang report (faulthandler's dump of every thread, fleet.net.role.HangReport)
HANG_REPORT = re.compile(r"^Timeout \(\d+:\d\d:\d\d\)!")


def log_tails(log_dir: Path, lines: int = 12) -> str:
    """The last ``lines`` of each log of a run; a log with a hang report in it gives the
    report's Python stacks too, whole, however far up they are (they say where a stall was)."""
    out = []
    for p in sorted(log_dir.glob("*.log")) if log_dir.is_dir() else []:
        text = p.read_text(encoding="utf-8", errors="replace").splitlines()
        hang = [n for n, ln in enumerate(text) if HANG_REPORT.match(ln)]
        if hang and hang[0] < len(text) - lines:
            stacks = text[hang[0] : min(hang[0] + 80, len(text) - lines)]
            out.append(f"--- {p.name}: its hang report ---\n" + "\n".join(stacks))
        out.append(f"--- {p.name} ---\n" + "\n".join(text[-lines:]))
    return "\n".join(out)


def all_gone(pids: Iterable[tuple[int, int]]) -> list[str]:
    """Descriptions of the processes among ``pids`` (pid, start time) that still exist."""
    return [describe(p) for p, st in pids if not is_gone(p, st)]
