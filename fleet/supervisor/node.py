"""The supervisor process: records a networked run to MCAP and flags trouble as it happens.

It subscribes to everything under ``fleet/<run-id>/`` and to the run's liveliness tokens.
Zenoh callbacks only enqueue; one thread decodes, checks and writes, so a slow disk never
pushes back on the world. Every wire message goes to a ``/raw/<key>`` channel as received;
each ``world/state`` goes through the same :class:`~fleet.supervisor.monitor.Monitor` and
:class:`~fleet.record.writer.Recorder` as ``fleet sim``, with the link flags the world's radio
computed, so ``fleet report`` and ``fleet plot`` work unchanged.

What it tells others, over Zenoh (never as text on a pipe):
  supervisor/event     each event as it is recorded (violations, link drops, lost agents)
  supervisor/progress  every ``progress_every`` steps
  supervisor/ack       once every step up to the world's last is recorded: the end handshake
  supervisor/finished  once the record is closed, with what it holds

Out of touch: when the world's token goes (this supervisor's session dropped, or the world's),
it waits up to ``[network] rejoin_timeout`` for it to come back (Zenoh's client reconnects by
itself and declares the subscriptions again), then takes the world's next step, whatever its
number: the steps it never received are a ``steps_missed`` event and the summary's
``missing_steps``, and its Ack says so. A world not back by then is lost (``world lost``).

With ``--live PORT`` it also serves the record's Foxglove channels (fleet/record/foxglove.py) on a
WebSocket server, started before its liveliness token, so the server is up once the run is.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import math
import time
from pathlib import Path
from typing import Any

from fleet.core.config import Scenario
from fleet.core.errors import LaunchError
from fleet.core.geometry import RangeFilter
from fleet.core.wire import (
    AIR_FATES,
    Ack,
    Codec,
    Done,
    Event,
    Finished,
    Keys,
    Progress,
    State,
    Stats,
    Step,
    Summary,
    encode,
)
from fleet.net.role import (
    Liveliness,
    RoleNode,
    Sample,
    StopRequested,
    add_role_arguments,
    role_args,
    run,
)
from fleet.net.session import ZenohOptions
from fleet.record import open_recorder
from fleet.record.writer import Recorder, make_parent
from fleet.supervisor.monitor import GOAL_REACHED, Monitor

ROLE = "supervisor"
#: after the world's token went, how long the data path must be quiet to call it lost
WORLD_QUIET_S = 5.0
#: how long a state that skips steps waits for the world's token going to explain it (the
#: token and the data come on different subscribers, each with a thread of its own); one
#: not explained by then is not the run's next step
HOLD_S = 1.0

STATE: Codec[State] = Codec(State)
DONE: Codec[Done] = Codec(Done)
STATS: Codec[Stats] = Codec(Stats)


class Supervisor(RoleNode):
    def __init__(
        self,
        sc: Scenario,
        keys: Keys,
        opts: ZenohOptions,
        out: Path,
        clock: str,
        *,
        toml_text: str = "",
        progress_every: int = 100,
        live: tuple[str, int] | None = None,
    ) -> None:
        super().__init__(ROLE, keys, opts)
        self.live = live  # (host, port) of the live server, or None
        self.sc = sc
        self.out = out
        self.clock = clock
        self.toml_text = toml_text
        self.progress_every = progress_every
        self.monitor = Monitor(sc)
        self.rf = RangeFilter.for_scenario(sc)
        self.ids = sc.ids
        self._id_set = set(sc.ids)
        self.last_k = -1
        # realtime: the first step at which a missing command is news
        self._first_due = (
            max(1, math.floor(sc.network.stale_after / sc.run.dt + 1e-9))
            if clock == "realtime"
            else 0
        )
        self.done: Done | None = None
        self.acked = False
        self.stats: dict[int, Stats] = {}
        self.alive: set[int] = set()
        self.world_seen = False
        self.world_gone = False
        #: when the world's token went (time.monotonic; None while it is up)
        self._world_gone_at: float | None = None
        #: the world's token went since the last step recorded: the next may skip steps
        self._lost_touch = False
        #: states that skip steps, not explained yet, with when they came
        self._held: list[tuple[float, State]] = []
        #: the steps never received, as inclusive ranges
        self.missing: list[tuple[int, int]] = []
        self.rtf = 0.0
        self.late = 0
        self._own = keys.root + "/supervisor/"
        self._from_world = (keys.state, keys.done)
        self._pub: dict[str, Any] = {}
        #: the data plane (every observation and command), recorded raw and nothing more:
        #: Zenoh's callback appends them here (a deque's append is atomic) instead of waking
        #: this thread through the inbox 2 N times a step; each event it does wake for (a
        #: state, at the latest) writes them first, in the order they came
        self._raw_keys = frozenset([*(keys.obs(i) for i in sc.ids), *(keys.cmd(i) for i in sc.ids)])
        self._raw: collections.deque[tuple[str, bytes, int]] = collections.deque()

    def _say(self, key: str, msg: Any) -> None:
        pub = self._pub.get(key)
        if pub is not None:
            data = encode(msg)
            # --secure: the world takes only an Ack with the supervisor's origin tag
            tag = self.tag(ROLE, key, data) if key == self.keys.ack else None
            if tag is None:
                pub.put(data)
            else:
                pub.put(data, attachment=tag)

    def on_sample(self, sample: Any) -> None:
        """A Zenoh callback: the data plane goes to :attr:`_raw`, the rest to the inbox."""
        key = str(sample.key_expr)
        if key in self._raw_keys:
            self._raw.append((key, sample.payload.to_bytes(), time.time_ns()))
        else:
            super().on_sample(sample)

    def _write_raw(self, rec: Recorder) -> None:
        """Record the observations and commands that came so far."""
        raw = self._raw
        while raw:
            key, data, wall_ns = raw.popleft()
            rec.write_raw(key, data, wall_ns)

    def _handle(self, rec: Recorder, ev: Any) -> None:
        if self._raw:
            self._write_raw(rec)
        if isinstance(ev, Liveliness):
            if ev.role == "world":
                self._world_token(rec, ev.up)
            elif ev.role == "agent" and ev.id in self._id_set and ev.up:
                # a DELETE is not acted on here: the token and the agent's data travel on
                # different subscribers, so the world's State.dead (in order with the
                # steps) says when an agent was lost
                self.alive.add(ev.id)
            return
        if not isinstance(ev, Sample) or ev.key.startswith(self._own):
            return
        if ev.key in self._from_world and not self.genuine(ROLE, ev.key, ev.payload, ev.attachment):
            self.malformed += 1  # --secure: a state or an end not from the world: not recorded
            return
        rec.write_raw(ev.key, ev.payload, ev.wall_ns)
        if ev.key == self.keys.state:
            st = self.decode(ev.payload, STATE)
            if st is not None:
                self._step(rec, st)
        elif ev.key == self.keys.done:
            done = self.decode(ev.payload, DONE)
            if done is not None:
                self.done = done
        elif ev.key.endswith("/stats"):
            stats = self.decode(ev.payload, STATS)
            if (
                stats is not None
                and stats.id in self._id_set
                and ev.key == self.keys.stats(stats.id)
            ):
                self.stats[stats.id] = stats
            elif stats is not None:
                self.malformed += 1

    def _world_token(self, rec: Recorder, up: bool) -> None:
        if up:
            if self.world_gone and self._world_gone_at is not None:
                self.log.warning(
                    "the world is back after %.2f s out of touch",
                    time.monotonic() - self._world_gone_at,
                )
            self.world_seen = True
            self.world_gone = False
            self._world_gone_at = None
            return
        if not self.world_seen or self.world_gone:
            return
        self.world_gone = True
        self._world_gone_at = time.monotonic()
        self._lost_touch = True
        if self.done is None:
            self.log.warning(
                "the world is out of touch (its liveliness token went): waiting up to %g s "
                "for it to come back",
                self.sc.network.rejoin_timeout,
            )
        held, self._held = self._held, []
        for _, m in sorted(held, key=lambda h: h[1].k):
            self._step(rec, m)

    def _valid(self, m: State) -> bool:
        """Is this a state of the run, after the last one recorded? The world numbers its steps
        0, 1, 2, ... up to its horizon and stamps each with k * dt; anything else (replayed,
        forged) is not this run's truth. (Whether it skips steps is :meth:`_step`'s to judge.)"""
        ids = self._id_set
        n = len(self.ids)
        return (
            self.last_k < m.k <= self.sc.steps
            and m.t == m.k * self.sc.run.dt
            and len(m.x) == n
            and len(m.y) == n
            and len(m.theta) == n
            and len(m.cmd) == n
            and len(m.heard) == n
            and len(m.links) == len(self.rf.pairs)
            and set(m.dead) <= ids
            and set(m.stopped) <= ids
            and all(set(h) <= ids for h in m.heard)
            and (not m.age_steps or len(m.age_steps) == n)
            and (not m.air or len(m.air) == len(self.rf.pairs))
            and all(f < len(AIR_FATES) for f in m.air)
            and all(i in ids for i, _ in m.errors)
        )

    def _step(self, rec: Recorder, m: State) -> None:
        if not self._valid(m):
            self.malformed += 1
            return
        gap: Event | None = None
        if m.k > self.last_k + 1:
            if not self._lost_touch:
                # skips steps with no loss of touch seen (yet): held until the world's token
                # going explains it, else dropped (it is not the run's next step)
                self._held.append((time.monotonic(), m))
                return
            gap = self.monitor.steps_missed(self.last_k + 1, m.k - 1, m.k)
            self.missing.append((self.last_k + 1, m.k - 1))
            self.log.warning("%s", gap.line())
        self._lost_touch = False
        self._drop_held()
        self._record(rec, m, gap)

    def _drop_held(self, older_than: float | None = None) -> None:
        """Held states now behind the record (or held for longer than ``older_than`` s): not
        the run's, counted as malformed."""
        now = time.monotonic()
        keep = []
        for at, m in self._held:
            if m.k <= self.last_k + 1 or (older_than is not None and now - at > older_than):
                self.malformed += 1
            else:
                keep.append((at, m))
        self._held = keep

    def _record(self, rec: Recorder, m: State, gap: Event | None) -> None:
        positions = list(zip(m.x, m.y, strict=True))
        ids = self.ids
        stopped = m.stopped
        if m.k < self._first_due:
            stopped = []  # realtime: a first command is not due before stale_after
        check = self.monitor.observe(
            m.k,
            m.t,
            positions,
            dict(zip(ids, m.heard, strict=True)),
            m.links,
            age_steps=dict(zip(ids, m.age_steps, strict=False)) if m.age_steps else None,
            stopped=stopped,
            dead=m.dead,
            errors=m.errors,
            away=m.away,
            lost=dict(m.lost),
            air=m.air or None,
            held=m.held,
        )
        events = check.events if gap is None else [gap, *check.events]
        realtime = self.clock == "realtime" or bool(m.stopped)
        step = Step.of(
            m,
            min_c_agents=check.min_c_agents,
            min_c_obstacles=check.min_c_obstacles,
            c_region=check.c_region,
            near=check.near,
            near_obstacles=check.near_obstacles,
        )
        if not realtime:
            step.rtf = step.late = None
        rec.write_step(step, events)
        for ev in events:
            if ev.kind != GOAL_REACHED:
                self.log.warning("%s", ev.line())
                self._say(self.keys.event, ev)
        self.last_k = m.k
        self.rtf = m.rtf or 0.0
        self.late = m.late or 0
        if self.progress_every and m.k % self.progress_every == 0:
            self._say(
                self.keys.progress,
                Progress(
                    k=m.k, steps=self.sc.steps, t=m.t, rtf=self.rtf, events=self.monitor.counts
                ),
            )

    def run(self) -> int:
        keys = self.keys
        reason = "interrupted"
        live = None
        # the session first: a bad Zenoh flag must not leave an empty record in --out's place
        with (
            self.session() as s,
            contextlib.ExitStack() as stack,
        ):
            if self.live is not None:
                from fleet.record.foxglove import channels_for
                from fleet.record.live import LiveServer

                host, port = self.live
                live = stack.enter_context(LiveServer(channels_for(self.sc), host, port))
                self.log.info("live: %s", live.url)
            rec = stack.enter_context(
                open_recorder(
                    self.out,
                    self.sc,
                    mode="up",
                    toml_text=self.toml_text,
                    run_id=keys.run_id,
                    clock=self.clock,
                    live=live,
                )
            )
            import zenoh

            block = zenoh.CongestionControl.BLOCK
            for key in (keys.event, keys.progress, keys.ack, keys.finished):
                self._pub[key] = s.declare_publisher(key, congestion_control=block)
            s.declare_subscriber(keys.all, self.on_sample)
            s.liveliness().declare_subscriber(keys.alive_all, self.on_alive, history=True)
            self.settle_heap()
            token = s.liveliness().declare_token(keys.alive_supervisor)
            t0 = time.monotonic()
            try:
                reason = self._loop(rec)
            except BaseException as err:
                # a stop asked for is "interrupted"; anything else (the world never came, a
                # fault of the supervisor's own) is a failure, and the record says so
                if not isinstance(err, KeyboardInterrupt | SystemExit):
                    reason = "failed"
                raise
            finally:
                token.undeclare()
                while (ev := self.get_nowait()) is not None:
                    self._handle(rec, ev)
                self._write_raw(rec)
                self.malformed += len(self._held)  # never explained: not the run's steps
                self._held = []
                done = self.done
                summary = Summary(
                    steps=rec.steps,
                    reason=done.reason if done and reason != "incomplete" else reason,
                    malformed={
                        "supervisor": self.malformed,
                        "world": done.malformed if done else None,
                        "agents": {str(i): st.malformed for i, st in sorted(self.stats.items())},
                    },
                    received={
                        str(i): {str(j): n for j, n in st.received.items()}
                        for i, st in sorted(self.stats.items())
                    },
                    rtf=self.rtf,
                    late=self.late,
                    wall_s=done.wall_s if done else time.monotonic() - t0,
                    agents_lost=self.monitor.lost,
                    world_k=done.k if done else None,
                    link_stats=self.monitor.link_stats(done.links if done else None),
                    missing_steps=list(self.missing) or None,
                )
                rec.finish(summary)
                self._say(
                    keys.finished,
                    Finished(
                        path=str(self.out),
                        steps=rec.steps,
                        last_k=self.last_k,
                        world_k=done.k if done else None,
                        reason=summary.reason,
                    ),
                )
                self.log.info("record %s: %d steps (%s)", self.out, rec.steps, summary.reason)
        return 0

    def _loop(self, rec: Recorder) -> str:
        net = self.sc.network
        idle_limit = net.ready_timeout + 2 * net.command_timeout + net.rejoin_timeout
        last_activity = time.monotonic()
        stats_deadline: float | None = None
        end_deadline: float | None = None
        while True:
            now = time.monotonic()
            if self._held:
                self._drop_held(older_than=HOLD_S)
            if self.done is not None and self.last_k < self.done.k and self._lost_touch:
                # out of touch when the run ended: its last steps never came, nor will they
                # (they came before the Done, on the same subscriber)
                gap = self.monitor.steps_missed(self.last_k + 1, self.done.k, self.done.k)
                self.missing.append((self.last_k + 1, self.done.k))
                self.log.warning("%s", gap.line())
                rec.write_event(gap)
                self._say(self.keys.event, gap)
                self.last_k = self.done.k
                self._lost_touch = False
            if self.done is not None:
                if self.last_k >= self.done.k:
                    # every step is in: wait for the agents' final stats (they come after
                    # their End, through the world, which is the hub and stays up until the
                    # Ack), then confirm. Half of end_timeout, so the world is still waiting.
                    if stats_deadline is None:
                        stats_deadline = now + net.end_timeout / 2
                    want = self.alive - set(self.monitor.lost)
                    if all(i in self.stats for i in want) or now >= stats_deadline:
                        self._say(self.keys.ack, Ack(k=self.last_k, missing=list(self.missing)))
                        self.acked = True
                        return self.done.reason
                else:
                    if end_deadline is None:
                        end_deadline = now + net.end_timeout
                    if now >= end_deadline:
                        self.log.error(
                            "the world ended after step %d but only %d steps arrived: "
                            "the record is incomplete",
                            self.done.k,
                            self.last_k + 1,
                        )
                        return "incomplete"
            gone_at = self._world_gone_at
            if (
                self.world_gone
                and gone_at is not None
                and self.done is None
                and now - gone_at >= net.rejoin_timeout
                and now - last_activity > min(WORLD_QUIET_S, net.rejoin_timeout)
            ):
                # its token went, did not come back within rejoin_timeout, and its data
                # stopped: the world is gone for good (data can lag its token under load, so
                # quiet on the data path decides too)
                self.log.error(
                    "the world did not come back within network.rejoin_timeout = %g s: it is "
                    "lost, before the end of the run",
                    net.rejoin_timeout,
                )
                return "world lost"
            ev = self.get(0.1)
            if ev is None:
                self._write_raw(rec)
                if time.monotonic() - last_activity > idle_limit:
                    raise LaunchError(
                        f"supervisor: nothing from run {self.keys.run_id} for {idle_limit:g} s"
                        + ("" if self.world_seen else " (the world never appeared)")
                    )
                continue
            if isinstance(ev, StopRequested):
                return "interrupted"
            last_activity = time.monotonic()
            self._handle(rec, ev)


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_role_arguments(p)
    p.add_argument("--out", metavar="RUN.mcap", required=True)
    p.add_argument(
        "--live",
        type=int,
        metavar="PORT",
        help="serve the scene, log and plot live on this port (0: a free one)",
    )
    p.add_argument("--live-host", default="127.0.0.1", metavar="HOST")


def main(args: argparse.Namespace) -> int:
    r = role_args(args, ROLE)
    out = Path(args.out)
    make_parent(out)
    sup = Supervisor(
        r.sc,
        r.keys,
        r.opts,
        out,
        r.clock,
        toml_text=Path(args.config).read_text(encoding="utf-8"),
        live=None if args.live is None else (args.live_host, args.live),
    )
    return run(sup, sup.run)
