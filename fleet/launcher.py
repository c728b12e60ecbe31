"""``fleet up``: launch the world, the supervisor and one process per agent, and see them out.

The launcher is an explicit state machine: :data:`TRANSITIONS` is its whole table of
``(phase, trigger) -> phase``, and :meth:`Launch.fire` is the only place the phase changes.

    STARTING --ready--> RUNNING --world_ended--> STOPPING --stopped--> DONE
    any phase --failed--> FAILED; any phase --interrupt--> INTERRUPTED

Workers are named (``world``, ``supervisor``, ``agent 3``); every wait has a deadline; a
failure is reported with the worker's name and the tail of its log; shutdown is graceful
(the world is told first, so it ends the run, waits for the supervisor's confirmation of the
last step and everyone finishes), then SIGTERM, then SIGKILL, and only for the processes this
launcher started, each in its own process group.

Topology: a star. The world is the hub, a Zenoh router; the supervisor, the agents and the
launcher itself are its clients, over a Unix socket (``unixsock-stream/<dir>/hub.sock``, in
a private directory): a Unix socket has no TCP linger, so closing the link of a process that
froze never holds the hub's receive threads (eclipse-zenoh/zenoh#1101). The world also
listens on ``tcp/127.0.0.1:<port>`` (``--port``) for others on this host; with ``--secure``
every link is TLS on that port. Multicast scouting is off. Readiness is read from liveliness
tokens, never from sleeps; progress, events and the record's end come from the supervisor over
Zenoh.

The outcome: a record whose steps do not reach the world's last step is never reported as a
plain goal miss: ``fleet up`` says the record is incomplete and exits 3.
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
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import IO, Any

from fleet.core.config import Scenario, load_scenario, scenario_warnings
from fleet.core.errors import BadInputError, FleetError, LaunchError
from fleet.core.wire import (
    Codec,
    Done,
    Event,
    Exited,
    FaultAck,
    FaultReq,
    Finished,
    Keys,
    Progress,
    check_run_id,
    encode,
)
from fleet.net.role import new_inbox
from fleet.net.session import ZenohOptions, free_tcp_port, open_session
from fleet.pool import AgentPool, PoolChild
from fleet.record.writer import check_writable, default_record_path, make_parent
from fleet.status import RunStatus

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
    INTERRUPTED = "interrupted"


class Trigger(enum.Enum):
    READY = "ready"  # every liveliness token is up
    WORLD_ENDED = "world_ended"  # the world process exited 0: the run is over
    FAILED = "failed"  # a worker failed, or the run stalled
    INTERRUPT = "interrupt"  # SIGINT or SIGTERM to the launcher
    STOPPED = "stopped"  # every worker has exited


#: the launcher's whole state machine; a pair not listed is a no-op
TRANSITIONS: dict[tuple[Phase, Trigger], Phase] = {
    (Phase.STARTING, Trigger.READY): Phase.RUNNING,
    # a run short enough to end before every token was seen here
    (Phase.STARTING, Trigger.WORLD_ENDED): Phase.STOPPING,
    (Phase.RUNNING, Trigger.WORLD_ENDED): Phase.STOPPING,
    (Phase.STOPPING, Trigger.STOPPED): Phase.DONE,
    **{(p, Trigger.FAILED): Phase.FAILED for p in (Phase.STARTING, Phase.RUNNING, Phase.STOPPING)},
    **{
        (p, Trigger.INTERRUPT): Phase.INTERRUPTED
        for p in (Phase.STARTING, Phase.RUNNING, Phase.STOPPING)
    },
}
#: phases in which the launcher waits for the workers to end
ACTIVE = (Phase.STARTING, Phase.RUNNING)


@dataclass(frozen=True)
class Failure:
    """Why a launch failed: ``code`` 2 when a role refused its input, 3 otherwise."""

    message: str
    code: int = 3


@dataclass
class Worker:
    name: str
    argv: list[str]
    log_path: Path
    proc: subprocess.Popen[bytes] | PoolChild | None = None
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
    #: ``--live``: the supervisor serves the Foxglove channels on this host and port
    live_host: str = "127.0.0.1"
    live_port: int | None = None
    phase: Phase = Phase.STARTING
    workers: list[Worker] = field(default_factory=list)
    failure: Failure | None = None
    #: the world's Done and the supervisor's Finished, as they came over Zenoh
    done: Done | None = None
    finished: Finished | None = None
    _reported: set[str] = field(default_factory=set)
    #: never a SimpleQueue: see fleet.net.role.new_inbox
    _inbox: queue.Queue[tuple[str, bytes]] = field(default_factory=new_inbox)
    _seen: set[str] = field(default_factory=set)
    _last_activity: float = 0.0
    #: workers killed or frozen on purpose ([[faults]]), and those that died otherwise
    _killed: set[str] = field(default_factory=set)
    _frozen: set[str] = field(default_factory=set)
    _unexpected: list[str] = field(default_factory=list)
    #: agents whose end the world was told of (launcher/exit)
    _exit_told: set[str] = field(default_factory=set)
    _session: Any = None
    _run_status: RunStatus | None = None
    _done_at: float | None = None
    #: ``--secure``: the credentials (fleet keys), TLS, and the world enforcing the ACL
    secure: Path | None = None
    #: the fresh credentials of ``fleet up --secure`` (no DIR), removed at the end
    _keys_tmp: Path | None = None
    #: the private directory of the hub's Unix socket, removed at the end
    _hub_dir: Path | None = None
    #: fork the agents from one template process (agent/zygote.py), not each from nothing
    zygote: bool = True
    _pool: AgentPool | None = None

    @property
    def endpoint(self) -> str:
        """Where the world listens for anyone on this host (``--port``)."""
        return f"{'tls' if self.secure else 'tcp'}/127.0.0.1:{self.port}"

    @property
    def hub(self) -> str:
        """Where the run's own processes connect: the world's Unix socket (TLS on the port with
        ``--secure``, which a Unix socket cannot carry)."""
        if self.secure is not None:
            return self.endpoint
        if self._hub_dir is None:
            self._hub_dir = Path(tempfile.mkdtemp(prefix="fleet-hub-"))
        return f"unixsock-stream/{self._hub_dir / 'hub.sock'}"

    # ---- the state machine ----
    def fire(self, trigger: Trigger, failure: Failure | None = None) -> None:
        nxt = TRANSITIONS.get((self.phase, trigger))
        if nxt is None:
            return
        if failure is not None and self.failure is None:
            self.failure = failure
        self.phase = nxt

    def _cli(self, *args: str) -> list[str]:
        return [self.python, "-m", "fleet.cli", *args]

    def plan(self) -> None:
        cfg = str(self.config_path)
        common = ["--run-id", self.run_id, "--clock", self.clock]
        if self.secure is not None:  # each role takes its own credentials from the directory
            common += ["--secure", str(self.secure)]
        client = ["--mode", "client", "--connect", self.hub]
        listen = ["--listen", self.endpoint]
        if self.hub != self.endpoint:
            listen += ["--listen", self.hub]
        live = []
        if self.live_port is not None:
            live = ["--live", str(self.live_port), "--live-host", self.live_host]
        self.workers = [
            Worker(
                "world",
                self._cli("world", cfg, *common, "--mode", "router", *listen),
                self.log_dir / "world.log",
            ),
            Worker(
                "supervisor",
                self._cli("supervisor", cfg, "--out", str(self.out), *common, *client, *live),
                self.log_dir / "supervisor.log",
            ),
        ]
        # each agent gets the plan of its part of the scenario, validated here once (an agent
        # started from a plan does not load the scenario's models: less memory, faster start)
        from agent.plan import plan_for, write_plan

        for i in self.sc.ids:
            plan = self.log_dir / f"agent-{i}.plan.json"
            write_plan(plan_for(self.sc, i), plan)
            self.workers.append(
                Worker(
                    f"agent {i}",
                    [self.python, "-m", "agent", "--plan", str(plan), *common, *client],
                    self.log_dir / f"agent-{i}.log",
                )
            )
        for w in self.workers:
            if w.name in self.overrides:
                w.argv = list(self.overrides[w.name])

    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def _from_zygote(self, w: Worker) -> bool:
        """An agent with the launcher's own command line (not a test's override)."""
        return self.zygote and w.name.startswith("agent ") and w.name not in self.overrides

    def _start_pool(self) -> None:
        """The agent zygote, if any agent is to come from it; without it (it failed to
        start), every agent is started from nothing, as before, and the launcher says why."""
        if not any(self._from_zygote(w) for w in self.workers):
            return
        try:
            self._pool = AgentPool(self.python, self._env(), self.log_dir / "zygote.log")
        except LaunchError as err:
            print(f"fleet up: {err}; starting each agent on its own", file=sys.stderr)
            self.zygote = False

    def _spawn(self, w: Worker) -> None:
        if self._pool is not None and self._from_zygote(w):
            w.proc = self._pool.spawn(w.argv[3:], w.log_path, w.name)  # after "python -m agent"
            return
        w.log_file = open(w.log_path, "wb")  # noqa: SIM115 - closed in run()
        env = self._env()
        w.proc = subprocess.Popen(
            w.argv,
            stdin=subprocess.DEVNULL,
            stdout=w.log_file,
            stderr=w.log_file,
            start_new_session=True,
            env=env,
        )

    # ---- Zenoh callbacks: enqueue only ----
    def _on_sample(self, sample: Any) -> None:
        self._inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    def _on_alive(self, sample: Any) -> None:
        if "PUT" in str(sample.kind):
            self._inbox.put(("\x00alive", str(sample.key_expr).encode()))

    def _pump(self, timeout: float) -> None:
        """Act on what came over Zenoh, waiting up to ``timeout`` for the first of it."""
        keys = Keys(self.run_id)
        try:
            item = self._inbox.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return
        while True:
            key, payload = item
            self._last_activity = time.monotonic()
            if key == "\x00alive":
                self._seen.add(payload.decode())
            else:
                try:
                    msg = _LAUNCHER.decode(payload)
                except FleetError:
                    msg = None  # not ours to judge: the supervisor counts the malformed
                if isinstance(msg, Progress) and key == keys.progress:
                    self._live_status().update(msg.k, msg.t, msg.events)
                elif isinstance(msg, Event) and key == keys.event:
                    self._say(msg.line())
                elif isinstance(msg, Done) and key == keys.done:
                    self.done = msg
                    self._done_at = time.monotonic()  # the run's end, for its steps/s
                elif isinstance(msg, Finished) and key == keys.finished:
                    self.finished = msg
                elif isinstance(msg, FaultReq) and key == keys.fault_req:
                    self._fault(msg)
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return

    def _fault(self, req: FaultReq) -> None:
        """Carry out a process fault the world asks for, with a real signal to the agent's
        process group, and tell the world when it is done."""
        name = f"agent {req.agent}"
        w = next((w for w in self.workers if w.name == name), None)
        ok, detail = True, ""
        if w is None or not w.running():
            ok, detail = False, f"{name} is not running"
        elif req.action == "kill":
            self._killed.add(name)
            w.signal(signal.SIGKILL)
            try:
                if w.proc is not None:
                    w.proc.wait(timeout=KILL_AFTER_S)
            except subprocess.TimeoutExpired:
                ok, detail = False, f"{name} (pid {w.pid}) did not die within {KILL_AFTER_S:g} s"
        elif req.action == "stop":
            self._frozen.add(name)
            w.signal(signal.SIGSTOP)
            ok = _wait_stopped(w.pid, True)
            detail = "" if ok else f"{name} (pid {w.pid}) did not stop"
        elif req.action == "cont":
            self._frozen.discard(name)
            w.signal(signal.SIGCONT)
            ok = _wait_stopped(w.pid, False)
            detail = "" if ok else f"{name} (pid {w.pid}) did not resume"
        else:
            ok, detail = False, f"unknown fault action {req.action!r}"
        what = f"fleet up: faults[{req.fault}]: {req.action} {name} at step {req.k}"
        self._say(what + ("" if ok else f": FAILED ({detail})"))
        if self._session is not None:
            ack = FaultAck(fault=req.fault, action=req.action, ok=ok, detail=detail)
            self._session.put(Keys(self.run_id).fault_ack, encode(ack))

    def _tell_exit(self, w: Worker, rc: int) -> None:
        """Tell the world that an agent's process has ended (once): it will not come back, so
        the world loses it now instead of waiting rejoin_timeout for it. An agent that is only
        out of touch (frozen, cut off) is never ended by the launcher while the run goes on."""
        if (
            not w.name.startswith("agent ")
            or w.name in self._exit_told
            or w.name in self._killed
            or self._session is None
        ):
            return
        self._exit_told.add(w.name)
        msg = Exited(agent=int(w.name.split()[1]), code=rc)
        try:
            self._session.put(Keys(self.run_id).exited, encode(msg))
        except Exception as err:  # the world then waits rejoin_timeout, as it would by hand
            print(f"fleet up: telling the world {w.name} ended: {err}", file=sys.stderr)

    def _check_exits(self) -> None:
        """A role exits 0 only when the run has ended in order, which is never a failure (a
        short run can end before every token was seen here). Any other exit before the run
        starts, or the supervisor's during it (nothing would record the run), fails the
        launch; an agent's during the run is reported and the run goes on without it (the
        world stops it and the supervisor records ``agent_lost``). The world's exit is the
        run's end: 0 in order, anything else a failure."""
        for w in self.workers:
            rc = w.returncode()
            if rc is None or w.name in self._reported:
                continue
            if w.name == "world":
                if rc == 0:
                    self.fire(Trigger.WORLD_ENDED)
                else:
                    self._reported.add(w.name)
                    self.fire(
                        Trigger.FAILED,
                        Failure(
                            f"world (pid {w.pid}) exited with code {rc}\n{w.log_tail()}",
                            2 if rc == 2 and self.phase == Phase.STARTING else 3,
                        ),
                    )
                continue
            if self.phase == Phase.RUNNING:
                self._tell_exit(w, rc)
            if rc == 0:
                continue
            if w.name in self._killed:
                self._reported.add(w.name)
                continue  # killed on purpose ([[faults]])
            if self.phase == Phase.STARTING or w.name == "supervisor":
                self._reported.add(w.name)
                self.fire(
                    Trigger.FAILED,
                    Failure(
                        f"{w.name} (pid {w.pid}) exited with code {rc} before the run ended\n"
                        f"{w.log_tail()}",
                        2 if rc == 2 else 3,  # a role that refused its input: code 2
                    ),
                )
                return
            self._reported.add(w.name)
            self.keep_logs = True
            if self.phase != Phase.RUNNING:
                # stopped by this launcher at the end, as it would not stop by itself
                self._say(
                    f"fleet up: {w.name} (pid {w.pid}) exited with code {rc} when stopped; "
                    f"its log is {w.log_path}"
                )
                continue
            self._unexpected.append(f"{w.name} (pid {w.pid}) exited with code {rc}")
            self._say(
                f"fleet up: {w.name} (pid {w.pid}) exited with code {rc} during the run, which "
                f"the scenario did not ask for; its log is {w.log_path}"
            )

    # ---- console ----
    def _live_status(self) -> RunStatus:
        """The run's live status (:mod:`fleet.status`), from the supervisor's progress."""
        if self._run_status is None:
            self._run_status = RunStatus(
                "fleet up",
                steps=self.sc.steps,
                agents=len(self.sc.agents),
                links=len(self.sc.hearing_pairs()),
                quiet=self.quiet,
            )
        return self._run_status

    def _say(self, text: str) -> None:
        """A line on stdout (above the live status, on a terminal), even with --quiet."""
        self._live_status().say(text)

    # ---- phases ----
    def _watch(self) -> None:
        """STARTING and RUNNING: wait for the tokens, then for the world to end; every wait
        has a deadline."""
        keys = Keys(self.run_id)
        want = {keys.alive_world, keys.alive_supervisor} | {
            keys.alive_agent(i) for i in self.sc.ids
        }
        net = self.sc.network
        ready_deadline = time.monotonic() + net.ready_timeout
        # a lockstep world may wait rejoin_timeout for an agent out of touch
        stall_limit = net.ready_timeout + 3 * net.command_timeout + net.rejoin_timeout + 10.0
        self._last_activity = time.monotonic()
        while self.phase in ACTIVE:
            self._pump(0.05)
            self._check_exits()
            now = time.monotonic()
            if self.phase == Phase.STARTING:
                if self._seen >= want:
                    self.fire(Trigger.READY)
                    if self.live_port is not None:  # the supervisor serves before its token
                        self._say(
                            f"live: ws://{self.live_host}:{self.live_port}  (Foxglove: Open "
                            "connection, Foxglove WebSocket, this URL; layout: "
                            "docs/foxglove-layout.json)"
                        )
                elif now > ready_deadline:
                    missing = sorted(want - self._seen)
                    self.fire(
                        Trigger.FAILED,
                        Failure(
                            f"not ready after {net.ready_timeout:g} s; no liveliness from "
                            + ", ".join(m.rsplit("/alive/", 1)[-1] for m in missing)
                        ),
                    )
            elif now - self._last_activity > stall_limit:
                self.fire(
                    Trigger.FAILED, Failure(f"no progress for {stall_limit:g} s; the run is stuck")
                )

    def _connect(self) -> Any:
        """The launcher's client session to the world, tried a second at a time while the
        workers are watched: a world that dies before it listens is a failure naming it, not a
        transport error. None when the launch failed or was interrupted first."""
        deadline = time.monotonic() + self.sc.network.ready_timeout
        creds = None
        if self.secure is not None:
            from fleet.net.identity import LAUNCHER, load_credentials

            creds = load_credentials(self.secure, LAUNCHER)
        opts = ZenohOptions(
            connect=(self.hub,), mode="client", connect_timeout_ms=1000, secure=creds
        )
        while self.phase in ACTIVE:
            try:
                return open_session(opts)
            except BadInputError:
                raise  # a flag or credential that is wrong: no retry makes it right
            except FleetError as err:
                self._check_exits()
                if time.monotonic() > deadline:
                    self.fire(
                        Trigger.FAILED, Failure(f"the launcher cannot reach the world: {err}")
                    )
        return None

    def _stop_all(self) -> None:
        """Graceful: the world first; then everyone gets GRACE_S; then SIGTERM; then SIGKILL."""
        world = self.workers[0]
        for w in self.workers:
            if w.name in self._frozen:  # a stopped process would sleep through SIGTERM
                w.signal(signal.SIGCONT)
        self._frozen.clear()
        if self.phase == Phase.FAILED and world.running():
            for w in self.workers:  # nothing to save in order: everyone at once
                w.signal(signal.SIGTERM)
        elif world.running():
            world.signal(signal.SIGTERM)
        # (a world that is gone, in order or not, ends the run: the others notice and finish
        # by themselves, the supervisor writing why the record ended, once rejoin_timeout has
        # passed without the world coming back)
        deadline = time.monotonic() + max(GRACE_S, self.sc.network.rejoin_timeout + 5.0)
        while any(w.running() for w in self.workers) and time.monotonic() < deadline:
            self._pump(0.02)
            self._check_exits()
        for w in self.workers:
            w.signal(signal.SIGTERM)
        deadline = time.monotonic() + KILL_AFTER_S
        while any(w.running() for w in self.workers) and time.monotonic() < deadline:
            self._pump(0.02)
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
        self._pump(0.0)
        self._check_exits()
        self.fire(Trigger.STOPPED)

    def run(self) -> int:
        try:
            self.plan()  # each agent's law is loaded here: a bad one is bad input, exit 2
        except FleetError:
            if not self.keep_logs:
                shutil.rmtree(self.log_dir, ignore_errors=True)
            raise
        prev = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def on_signal(signum: int, frame: FrameType | None) -> None:
            self.fire(Trigger.INTERRUPT)

        for s in prev:
            signal.signal(s, on_signal)
        try:
            # spawn first: no fork after zenoh.open()
            self._start_pool()
            for w in self.workers:
                self._spawn(w)
            keys = Keys(self.run_id)
            session = self._connect()
            self._session = session
            try:
                if session is not None:
                    session.liveliness().declare_subscriber(
                        keys.alive_all, self._on_alive, history=True
                    )
                    session.declare_subscriber(keys.supervisor_all, self._on_sample)
                    session.declare_subscriber(keys.done, self._on_sample)
                    session.declare_subscriber(keys.fault_req, self._on_sample)
                    self._watch()
                self._stop_all()
            finally:
                try:
                    self._session = None
                    if session is not None:
                        session.close()
                except Exception as err:
                    # the run's outcome does not depend on the observer's session
                    print(f"fleet up: closing the launcher's Zenoh session: {err}", file=sys.stderr)
        finally:
            for w in self.workers:
                if w.running():
                    w.signal(signal.SIGKILL)
                if w.log_file:
                    w.log_file.close()
            if self._pool is not None:
                self._pool.close()
            for s, h in prev.items():
                signal.signal(s, h)
            if self._keys_tmp is not None:  # the run's own credentials die with it
                shutil.rmtree(self._keys_tmp, ignore_errors=True)
            if self._hub_dir is not None:
                shutil.rmtree(self._hub_dir, ignore_errors=True)
        self._live_status().stop()
        return self._finish()

    def _incomplete(
        self, steps: int, finished: bool = True, summary_k: int | None = None
    ) -> str | None:
        """Why the record does not hold the whole run, or None when it does. ``finished``:
        the record has its summary (the supervisor finished it); ``summary_k``: the world's
        last step as that summary has it (the supervisor heard the world's end), which stands
        in for the world's Done and the supervisor's Finished when both were lost on the way
        here (this launcher's own link to the hub went for a while, on a loaded machine)."""
        world_k = self.done.k if self.done is not None else None
        if world_k is None and self.finished is not None:
            world_k = self.finished.world_k
        if world_k is None and finished:
            world_k = summary_k
        if world_k is None:  # a failed launch says why in its own words
            if self.phase == Phase.DONE:
                return "the world's end never came"
            if not finished and self._world_rc() == 3:
                # the world ended saying its last step was not confirmed, and its Done was
                # lost on the way here (this launcher's own link to the hub went for a while)
                return (
                    f"it holds {steps} steps and was never finished, and the world exited 3 "
                    "(the supervisor did not confirm its last step)"
                )
            return None
        if steps != world_k + 1:
            return f"it holds {steps} steps, but the world ran {world_k + 1} (0 to {world_k})"
        return None

    def _world_rc(self) -> int | None:
        """The world's exit code, None while it runs (or was never started)."""
        return next((w.returncode() for w in self.workers if w.name == "world"), None)

    def _finish(self) -> int:
        from fleet.record.reader import read_record
        from fleet.report import render, summarize

        rep: dict[str, Any] | None = None
        incomplete: str | None = None
        if self.out.is_file():
            try:
                rec = read_record(self.out)
                rep = summarize(rec)
                if rec.steps:  # the status's last line: the record's last step and counts
                    last = rec.steps[-1]
                    self._live_status().finish(last.k, last.t, rep["events"], at=self._done_at)
                print(f"record: {self.out}")
                print(render(rep, rec.events))
                if self.phase in (Phase.DONE, Phase.FAILED):
                    summary_k = rec.summary.world_k if rec.summary is not None else None
                    incomplete = self._incomplete(len(rec.steps), rec.complete, summary_k)
            except FleetError as err:
                print(f"fleet up: record {self.out} unreadable: {err}", file=sys.stderr)
                self.fire(Trigger.FAILED, Failure(f"the record {self.out} is unreadable"))
        elif self.phase == Phase.DONE:
            incomplete = "there is no record"
        if self._unexpected and self.failure is None and self.phase == Phase.DONE:
            self.phase = Phase.FAILED
            self.failure = Failure(
                "a role died during the run that the scenario did not kill: "
                + "; ".join(self._unexpected)
            )
        if incomplete is not None:
            self.phase = Phase.FAILED
            why = f"the record {self.out} is incomplete: {incomplete}"
            self.failure = Failure(
                why if self.failure is None else f"{why}\n{self.failure.message}"
            )
        if self.failure is not None:
            print(f"fleet up: failure: {self.failure.message}", file=sys.stderr)
            print(f"fleet up: logs kept in {self.log_dir}", file=sys.stderr)
        elif not self.keep_logs:
            shutil.rmtree(self.log_dir, ignore_errors=True)
        if self.phase == Phase.INTERRUPTED:
            print("fleet up: interrupted; everything stopped", file=sys.stderr)
            return 130
        if self.failure is not None:
            return self.failure.code
        return 0 if rep is not None and rep["ok"] else 1


_LAUNCHER: Codec[Progress | Event | Done | Finished | FaultReq] = Codec(
    Progress | Event | Done | Finished | FaultReq
)


def _wait_stopped(pid: int | None, stopped: bool, timeout: float = 2.0) -> bool:
    """Wait until process ``pid`` is (or is no longer) stopped by a signal, from /proc."""
    if pid is None:
        return False
    deadline = time.monotonic() + timeout
    while True:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
            state = stat.rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            return False
        if (state in ("T", "t")) == stopped:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)  # polling /proc: there is no event for a stop


def make_launch(
    config: str,
    out: str | None = None,
    clock: str | None = None,
    run_id: str | None = None,
    port: int = 0,
    logs: str | None = None,
    quiet: bool = False,
    live: int | None = None,
    live_host: str = "127.0.0.1",
    secure: str | None = None,
) -> Launch:
    sc = load_scenario(config)
    for wmsg in scenario_warnings(sc):
        print(f"fleet: warning: {wmsg}", file=sys.stderr)
    clock = clock or sc.network.clock
    sc.require_realtime(clock, f"a {clock} fleet up")  # a real robot in the loop
    rid = check_run_id(run_id) if run_id else f"{sc.run.name}-{secrets.token_hex(4)}"
    out_path = Path(out) if out else default_record_path(sc.run.name)
    make_parent(out_path)
    check_writable(out_path)
    if port:
        check_port_free(port)
    if live is not None:
        check_port_free(live, live_host, "--live")  # port 0: the host at least
        live = live or free_tcp_port(live_host)
    if logs:
        log_dir = Path(logs)
        try:
            log_dir.mkdir(parents=True, exist_ok=True)
            (log_dir / "world.log").open("ab").close()
        except OSError as err:
            raise BadInputError(f"--logs: cannot write logs in {logs!r}: {err.strerror}") from None
    else:
        log_dir = Path(tempfile.mkdtemp(prefix=f"fleet-{rid}-"))
    run = Launch(
        sc=sc,
        config_path=Path(config),
        out=out_path,
        run_id=rid,
        clock=clock,
        port=port or free_tcp_port(),
        log_dir=log_dir,
        keep_logs=bool(logs),
        quiet=quiet,
        live_host=live_host,
        live_port=live,
    )
    if secure is not None:
        try:
            _secure_launch(run, sc, secure)
        except FleetError:
            if not logs:
                shutil.rmtree(log_dir, ignore_errors=True)
            raise
    return run


def _secure_launch(launch: Launch, sc: Scenario, secure: str) -> None:
    """``--secure [DIR]``: every role's credentials, checked here (exit 2 naming the file);
    with no DIR, fresh ones for this run, in a private directory removed at its end."""
    from fleet.net.identity import LAUNCHER, SUPERVISOR, WORLD, agent_role, load_credentials
    from fleet.net.pki import make_keys

    if secure:
        keys = Path(secure)
    else:
        launch._keys_tmp = Path(tempfile.mkdtemp(prefix=f"fleet-keys-{launch.run_id}-"))
        keys = launch._keys_tmp / "keys"
        make_keys(sc, keys, days=7)
    try:
        for role in (WORLD, SUPERVISOR, LAUNCHER, *(agent_role(i) for i in sc.ids)):
            load_credentials(keys, role)
    except FleetError:
        if launch._keys_tmp is not None:
            shutil.rmtree(launch._keys_tmp, ignore_errors=True)
        raise
    launch.secure = keys


def launch(args: argparse.Namespace) -> int:
    return make_launch(
        args.config,
        args.out,
        args.clock,
        args.run_id,
        args.port,
        args.logs,
        args.quiet,
        getattr(args, "live", None),
        getattr(args, "live_host", "127.0.0.1"),
        getattr(args, "secure", None),
    ).run()


def check_port_free(port: int, host: str = "127.0.0.1", flag: str = "--port") -> None:
    """``--port`` (or ``--live``): the world (or the live server) must be able to listen
    there."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as err:
            raise BadInputError(
                f"{flag}: cannot listen on {host}:{port}: {err.strerror or err}"
            ) from None
