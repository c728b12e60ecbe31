"""The world process: ground truth, the emulated radio and the clock, over Zenoh.

Every step k it publishes, for each live agent i, one :class:`~fleet.core.wire.Obs` on
``agent/<i>/obs``: i's own pose and the positions of the neighbours its radio lets through. It
then collects the commands, publishes the ground truth (``world/state``, with the radio's link
flags) and integrates.

Clock modes:
  lockstep  step k+1 waits for every live agent's command of step k (deadline
            ``command_timeout``); a missing command stops that agent for the step.
  realtime  steps on the wall clock at dt; applies each agent's latest command (zero-order
            hold) and stops an agent whose command is older than ``stale_after``.

An agent whose liveliness token goes (its process froze past its lease, its host was cut off)
is *away*: stopped, its radio off, and taken back when its token returns, at the start of the
next step (its first observation then says ``rejoined``); in lockstep the world waits for it
there, so that the run goes on as if nothing had happened. One that is not back within
``[network] rejoin_timeout`` (counted from its thaw for a freeze on purpose), or whose process
``fleet up`` saw end (:class:`~fleet.core.wire.Exited`), or that is killed on purpose, is lost
for good.

An external robot (``external = true``, real time only) is not integrated: each step it is
where its newest :class:`~fleet.core.wire.Pose` on ``agent/<i>/pose`` says. One whose pose is
older than ``[network] pose_timeout`` is *held* (stopped, its radio off) until its poses come
again; one held for ``rejoin_timeout`` is lost for good.

The end of a run is a handshake: the world publishes :class:`~fleet.core.wire.Done` and keeps
its session open until the supervisor confirms, with :class:`~fleet.core.wire.Ack`, that every
step up to the last is in the record, or until ``[network] end_timeout``. A missing
confirmation is reported and makes the world exit 3.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fleet.core.config import Scenario
from fleet.core.control import STOP
from fleet.core.errors import LaunchError, WireError
from fleet.core.wire import (
    Ack,
    Cmd,
    Codec,
    Done,
    End,
    Exited,
    FaultAck,
    FaultReq,
    Keys,
    Obs,
    Pose,
    State,
    encode,
)
from fleet.net.acl import access_control
from fleet.net.identity import SUPERVISOR, agent_role
from fleet.net.role import (
    HangReport,
    Liveliness,
    Note,
    RoleNode,
    Sample,
    StopRequested,
    add_role_arguments,
    role_args,
    run,
)
from fleet.net.session import ZenohOptions
from world.model import WorldModel
from world.radio import link_count

ROLE = "world"
#: the world's exit code when the supervisor never confirmed the end of the run
EXIT_UNCONFIRMED = 3
#: how long a supervisor whose token went still has for its Ack to be read
ACK_GRACE_S = 2.0

#: how long the world waits, in lockstep, for the launcher to carry out a process fault
FAULT_ACK_S = 10.0

#: a put that Zenoh holds longer than this (s) is reported: the whole run waits on the world's
#: puts (``BLOCK``), so a link that is stuck or full shows here first, named
SLOW_PUT_S = 1.0

#: a step that takes longer than this (s; more in lockstep, see WorldNode._hang_limit) gets
#: every thread's stack on stderr: a hang shows where it is, in the world's log
HANG_S = 15.0

CMD: Codec[Cmd] = Codec(Cmd)
ACK: Codec[Ack] = Codec(Ack)
FAULT_ACK: Codec[FaultAck] = Codec(FaultAck)
EXITED: Codec[Exited] = Codec(Exited)
POSE: Codec[Pose] = Codec(Pose)


@dataclass(frozen=True, slots=True)
class _StepAnswered(Note):
    """Lockstep: every live agent has answered step ``k`` (put by the collector)."""

    k: int


class _Collector:
    """Lockstep: gathers the current step's commands in Zenoh's callback thread, and wakes the
    world's main thread once a step, when every live agent has answered, instead of once per
    command. It makes no Zenoh call and never blocks, as a callback must."""

    def __init__(
        self,
        cmd_keys: dict[str, int],
        inbox: Any,
        genuine: Callable[[str, str, bytes, bytes | None], bool] | None = None,
    ) -> None:
        self._lock = threading.Lock()
        self._cmd_keys = cmd_keys
        #: --secure: the origin check of a command (agent i's tag on agent i's key)
        self._genuine = genuine
        self._inbox = inbox
        self.k = -1
        self.got: dict[int, Cmd] = {}
        self.want: frozenset[int] = frozenset()
        self._woken = True
        self.malformed = 0
        self.late = 0

    def begin(self, k: int, want: set[int]) -> None:
        """Before step k's observations go out: collect answers to step k."""
        with self._lock:
            self.k, self.got, self.want, self._woken = k, {}, frozenset(want), False

    def on_sample(self, sample: Any) -> None:
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        try:
            c = CMD.decode(payload)
        except WireError:
            c = None
        if c is not None and self._genuine is not None:
            att = sample.attachment
            if not self._genuine(
                agent_role(c.id), key, payload, None if att is None else att.to_bytes()
            ):
                c = None  # not from the agent it names: counted below
        with self._lock:
            if c is None or self._cmd_keys.get(key) != c.id:
                self.malformed += 1  # the key, not the payload, says who sent it
            elif c.k == self.k:
                self.got[c.id] = c
                if not self._woken and self.want <= self.got.keys():
                    self._woken = True
                    self._inbox.put(_StepAnswered(self.k))
            elif c.k < self.k:
                self.late += 1
            else:  # an answer to an observation not sent yet: not from this run
                self.malformed += 1

    def retarget(self, want: set[int]) -> bool:
        """The live agents changed: is the step answered by those left?"""
        with self._lock:
            self.want = frozenset(want)
            return self.want <= self.got.keys()

    def take(self) -> dict[int, Cmd]:
        with self._lock:
            self._woken = True
            return dict(self.got)


class _Interrupted(Exception):
    """A stop signal arrived during a wait: end the run before the current step's state."""


class WorldNode(RoleNode):
    def __init__(
        self,
        sc: Scenario,
        keys: Keys,
        opts: ZenohOptions,
        clock: str,
        expect_supervisor: bool = True,
    ) -> None:
        super().__init__(ROLE, keys, opts, sc.ids)
        self.sc = sc
        self.clock = clock
        self.expect_supervisor = expect_supervisor
        self.ids = sc.ids
        self.index = {a: n for n, a in enumerate(self.ids)}
        self.alive: set[int] = set()
        self.dead: set[int] = set()
        #: agents out of touch (their token went), with when their rejoin clock started
        #: (time.monotonic); stopped and off the air until they come back or time out
        self.away: dict[int, float] = {}
        #: away agents whose token is back: taken back at the start of the next step
        self.returning: set[int] = set()
        #: agents whose next observation says ``rejoined``
        self._rejoined: set[int] = set()
        #: agents lost for good since the last state, and why (the state carries it)
        self._lost_why: dict[int, str] = {}
        self.supervisor_up = False
        #: when the supervisor's token went (time.monotonic; None: it is up, or never was)
        self._supervisor_gone_at: float | None = None
        self.running = False  # the steps have started (before: a token back is just up)
        self.acked = -2  # the last step the supervisor confirmed (-2: none)
        #: the steps the supervisor's Ack says its record never received
        self.ack_missing: list[tuple[int, int]] = []
        #: the end of the run as sent (End to the agents, Done), sent again to a process that
        #: comes back during the end handshake (it was out of touch when they went)
        self._end: bytes | None = None
        self._done: bytes | None = None
        self._pub_done: Any = None
        self.late = 0
        # realtime: each message is delayed by its exact delay, on the wall clock
        self.model = WorldModel(sc, exact_delays=clock == "realtime")
        self.faults = self.model.faults
        self.frozen: set[int] = set()  # frozen on purpose ([[faults]]): not waited for
        self._fault_acks: dict[tuple[int, str], FaultAck] = {}
        self._errors_seen: set[int] = set()
        self._pub_fault: Any = None
        self._pub_obs: dict[int, Any] = {}
        self._obs_keys = {i: keys.obs(i) for i in self.ids}
        self._cmd_keys = {keys.cmd(i): i for i in self.ids}
        self.collector = _Collector(
            self._cmd_keys, self.inbox, None if self.origin is None else self.genuine
        )
        #: external robots (``external = true``): their pose keys, their newest pose (with
        #: when it came, time.monotonic) and those held since (their pose stopped coming)
        self._pose_keys = {keys.pose(i): i for i in sc.external}
        self._poses: dict[int, tuple[float, Pose]] = {}
        self.held: dict[int, float] = {}
        self.k = -1  # the last step whose ground truth (world/state) was published
        self.slow_puts = 0  # puts held longer than SLOW_PUT_S
        self.ended = False  # the run is over (agents leaving now is no news)

    # ---- inbox ----
    def _handle(self, ev: Any) -> Cmd | None:
        """Act on one inbox event; a command that is well formed and came on its own key is
        returned for the caller to use. The key, not the payload, says who sent it."""
        if isinstance(ev, StopRequested):
            raise _Interrupted
        if isinstance(ev, Liveliness):
            if ev.role == "agent" and ev.id in self.index:
                self._agent_token(ev.id, ev.up)
            elif ev.role == "supervisor":
                self.supervisor_up = ev.up
                if ev.up:
                    self._supervisor_gone_at = None
                elif self._supervisor_gone_at is None:
                    self._supervisor_gone_at = time.monotonic()
            return None
        if not isinstance(ev, Sample):
            return None
        if ev.key == self.keys.exited:
            ex = self.decode(ev.payload, EXITED)
            if ex is not None:
                self._exited(ex)
            return None
        if ev.key == self.keys.ack:
            if not self.genuine(SUPERVISOR, ev.key, ev.payload, ev.attachment):
                self.malformed += 1
                return None
            ack = self.decode(ev.payload, ACK)
            if ack is not None and ack.k >= self.acked:
                self.acked = ack.k
                self.ack_missing = list(ack.missing)
            return None
        if ev.key in self._pose_keys:
            self._pose_in(self._pose_keys[ev.key], ev)
            return None
        if ev.key == self.keys.fault_ack:
            fa = self.decode(ev.payload, FAULT_ACK)
            if fa is not None:
                self._fault_acks[fa.fault, fa.action] = fa
            return None
        c = self.decode(ev.payload, CMD)
        if c is not None and (
            self._cmd_keys.get(ev.key) != c.id
            or not self.genuine(agent_role(c.id), ev.key, ev.payload, ev.attachment)
        ):
            self.malformed += 1
            return None
        return c

    def _pose_in(self, i: int, ev: Sample) -> None:
        """External robot i's pose came: kept if it is the newest (by the robot's stamp)."""
        p = self.decode(ev.payload, POSE)
        if p is None:
            return
        if p.id != i or not self.genuine(agent_role(i), ev.key, ev.payload, ev.attachment):
            self.malformed += 1  # the key, not the payload, says who sent it
            return
        prev = self._poses.get(i)
        if prev is None or p.stamp >= prev[1].stamp:
            self._poses[i] = (time.monotonic(), p)

    def _place_external(self, k: int) -> None:
        """At the start of step k: put each external robot where its newest pose says; hold
        one whose pose is older than ``[network] pose_timeout`` (stopped, its radio off), take
        it back once its poses come again, and lose it after ``rejoin_timeout`` without."""
        if not self._pose_keys:
            return
        net = self.sc.network
        now = time.monotonic()
        for i in self.sc.external:
            if i in self.dead:
                continue
            got = self._poses.get(i)
            if got is not None and now - got[0] <= net.pose_timeout:
                p = got[1]
                self.model.place(i, (p.x, p.y, p.theta))
                since = self.held.pop(i, None)
                if since is not None:
                    self._rejoined.add(i)
                    self.log.warning(
                        "step %d: external robot %d's poses are back after %.2f s: driven again",
                        k,
                        i,
                        now - since,
                    )
                continue
            if i not in self.held:
                self.held[i] = now
                self.log.warning(
                    "step %d: external robot %d sent no pose for %g s (network.pose_timeout): held",
                    k,
                    i,
                    net.pose_timeout,
                )
            elif now - self.held[i] >= net.rejoin_timeout:
                del self.held[i]
                why = f"sent no pose within network.rejoin_timeout = {net.rejoin_timeout:g} s"
                self._lose(i, why)
                # its law's process is still there, waiting: it ends now, in order
                self._send_obs(i, encode(End(k=k, reason=f"external robot {why}")))

    def _agent_token(self, i: int, up: bool) -> None:
        """Agent i's liveliness token came (``up``) or went."""
        if i in self.dead:
            if up and not self.ended:
                self.log.warning("agent %d is back, but it was lost for good: it stays stopped", i)
            return
        if up:
            if i in self.away and self.running:
                self.returning.add(i)  # taken back at the start of the next step
            else:
                self.away.pop(i, None)
                self.alive.add(i)
            return
        self.returning.discard(i)
        if i in self.alive:
            self.alive.discard(i)
            self.away.setdefault(i, time.monotonic())
            if not self.ended:
                self.log.warning(
                    "agent %d is out of touch (its liveliness token went): stopped; it has "
                    "network.rejoin_timeout = %g s to come back",
                    i,
                    self.sc.network.rejoin_timeout,
                )

    def _exited(self, ex: Exited) -> None:
        """``fleet up`` saw agent ``ex.agent``'s process end: it will not come back."""
        i = ex.agent
        if i not in self.index or i in self.dead:
            return
        self._lose(i, f"ended (its process exited with code {ex.code}, seen by fleet up)")

    def _lose(self, i: int, why: str) -> None:
        """Agent i is lost for good: stopped from now on; the next state says why."""
        self.alive.discard(i)
        self.away.pop(i, None)
        self.returning.discard(i)
        self.frozen.discard(i)
        self.dead.add(i)
        self._lost_why[i] = why
        if not self.ended:
            self.log.warning("agent %d %s: lost for good, stopped from now on", i, why)

    def _roll_call(self, k: int) -> None:
        """At the start of step k: take back the agents whose token returned, and lose those
        out of touch for longer than rejoin_timeout (a frozen one's clock starts at its thaw)."""
        now = time.monotonic()
        for i in sorted(self.returning):
            since = self.away.pop(i, now)
            self.alive.add(i)
            self._rejoined.add(i)
            self.log.warning(
                "step %d: agent %d is back after %.2f s out of touch: driven again",
                k,
                i,
                now - since,
            )
        self.returning.clear()
        limit = self.sc.network.rejoin_timeout
        for i, since in sorted(self.away.items()):
            if i not in self.frozen and now - since >= limit:
                self._lose(
                    i,
                    f"did not come back within network.rejoin_timeout = {limit:g} s of its "
                    "liveliness token going",
                )

    def _await_away(self, k: int) -> None:
        """Lockstep, at the start of step k: wait for the agents out of touch (not frozen on
        purpose) to come back, each until its rejoin_timeout, so that the run goes on as it
        would have; then take them back (or lose them)."""
        self._roll_call(k)
        limit = self.sc.network.rejoin_timeout
        waiting = sorted(set(self.away) - self.frozen)
        if waiting:
            self.log.warning(
                "step %d: waiting up to %g s for agent(s) %s to come back", k, limit, waiting
            )
        while waiting := sorted(set(self.away) - self.frozen - self.returning):
            left = min(self.away[i] for i in waiting) + limit - time.monotonic()
            if left <= 0:
                self._roll_call(k)  # loses those whose time is up
                continue
            ev = self.get(left)
            if ev is not None:
                self._handle(ev)  # a command this early is stale: dropped
        self._roll_call(k)

    def _send(self, pub: Any, role: str, key: str, data: bytes, tagged: bool = True) -> None:
        """Publish ``data`` for ``role`` on ``key``; with --secure, with its origin tag (unless
        not ``tagged``). A put that Zenoh held for more than :data:`SLOW_PUT_S` is logged, with
        the key and the time."""
        t0 = time.monotonic()
        if self.origin is None or not tagged:
            pub.put(data)
        else:
            pub.put(data, attachment=self.origin.tag(role, key, data))
        took = time.monotonic() - t0
        if took > SLOW_PUT_S:
            self.slow_puts += 1
            self.log.warning(
                "after step %d: a put on %s (for %s) was held %.2f s by Zenoh: its link is "
                "stuck or full, and the run waited",
                self.k,
                key,
                role,
                took,
            )

    def _send_obs(self, i: int, data: bytes) -> None:
        self._send(self._pub_obs[i], agent_role(i), self._obs_keys[i], data)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.sc.network.ready_timeout
        want = set(self.ids)
        while True:
            missing = want - self.alive
            sup_ok = self.supervisor_up or not self.expect_supervisor
            no_pose = [i for i in self.sc.external if i not in self._poses]
            if not missing and sup_ok and not no_pose:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                what = [f"agent {i}" for i in sorted(missing)]
                what += [f"external robot {i}'s pose on {self.keys.pose(i)}" for i in no_pose]
                if not sup_ok:
                    what.append("the supervisor")
                raise LaunchError(
                    f"world: not ready after {self.sc.network.ready_timeout:g} s: "
                    f"waiting for {', '.join(what)}"
                )
            ev = self.get(left)
            if ev is not None:
                self._handle(ev)  # a good command this early is stale: dropped

    def run(self) -> int:
        keys = self.keys
        with self.session() as s:
            import zenoh

            block = zenoh.CongestionControl.BLOCK
            pub_obs = {
                i: s.declare_publisher(keys.obs(i), congestion_control=block) for i in self.ids
            }
            pub_state = s.declare_publisher(keys.state, congestion_control=block)
            pub_done = s.declare_publisher(keys.done, congestion_control=block)
            self._pub_done = pub_done
            lockstep = self.clock == "lockstep"
            s.declare_subscriber(
                keys.cmd_all, self.collector.on_sample if lockstep else self.on_sample
            )
            s.declare_subscriber(keys.ack, self.on_sample)
            s.declare_subscriber(keys.fault_ack, self.on_sample)
            s.declare_subscriber(keys.exited, self.on_sample)
            for key in self._pose_keys:
                s.declare_subscriber(key, self.on_sample)
            self._pub_fault = s.declare_publisher(keys.fault_req, congestion_control=block)
            self._pub_obs = pub_obs
            s.liveliness().declare_subscriber(keys.alive_all, self.on_alive, history=True)
            self.settle_heap()
            token = s.liveliness().declare_token(keys.alive_world)
            try:
                self.log.info(
                    "run %s: waiting for %d agents%s",
                    keys.run_id,
                    len(self.ids),
                    " and the supervisor" if self.expect_supervisor else "",
                )
                t_wall0 = time.monotonic()
                reason = "interrupted"
                try:
                    self._wait_ready()
                    self.log.info(
                        "all ready; %s clock, %d steps at dt = %g",
                        self.clock,
                        self.sc.steps,
                        self.sc.run.dt,
                    )
                    t_wall0 = time.monotonic()
                    self.running = True
                    reason = self._loop(pub_obs, pub_state, t_wall0)
                except _Interrupted:
                    reason = "interrupted"
                except BaseException:
                    # not ready in time, or a fault of the world's own: the others are told
                    # so (an interrupt is a stop asked for), and the error goes on up
                    reason = "failed"
                    raise
                finally:
                    self.ended = True
                    k = self.k
                    wall = time.monotonic() - t_wall0
                    end = encode(End(k=k, reason=reason))
                    self._end = end
                    for i in self.ids:
                        self._send_obs(i, end)
                    self.malformed += self.collector.malformed
                    self.late += self.collector.late
                    done = Done(
                        k=k,
                        reason=reason,
                        malformed=self.malformed,
                        late=self.late,
                        wall_s=wall,
                        links=[link_count(c) for c in self.model.radio.counts()],
                    )
                    self._done = encode(done)
                    self._send(pub_done, SUPERVISOR, keys.done, self._done)
                    self.log.info(
                        "done after step %d (%s), %.2f s wall, %d malformed, %d late%s",
                        k,
                        reason,
                        wall,
                        self.malformed,
                        self.late,
                        f", {self.slow_puts} slow puts" if self.slow_puts else "",
                    )
                confirmed = self._await_ack(k)
            finally:
                token.undeclare()
        return 0 if confirmed else EXIT_UNCONFIRMED

    def _await_ack(self, k: int) -> bool:
        """The end handshake: wait until the supervisor has confirmed step ``k``.

        Its Ack and its liveliness token travel on different subscribers (each with a thread of
        its own), so the token can be seen going before the Ack that was sent earlier is read:
        a supervisor that is gone still gets ``ACK_GRACE_S`` for that."""
        if not self.expect_supervisor:
            return True
        timeout = self.sc.network.end_timeout
        deadline = time.monotonic() + timeout
        # a supervisor whose token went may be out of touch, not gone: it has rejoin_timeout
        # to come back (and at least ACK_GRACE_S for an Ack it sent before it went)
        grace = max(ACK_GRACE_S, self.sc.network.rejoin_timeout)
        while self.acked < k:
            now = time.monotonic()
            gone_deadline: float | None = None
            if not self.supervisor_up:
                if self._supervisor_gone_at is None:
                    self._supervisor_gone_at = now
                gone_deadline = self._supervisor_gone_at + grace
            if gone_deadline is not None and now >= gone_deadline:
                self.log.error(
                    "the supervisor is gone before it confirmed step %d: "
                    "the record may be incomplete",
                    k,
                )
                return False
            if now >= deadline:
                self.log.error(
                    "the supervisor did not confirm step %d within end_timeout = %g s: "
                    "the record may be incomplete",
                    k,
                    timeout,
                )
                return False
            ev = self.get(min(deadline, gone_deadline or deadline) - now)
            if ev is not None and not isinstance(ev, StopRequested):
                self._handle(ev)
                if isinstance(ev, Liveliness) and ev.up:
                    self._resend_end(ev)
        if self.ack_missing:
            gaps = ", ".join(f"{a}-{b}" for a, b in self.ack_missing)
            self.log.error(
                "the supervisor confirmed the end at step %d, but its record misses steps %s "
                "(it was out of touch): the record is incomplete",
                k,
                gaps,
            )
            return False
        self.log.info("the supervisor confirmed every step up to %d", k)
        return True

    def _resend_end(self, ev: Liveliness) -> None:
        """A process back during the end handshake missed the end: it gets it again (the
        supervisor the Done, an agent its End)."""
        if ev.role == "supervisor" and self._done is not None and self._pub_done is not None:
            self._send(self._pub_done, SUPERVISOR, self.keys.done, self._done)
        elif ev.role == "agent" and ev.id in self._pub_obs and self._end is not None:
            self._send_obs(ev.id, self._end)

    def _off(self) -> set[int]:
        """The agents whose radio is off: dead, frozen, out of touch, or held (an external
        robot whose poses stopped)."""
        return self.dead | self.frozen | self.away.keys() | self.held.keys()

    def _publish_obs(self, k: int, t: float, pub_obs: dict[int, Any]) -> list[bool]:
        off = self._off()
        up, got = self.model.sense(off)
        poses = self.model.poses
        for i in self.ids:
            if i in off:
                continue
            p = poses[self.index[i]]
            back = i in self._rejoined
            obs = Obs(k=k, t=t, x=p[0], y=p[1], theta=p[2], nbrs=got[i], rejoined=back)
            self._send_obs(i, encode(obs))
            if back:
                self._rejoined.discard(i)
        return up

    def _process_faults(self, k: int, lockstep: bool) -> None:
        """Step k's process faults: ask the launcher for the signal (lockstep: and wait until
        it is sent, so the fault falls on this very step), and stop the agent here from now
        on (killed: for good; frozen: until its thaw)."""
        for act in self.faults.actions(k):
            req = FaultReq(k=k, fault=act.fault, action=act.action, agent=act.agent)
            self._send(self._pub_fault, "fleet up", self.keys.fault_req, encode(req), tagged=False)
            self.log.warning(
                "step %d: faults[%d]: %s agent %d", k, act.fault, act.action, act.agent
            )
            if lockstep:
                self._await_fault(act.fault, act.action)
            if act.action == "kill":
                self.alive.discard(act.agent)
                self.dead.add(act.agent)
                self.frozen.discard(act.agent)
                self.away.pop(act.agent, None)
                self.returning.discard(act.agent)
                # a process the launcher could not kill (or run by hand) ends all the same
                self._send_obs(act.agent, encode(End(k=k, reason="killed ([[faults]])")))
            elif act.action == "stop":
                self.frozen.add(act.agent)
            else:
                self.frozen.discard(act.agent)
                if act.agent in self.away:  # its token went while it was frozen: its rejoin
                    self.away[act.agent] = time.monotonic()  # clock starts now

    def _await_fault(self, fault: int, action: str) -> None:
        deadline = time.monotonic() + FAULT_ACK_S
        while (fault, action) not in self._fault_acks:
            left = deadline - time.monotonic()
            if left <= 0:
                self.log.error(
                    "faults[%d] (%s): no launcher confirmed the signal within %g s; the world "
                    "applies it to the run all the same",
                    fault,
                    action,
                    FAULT_ACK_S,
                )
                return
            ev = self.get(left)
            if ev is not None:
                self._handle(ev)  # a command this early is stale: dropped
        ack = self._fault_acks[fault, action]
        if not ack.ok:
            self.log.error("faults[%d] (%s): the launcher could not: %s", fault, action, ack.detail)

    def _new_errors(self, got: dict[int, Cmd]) -> list[tuple[int, str]]:
        """Agents whose law raised, reported once each (with the first command that says so)."""
        out = []
        for i in self.ids:
            c = got.get(i)
            if c is not None and c.error is not None and i not in self._errors_seen:
                self._errors_seen.add(i)
                out.append((i, c.error))
        return out

    def _all_within(self) -> bool:
        tol = self.sc.run.goal_tolerance
        return all(
            math.hypot(p[0] - a.goal[0], p[1] - a.goal[1]) <= tol
            for p, a in zip(self.model.poses, self.sc.agents, strict=True)
        )

    def _loop(self, pub_obs: dict[int, Any], pub_state: Any, t_wall0: float) -> str:
        with HangReport(self._hang_limit()) as hang:
            return self._steps(pub_obs, pub_state, t_wall0, hang)

    def _hang_limit(self) -> float:
        """How long one step may take before the world dumps its threads' stacks: longer than
        any wait of its own (a lockstep step waits up to command_timeout, a fault's signal up
        to FAULT_ACK_S, agents out of touch up to rejoin_timeout; a realtime step, none)."""
        net = self.sc.network
        if self.clock != "lockstep":
            return HANG_S
        return max(HANG_S, 2 * net.command_timeout + FAULT_ACK_S + net.rejoin_timeout)

    def _steps(
        self, pub_obs: dict[int, Any], pub_state: Any, t_wall0: float, hang: HangReport
    ) -> str:
        sc = self.sc
        dt = sc.run.dt
        last = sc.steps
        lockstep = self.clock == "lockstep"
        latest: dict[int, Cmd] = {}
        stale_steps = max(1, math.floor(sc.network.stale_after / dt + 1e-9))
        for k in range(last + 1):
            hang.kick()
            if self.stopping:
                return "interrupted"
            t = k * dt
            self.model.step = k
            if self.faults:
                self._process_faults(k, lockstep)
            if lockstep:
                self._await_away(k)
                self.collector.begin(k, self.alive - self.frozen)
            else:
                self._roll_call(k)
            self._place_external(k)
            up = self._publish_obs(k, t, pub_obs)
            if lockstep:
                got = self._collect(k)
            else:
                self._drain(latest, k)
                got = {
                    i: c
                    for i, c in latest.items()
                    if i in self.alive
                    and i not in self.frozen
                    and i not in self.held
                    and k - c.k <= stale_steps
                }
            cmds = [got[i].cmd if i in got else STOP for i in self.ids]
            wall = time.monotonic() - t_wall0
            state = State(
                k=k,
                t=t,
                x=[p[0] for p in self.model.poses],
                y=[p[1] for p in self.model.poses],
                theta=[p[2] for p in self.model.poses],
                cmd=cmds,
                heard=[got[i].heard if i in got else [] for i in self.ids],
                links=up,
                age_steps=[got[i].age_steps if i in got else [] for i in self.ids],
                errors=self._new_errors(got),
                stopped=[i for i in self.ids if i not in got],
                away=sorted(self.away),
                dead=sorted(self.dead),
                lost=sorted(self._lost_why.items()),
                held=sorted(self.held),
                air=self.model.air_fates(),
                rtf=t / wall if wall > 0 else 0.0,
                late=self.late + self.collector.late,
            )
            self._send(pub_state, SUPERVISOR, self.keys.state, encode(state))
            self._lost_why.clear()
            self.k = k
            if sc.run.stop_when_done and self._all_within():
                return "all_reached"
            if k == last:
                break
            self.model.advance(cmds)
            if not lockstep:
                self._sleep_until(t_wall0 + (k + 1) * dt, latest, k, t_wall0)
        return "horizon"

    def _collect(self, k: int) -> dict[int, Cmd]:
        """Lockstep: every live agent's command for step k, or what came by the deadline."""
        timeout = self.sc.network.command_timeout
        deadline = time.monotonic() + timeout
        if self.collector.retarget(
            self.alive - self.frozen
        ):  # nobody left to wait for (or all in already)
            return self.collector.take()
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                got = self.collector.take()
                missing = sorted(self.alive - set(got))
                self.log.warning(
                    "step %d: no command from agent(s) %s within %g s; stopped for this step",
                    k,
                    missing,
                    timeout,
                )
                return got
            ev = self.get(left)
            if isinstance(ev, _StepAnswered):
                if ev.k == k:
                    return self.collector.take()
            elif ev is not None:
                self._handle(ev)
                if isinstance(ev, Liveliness) and self.collector.retarget(self.alive - self.frozen):
                    return self.collector.take()

    def _take(self, latest: dict[int, Cmd], k: int, ev: Any) -> None:
        c = self._handle(ev)
        if c is None:
            return
        if c.k > k:  # an answer to an observation not sent yet: not from this run
            self.malformed += 1
            return
        if c.k < k - 1:
            self.late += 1
        prev = latest.get(c.id)
        if prev is None or c.k >= prev.k:
            latest[c.id] = c

    def _drain(self, latest: dict[int, Cmd], k: int) -> None:
        while (ev := self.get_nowait()) is not None:
            self._take(latest, k, ev)

    def _sleep_until(self, when: float, latest: dict[int, Cmd], k: int, t_wall0: float) -> None:
        """Realtime, between steps k and k + 1: take commands, and publish each delayed position
        when it is due (as an observation of step k that tops up its neighbours)."""
        radio = self.model.radio
        while (left := when - time.monotonic()) > 0:
            due = radio.next_due()
            if due is not None and t_wall0 + due < when:
                left = t_wall0 + due - time.monotonic()
                if left <= 0:
                    self._publish_due(k, time.monotonic() - t_wall0)
                    continue
            ev = self.get(left)
            if ev is not None:
                self._take(latest, k, ev)

    def _publish_due(self, k: int, now: float) -> None:
        off = self._off()
        got = self.model.radio.deliver_until(now, k, off)
        poses = self.model.poses
        t = k * self.sc.run.dt
        for i, nbrs in got.items():
            # the pose is the next step's (already integrated): an agent takes only the
            # neighbours of an observation of a step it has seen
            p = poses[self.index[i]]
            self._send_obs(i, encode(Obs(k=k, t=t, x=p[0], y=p[1], theta=p[2], nbrs=nbrs)))


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_role_arguments(p)
    p.add_argument("--no-supervisor", action="store_true", help="do not wait for a supervisor")


def rx_threads(clients: int) -> int:
    """The receive threads of a hub with this many clients: closing the TCP link of a client
    that was cut off (its socket still holding data) blocks the thread that closes it for up
    to Zenoh's 10 s linger (eclipse-zenoh/zenoh#1101), so there are two for each client (its
    old link closing, and its new one) and two more, never fewer than 8."""
    return max(8, 2 * clients + 2)


def world_runtime(agents: int) -> str:
    """The world's ``ZENOH_RUNTIME``: :func:`rx_threads` for its clients (the agents, the
    supervisor, the launcher). Over a Unix socket (``fleet up``) no close lingers at all."""
    return f"(rx: (worker_threads: {rx_threads(agents + 2)}))"


def main(args: argparse.Namespace) -> int:
    r = role_args(args, ROLE)
    r.sc.require_realtime(r.clock, f"a {r.clock} world")  # a real robot in the loop
    # read when Zenoh starts its runtime, at the session's opening below; a ZENOH_RUNTIME of
    # the user's own is left as it is
    os.environ.setdefault("ZENOH_RUNTIME", world_runtime(len(r.sc.ids)))
    opts = r.opts
    if opts.secure is not None and opts.mode == "router":
        # the hub: it enforces the run's access control, generated from the scenario
        acl = access_control(r.sc.ids, r.keys.run_id, r.sc.external)
        opts = dataclasses.replace(opts, access_control=acl)
    node = WorldNode(r.sc, r.keys, opts, r.clock, expect_supervisor=not args.no_supervisor)
    if opts.access_control is not None:
        node.log.info(
            "access control: %d rules for the run's %d roles, everything else denied",
            len(opts.access_control["rules"]),
            len(opts.access_control["policies"]),
        )
    return run(node, node.run)
