"""The supervisor process: records a networked run to MCAP and flags trouble as it happens.

It subscribes to everything under ``fleet/<run-id>/`` and to the run's liveliness tokens.
Zenoh callbacks only enqueue; one thread decodes, checks and writes, so a slow disk never
pushes back on the world. Every wire message goes to a ``/raw/<key>`` channel as received;
each ``world/state`` goes through the same :class:`~fleet.supervisor.monitor.Monitor` and
:class:`~fleet.core.record.Recorder` as ``fleet sim``, so ``fleet report`` and ``fleet plot``
work unchanged. Violations, link drops, missing commands and vanished agents are written as
events at the step they happen and printed as a line on stdout.
"""

from __future__ import annotations

import argparse
import math
import queue
import time
from pathlib import Path
from typing import Any

from fleet.core.config import Scenario
from fleet.core.control import Command
from fleet.core.errors import LaunchError, WireError
from fleet.core.record import Recorder, make_parent
from fleet.core.transport import ZenohOptions, log, open_session, role_setup, run_role
from fleet.core.wire import Done, Keys, State, Stats, decode
from fleet.supervisor.monitor import AGENT_LOST, COMMAND_MISSING, Event, Monitor, StepCheck

ROLE = "supervisor"
#: how long, after the world's Done, to wait for the agents' final stats
STATS_GRACE_S = 2.0
#: after the world's token went, how long the data path must be quiet to call it lost
WORLD_QUIET_S = 2.0


class Supervisor:
    def __init__(
        self,
        sc: Scenario,
        run_id: str,
        opts: ZenohOptions,
        out: Path,
        clock: str,
        *,
        toml_text: str = "",
        quiet: bool = False,
        progress_every: int = 100,
    ) -> None:
        self.sc = sc
        self.keys = Keys(run_id)
        self.opts = opts
        self.out = out
        self.clock = clock
        self.toml_text = toml_text
        self.quiet = quiet
        self.progress_every = progress_every
        self.q: queue.SimpleQueue[tuple[str, bytes, int]] = queue.SimpleQueue()
        self.monitor = Monitor(sc)
        self.ids = sc.ids
        self.malformed = 0
        self.last_k = -1
        self._id_set = set(sc.ids)
        # realtime: the first step at which a missing command is news
        self._first_due = (
            max(1, math.floor(sc.network.stale_after / sc.run.dt + 1e-9))
            if clock == "realtime"
            else 0
        )
        self.done: Done | None = None
        self.stats: dict[int, Stats] = {}
        self.alive: set[int] = set()
        self.gone: set[int] = set()
        self.world_seen = False
        self.world_gone = False
        self._stopped_prev: set[int] = set()
        self.rtf = 0.0
        self.late = 0

    def _on_sample(self, sample: Any) -> None:
        self.q.put((str(sample.key_expr), bytes(sample.payload.to_bytes()), time.time_ns()))

    def _on_alive(self, sample: Any) -> None:
        self.q.put(
            ("\x00alive", str(sample.kind).encode() + b" " + str(sample.key_expr).encode(), 0)
        )

    def say(self, line: str) -> None:
        if not self.quiet:
            print(line, flush=True)

    def _handle(self, rec: Recorder, key: str, payload: bytes, wall_ns: int) -> None:
        if key == "\x00alive":
            kind, _, k = payload.decode().partition(" ")
            who = self.keys.parse_alive(k)
            if who is None:
                return
            role, i = who
            if role == "world":
                if "PUT" in kind:
                    self.world_seen = True
                else:
                    self.world_gone = True
            elif role == "agent" and i is not None and i in self.ids and "PUT" in kind:
                # a DELETE is not acted on here: the token and the agent's data travel on
                # different subscribers, so the world's State.dead (in order with the
                # steps) says when an agent was lost
                self.alive.add(i)
            return
        rec.write_raw(key, payload, wall_ns)
        if key == self.keys.state:
            try:
                msg = decode(payload)
            except WireError:
                self.malformed += 1
                return
            if not isinstance(msg, State) or len(msg.x) != len(self.ids):
                self.malformed += 1
                return
            self._step(rec, msg)
        elif key == self.keys.done:
            try:
                d = decode(payload)
            except WireError:
                self.malformed += 1
                return
            if isinstance(d, Done):
                self.done = d
            else:
                self.malformed += 1
        elif key.endswith("/stats"):
            try:
                st = decode(payload)
            except WireError:
                self.malformed += 1
                return
            if isinstance(st, Stats) and st.id in self.ids:
                self.stats[st.id] = st
            else:
                self.malformed += 1

    def _step(self, rec: Recorder, m: State) -> None:
        ids = self._id_set
        if (
            m.k != self.last_k + 1
            or m.t != m.k * self.sc.run.dt
            or not set(m.dead) <= ids
            or not set(m.stopped) <= ids
            or any(not set(h) <= ids for h in m.heard)
        ):
            # replayed, forged or out of order: the world numbers its steps 0, 1, 2, ... and
            # stamps each with k * dt, so anything else is not part of this run's truth
            self.malformed += 1
            return
        positions = list(zip(m.x, m.y, strict=True))
        up = self.monitor.rf.up(positions)
        # a stopped agent reported nothing this step: judge its links by range alone
        audible = self.monitor.rf.audible(up)
        stopped_now = set(m.stopped)
        received = {
            i: (audible[i] if i in stopped_now else m.heard[n]) for n, i in enumerate(self.ids)
        }
        check: StepCheck = self.monitor.observe(m.k, m.t, positions, received, up)
        stopped = set(m.stopped) - set(m.dead)
        if m.k < self._first_due:
            stopped = set()  # realtime: a first command is not due before stale_after
        for i in sorted(stopped - self._stopped_prev):
            detail = f"no fresh command from agent {i}: stopped (u = omega = 0)"
            self.monitor.emit(Event(m.k, m.t, COMMAND_MISSING, (i,), detail), check.events)
        self._stopped_prev = stopped
        for i in sorted(set(m.dead) - self.gone):
            self.gone.add(i)
            detail = f"agent {i}'s process disappeared (liveliness token gone): stopped for good"
            self.monitor.emit(Event(m.k, m.t, AGENT_LOST, (i,), detail), check.events)
        poses = list(zip(m.x, m.y, m.theta, strict=True))
        cmds = [Command(*c) for c in zip(m.u, m.omega, m.V, m.phi, m.status, strict=True)]
        extra: dict[str, Any] | None = None
        if self.clock == "realtime" or m.stopped:
            extra = {"stopped": list(m.stopped), "rtf": m.rtf, "late": m.late}
        rec.write_step(m.k, m.t, poses, cmds, [list(h) for h in m.heard], check, extra)
        for ev in check.events:
            if ev.kind != "goal_reached":
                self.say(f"EVENT {ev.line()}")
        self.last_k = m.k
        self.rtf = m.rtf
        self.late = m.late
        if self.progress_every and m.k % self.progress_every == 0:
            self.say(f"PROGRESS {m.k} {self.sc.steps} {m.t:.3f}")

    def _finished(self) -> bool:
        return self.done is not None and self.last_k >= self.done.k

    def run(self) -> int:
        keys = self.keys
        reason = "interrupted"
        with (
            Recorder(
                self.out,
                self.sc,
                mode="up",
                toml_text=self.toml_text,
                run_id=keys.run_id,
                clock=self.clock,
            ) as rec,
            open_session(self.opts) as s,
        ):
            s.declare_subscriber(keys.all, self._on_sample)
            s.liveliness().declare_subscriber(keys.alive_all, self._on_alive, history=True)
            token = s.liveliness().declare_token(keys.alive_supervisor)
            t0 = time.monotonic()
            try:
                reason = self._loop(rec)
            finally:
                token.undeclare()
                self._drain(rec)
                summary: dict[str, Any] = {
                    "reason": self.done.reason if self.done else reason,
                    "malformed": {
                        "supervisor": self.malformed,
                        "world": self.done.malformed if self.done else None,
                        "agents": {str(i): st.malformed for i, st in sorted(self.stats.items())},
                    },
                    "received": {
                        str(i): {str(j): n for j, n in st.received.items()}
                        for i, st in sorted(self.stats.items())
                    },
                    "rtf": self.rtf,
                    "late": self.late,
                    "wall_s": self.done.wall_s if self.done else time.monotonic() - t0,
                    "agents_lost": sorted(self.gone),
                }
                rec.finish(summary)
                self.say(f"RECORD {self.out}")
        return 0

    def _drain(self, rec: Recorder) -> None:
        while True:
            try:
                key, payload, wall = self.q.get_nowait()
            except queue.Empty:
                return
            self._handle(rec, key, payload, wall)

    def _loop(self, rec: Recorder) -> str:
        net = self.sc.network
        idle_limit = net.ready_timeout + 2 * net.command_timeout
        last_activity = time.monotonic()
        stats_deadline: float | None = None
        while True:
            if self._finished():
                if stats_deadline is None:
                    stats_deadline = time.monotonic() + STATS_GRACE_S
                want = self.alive - self.gone
                if all(i in self.stats for i in want) or time.monotonic() >= stats_deadline:
                    return self.done.reason if self.done else "done"
            if (
                self.world_gone
                and self.done is None
                and time.monotonic() - last_activity > WORLD_QUIET_S
            ):
                # its token went and its data stopped: the world is gone for good (data can
                # lag its token under load, so quiet on the data path is what decides)
                log(ROLE, "the world disappeared before the end of the run")
                return "world lost"
            try:
                key, payload, wall = self.q.get(timeout=0.1)
            except queue.Empty:
                if time.monotonic() - last_activity > idle_limit:
                    raise LaunchError(
                        f"supervisor: nothing from run {self.keys.run_id} for {idle_limit:g} s"
                        + ("" if self.world_seen else " (the world never appeared)")
                    ) from None
                continue
            last_activity = time.monotonic()
            if key:
                self._handle(rec, key, payload, wall)


def main(args: argparse.Namespace) -> int:
    r = role_setup(args)
    out = Path(args.out)
    make_parent(out)
    sup = Supervisor(
        r.sc,
        r.run_id,
        r.opts,
        out,
        r.clock,
        toml_text=Path(args.config).read_text(encoding="utf-8"),
        quiet=args.quiet,
    )
    return run_role(ROLE, sup.run)
