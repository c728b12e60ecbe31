"""``fleet up``: launch the world, the supervisor and one process per agent, and see them out.

The launcher is an explicit state machine (STARTING -> RUNNING -> STOPPING -> DONE | FAILED).
Workers are named (``world``, ``supervisor``, ``agent 3``); every wait has a deadline; a
failure is reported with the worker's name and the tail of its log; shutdown is graceful
(the world is told first, so it ends the run and everyone finishes), then SIGTERM, then
SIGKILL, and only for the processes this launcher started, each in its own process group.

Topology: the world listens on ``tcp/127.0.0.1:<port>``; every other process is a peer that
listens on ``tcp/127.0.0.1:0`` and connects to it; multicast scouting is off. Readiness is
read from liveliness tokens, never from sleeps.
"""

from __future__ import annotations

import argparse
import contextlib
import enum
import os
import queue
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

from fleet.core.config import Scenario, load_scenario, scenario_warnings
from fleet.core.errors import BadInputError, FleetError
from fleet.core.record import check_writable, default_record_path, make_parent
from fleet.core.transport import ZenohOptions, free_tcp_port, open_session
from fleet.core.wire import Keys, check_run_id

#: seconds granted to the processes to finish on their own after the world ends
GRACE_S = 15.0
#: seconds between SIGTERM and SIGKILL
KILL_AFTER_S = 5.0


class Phase(enum.Enum):
    STARTING = "starting"
    RUNNING = "running"
    STOPPING = "stopping"
    DONE = "done"
    FAILED = "failed"


@dataclass
class Worker:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | None = None
    log_file: IO[bytes] | None = None

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join("    " + ln for ln in text.splitlines()[-lines:])

    def signal(self, sig: int) -> None:
        """Signal this worker's own process group (it was started in a new session)."""
        if self.running() and self.proc is not None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)


@dataclass
class Launch:
    sc: Scenario
    config_path: Path
    out: Path
    run_id: str
    clock: str
    port: int
    log_dir: Path
    keep_logs: bool
    quiet: bool = False
    python: str = sys.executable
    #: replace a worker's command line by name (e.g. ``{"agent 3": [...]}``), for fault tests
    overrides: dict[str, list[str]] = field(default_factory=dict)
    phase: Phase = Phase.STARTING
    workers: list[Worker] = field(default_factory=list)
    interrupted: bool = False
    failure: str | None = None
    bad_input: bool = False
    _reported: set[str] = field(default_factory=set)
    _lines: queue.SimpleQueue[str | None] = field(default_factory=queue.SimpleQueue)
    _alive: queue.SimpleQueue[tuple[str, str]] = field(default_factory=queue.SimpleQueue)

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def _cli(self, *args: str) -> list[str]:
        return [self.python, "-m", "fleet.cli", *args]

    def plan(self) -> None:
        cfg = str(self.config_path)
        common = ["--run-id", self.run_id, "--clock", self.clock]
        peer = ["--connect", self.endpoint, "--listen", "tcp/127.0.0.1:0"]
        self.workers = [
            Worker(
                "world",
                self._cli("world", cfg, *common, "--listen", self.endpoint),
                self.log_dir / "world.log",
            ),
            Worker(
                "supervisor",
                self._cli("supervisor", cfg, "--out", str(self.out), *common, *peer),
                self.log_dir / "supervisor.log",
            ),
        ]
        for i in self.sc.ids:
            self.workers.append(
                Worker(
                    f"agent {i}",
                    self._cli("agent", cfg, "--id", str(i), *common, *peer),
                    self.log_dir / f"agent-{i}.log",
                )
            )
        for w in self.workers:
            if w.name in self.overrides:
                w.argv = list(self.overrides[w.name])

    def _spawn(self, w: Worker) -> None:
        w.log_file = open(w.log_path, "wb")  # noqa: SIM115 - closed in _close_logs
        stdout: Any = subprocess.PIPE if w.name == "supervisor" else w.log_file
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        w.proc = subprocess.Popen(
            w.argv,
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=w.log_file,
            start_new_session=True,
            env=env,
        )
        if w.name == "supervisor":
            threading.Thread(target=self._read_lines, args=(w,), daemon=True).start()

    def _read_lines(self, w: Worker) -> None:
        assert w.proc is not None and w.proc.stdout is not None
        for raw in w.proc.stdout:
            self._lines.put(raw.decode("utf-8", errors="replace").rstrip("\n"))
        self._lines.put(None)

    def _on_alive(self, sample: Any) -> None:
        self._alive.put((str(sample.kind), str(sample.key_expr)))

    def _fail(self, msg: str) -> None:
        if self.failure is None:
            self.failure = msg
        self.phase = Phase.FAILED

    def _check_exits(self) -> None:
        """A role exits 0 only when the run has ended in order, which is never a failure (a
        short run can end before every token was seen here). Any other exit before the run
        starts, or the supervisor's during it (nothing would record the run), fails the
        launch; an agent's during the run is reported and the run goes on without it (the
        world stops it and the supervisor records ``agent_lost``). The world's end during the
        run is the run's end, which :meth:`_run_until_world_exits` handles."""
        for w in self.workers:
            rc = w.returncode()
            if rc is None or rc == 0 or w.name in self._reported:
                continue
            if w.name == "world" and self.phase != Phase.STARTING:
                continue
            if self.phase == Phase.STARTING or w.name == "supervisor":
                if rc == 2:
                    self.bad_input = True  # it refused its input: say so with code 2
                self._fail(
                    f"{w.name} (pid {w.pid}) exited with code {rc} before the run ended\n"
                    f"{w.log_tail()}"
                )
                return
            self._reported.add(w.name)
            self._say(
                f"fleet up: {w.name} (pid {w.pid}) exited with code {rc} during the run; "
                f"its log is {w.log_path}"
            )
            self.keep_logs = True

    # ---- progress / console ----
    def _status(self, text: str) -> None:
        if self.quiet:
            return
        if sys.stderr.isatty():
            print("\r\033[K" + text, end="", file=sys.stderr, flush=True)

    def _say(self, text: str) -> None:
        if sys.stderr.isatty() and not self.quiet:
            print("\r\033[K", end="", file=sys.stderr)
        print(text, flush=True)

    def _pump_lines(self) -> bool:
        """Relay the supervisor's lines. Returns True if any progress was seen."""
        progressed = False
        while True:
            try:
                line = self._lines.get_nowait()
            except queue.Empty:
                return progressed
            if line is None:
                continue
            if line.startswith("PROGRESS "):
                parts = line.split()
                progressed = True
                if len(parts) >= 4:
                    self._status(f"step {parts[1]}/{parts[2]}  t = {parts[3]} s")
            elif line.startswith("EVENT "):
                self._say(line[6:])
            elif line.startswith("RECORD "):
                progressed = True
            elif line:
                self._say(line)

    # ---- phases ----
    def _wait_ready(self) -> None:
        keys = Keys(self.run_id)
        want = {keys.alive_world, keys.alive_supervisor} | {
            keys.alive_agent(i) for i in self.sc.ids
        }
        seen: set[str] = set()
        deadline = time.monotonic() + self.sc.network.ready_timeout
        while seen != want:
            if self.interrupted or self.workers[0].returncode() == 0:
                return  # (a world that already ended in order ran the whole, short, run)
            self._check_exits()
            if self.phase == Phase.FAILED:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                missing = sorted(want - seen)
                self._fail(
                    f"not ready after {self.sc.network.ready_timeout:g} s; no liveliness from "
                    + ", ".join(m.rsplit("/alive/", 1)[-1] for m in missing)
                )
                return
            try:
                kind, key = self._alive.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            if "PUT" in kind:
                seen.add(key)
            self._pump_lines()

    def _run_until_world_exits(self) -> None:
        world = self.workers[0]
        net = self.sc.network
        stall_limit = net.ready_timeout + 3 * net.command_timeout + 10.0
        last = time.monotonic()
        while world.running():
            if self.interrupted:
                return
            if self._pump_lines():
                last = time.monotonic()
            self._check_exits()
            if self.phase == Phase.FAILED:
                return
            if time.monotonic() - last > stall_limit:
                self._fail(f"no progress for {stall_limit:g} s; the run is stuck")
                return
            with contextlib.suppress(subprocess.TimeoutExpired):
                world.proc.wait(timeout=0.05) if world.proc else None
        rc = world.returncode()
        if rc not in (0, None):
            self._fail(f"world (pid {world.pid}) exited with code {rc}\n{world.log_tail()}")

    def _stop_all(self) -> None:
        """Graceful: the world first; then everyone gets GRACE_S; then SIGTERM; then SIGKILL."""
        world = self.workers[0]
        if self.phase == Phase.FAILED:
            for w in self.workers:  # nothing to save in order: everyone at once
                w.signal(signal.SIGTERM)
        elif world.running():
            world.signal(signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        while any(w.running() for w in self.workers) and time.monotonic() < deadline:
            self._pump_lines()
            time.sleep(0.02)  # polling child exit; not a readiness wait
        for w in self.workers:
            w.signal(signal.SIGTERM)
        deadline = time.monotonic() + KILL_AFTER_S
        while any(w.running() for w in self.workers) and time.monotonic() < deadline:
            time.sleep(0.02)
        for w in self.workers:
            if w.running():
                print(f"fleet up: {w.name} (pid {w.pid}) did not stop; killing it", file=sys.stderr)
                w.signal(signal.SIGKILL)
        for w in self.workers:
            if w.proc is not None:
                try:
                    w.proc.wait(timeout=KILL_AFTER_S)
                except subprocess.TimeoutExpired:
                    print(f"fleet up: {w.name} (pid {w.pid}) is unkillable", file=sys.stderr)
        self._pump_lines()

    def run(self) -> int:
        self.plan()
        prev = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def on_signal(signum: int, frame: FrameType | None) -> None:
            self.interrupted = True

        for s in prev:
            signal.signal(s, on_signal)
        try:
            # spawn first: no fork after zenoh.open()
            for w in self.workers:
                self._spawn(w)
            opts = ZenohOptions(connect=(self.endpoint,), listen=("tcp/127.0.0.1:0",), mode="peer")
            session = open_session(opts)
            try:
                session.liveliness().declare_subscriber(
                    Keys(self.run_id).alive_all, self._on_alive, history=True
                )
                self._wait_ready()
                if self.phase == Phase.STARTING and not self.interrupted:
                    self.phase = Phase.RUNNING
                    self._run_until_world_exits()
            finally:
                try:
                    session.close()
                except Exception as err:
                    # the run's outcome does not depend on the observer's session
                    print(f"fleet up: closing the launcher's Zenoh session: {err}", file=sys.stderr)
            if self.phase == Phase.RUNNING:
                self.phase = Phase.STOPPING
            self._stop_all()
        finally:
            for w in self.workers:
                if w.running():
                    w.signal(signal.SIGKILL)
                if w.log_file:
                    w.log_file.close()
            for s, h in prev.items():
                signal.signal(s, h)
        self._status("")
        return self._finish()

    def _finish(self) -> int:
        from fleet.core.record import read_record
        from fleet.report import render, summarize

        if self.failure:
            self.phase = Phase.FAILED
            print(f"fleet up: failure: {self.failure}", file=sys.stderr)
            print(f"fleet up: logs kept in {self.log_dir}", file=sys.stderr)
        rep: dict[str, Any] | None = None
        if self.out.is_file():
            try:
                rec = read_record(self.out)
                rep = summarize(rec)
                print(f"record: {self.out}")
                print(render(rep, rec.events))
            except FleetError as err:
                print(f"fleet up: record {self.out} unreadable: {err}", file=sys.stderr)
                self.failure = self.failure or f"the record {self.out} is unreadable"
        if not self.failure and not self.keep_logs:
            shutil.rmtree(self.log_dir, ignore_errors=True)
        if self.interrupted:
            print("fleet up: interrupted; everything stopped", file=sys.stderr)
            return 130
        if self.failure:
            return 2 if self.bad_input else 3
        self.phase = Phase.DONE
        return 0 if rep is not None and rep["ok"] else 1


def make_launch(
    config: str,
    out: str | None = None,
    clock: str | None = None,
    run_id: str | None = None,
    port: int = 0,
    logs: str | None = None,
    quiet: bool = False,
) -> Launch:
    sc = load_scenario(config)
    for wmsg in scenario_warnings(sc):
        print(f"fleet: warning: {wmsg}", file=sys.stderr)
    rid = check_run_id(run_id) if run_id else f"{sc.run.name}-{secrets.token_hex(4)}"
    out_path = Path(out) if out else default_record_path(sc.run.name)
    make_parent(out_path)
    check_writable(out_path)
    if port:
        check_port_free(port)
    if logs:
        log_dir = Path(logs)
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
            (log_dir / "world.log").open("ab").close()
        except OSError as err:
            raise BadInputError(f"--logs: cannot write logs in {logs!r}: {err.strerror}") from None
    else:
        log_dir = Path(tempfile.mkdtemp(prefix=f"fleet-{rid}-"))
    return Launch(
        sc=sc,
        config_path=Path(config),
        out=out_path,
        run_id=rid,
        clock=clock or sc.network.clock,
        port=port or free_tcp_port(),
        log_dir=log_dir,
        keep_logs=bool(logs),
        quiet=quiet,
    )


def launch(args: argparse.Namespace) -> int:
    return make_launch(
        args.config, args.out, args.clock, args.run_id, args.port, args.logs, args.quiet
    ).run()


def check_port_free(port: int) -> None:
    """``--port``: the world must be able to listen there."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError as err:
            raise BadInputError(
                f"--port: cannot listen on 127.0.0.1:{port}: {err.strerror}"
            ) from None
