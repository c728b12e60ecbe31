"""The agent process: one robot's controller over Zenoh.

Its data plane is one key each way: it subscribes to its own ``agent/<i>/obs`` (its pose and
what its radio lets through, one message a step) and publishes ``agent/<i>/cmd``. It computes
the LBF control with :class:`agent.lbf.PaperLaw`, the same object ``fleet sim`` uses.
Its liveliness token ``alive/agent/<i>`` is declared last, once its subscriber is in place and
the supervisor is known to be listening.

lockstep: it answers each observation of step k with the command for step k, in the
subscriber's callback thread (no hand-off to the main thread, which waits for the end).
realtime: it answers each new observation as it arrives, at most ``control_rate`` times a
second, in the callback thread too (the main thread sends only an answer the rate held back).

A world whose liveliness token goes (this agent's session dropped: a freeze past its lease, its
host cut off, or the world's) is waited for, up to ``[network] rejoin_timeout``: Zenoh's client
reconnects by itself and declares this agent's subscriber and token again, and the world's
first observation after that (``rejoined``) is taken whatever its step. A world not back by
then is lost: the agent exits (``world lost``).

Either way it controls from the newest position it has of each neighbour
(:class:`agent.memory.NeighbourMemory`), dropping one older than ``neighbour_timeout`` (sim
time), and reports the age of each position it used with its command.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

from agent.law import LawRunner, LawSpec
from agent.memory import NeighbourMemory
from agent.plan import AgentPlan, load_plan, plan_for
from fleet.core.errors import BadInputError, FleetError, LaunchError
from fleet.core.wire import Cmd, Codec, End, Keys, Obs, Stats, check_run_id, encode
from fleet.net.identity import agent_role
from fleet.net.role import (
    Liveliness,
    Note,
    RoleNode,
    StopRequested,
    add_role_arguments,
    non_negative_int,
    role_args,
    run,
    setup_logging,
)
from fleet.net.session import ZenohOptions, add_zenoh_arguments

OBS: Codec[Obs | End] = Codec(Obs | End)


@dataclass(frozen=True, slots=True)
class _Ended(Note):
    """The world's End came (lockstep: read in the callback thread)."""

    reason: str


@dataclass(frozen=True, slots=True)
class _Pending(Note):
    """Realtime: an observation came that the rate does not let the callback answer yet."""


@dataclass(frozen=True, slots=True)
class _Failed(Note):
    """The observation callback failed: the main thread raises this."""

    error: Exception


class AgentNode(RoleNode):
    def __init__(
        self,
        plan: AgentPlan,
        keys: Keys,
        opts: ZenohOptions,
        clock: str,
        expect_supervisor: bool = True,
    ) -> None:
        super().__init__(f"agent {plan.id}", keys, opts)
        self.plan = plan
        self.id = plan.id
        self.clock = clock
        self.expect_supervisor = expect_supervisor
        self._supervisor_seen = threading.Event()
        self.hears = frozenset(plan.hears)
        spec = LawSpec(
            plan.id,
            tuple(plan.hears),
            plan.dt,
            plan.controller,
            tuple(plan.heard_by),
            plan.options,
            plan.robot,
        )
        self.law = LawRunner(plan.law, spec)
        self.memory = NeighbourMemory(
            plan.hears, plan.neighbour_timeout, plan.dt, plan.clocks, plan.id
        )
        self._resume = {(a, b) for a, b in plan.freezes}
        self.received = dict.fromkeys(sorted(self.hears), 0)
        self.steps = 0
        self._pub: Any = None
        self._role = agent_role(plan.id)
        self._obs_key = keys.obs(plan.id)
        self._cmd_key = keys.cmd(plan.id)
        self._answered = -1  # lockstep: the last step answered
        self._last_obs = time.monotonic()
        #: when the world's token went (time.monotonic), None while it is there
        self._world_gone_at: float | None = None
        #: the world's token went since the last observation taken: the next may jump ahead
        self._lost_touch = False
        self._world_was_away = False  # main thread: the world's token went (for the log)
        # realtime: the newest observation taken, the last step answered and when (monotonic),
        # shared by the observation callback and the main thread under this lock
        self._rt_lock = threading.Lock()
        self._rt_obs: Obs | None = None
        self._rt_answered = -1
        self._rt_last = -math.inf
        self._period = 1.0 / plan.control_rate
        # the most steps the world's clock can move between two observations this agent reads
        # while in touch: a freeze shorter than its lease (longer, the world's token goes, and
        # the next observation is a rejoin)
        lease_s = plan.lease_ms / 1000
        self._max_gap = math.ceil((plan.stale_after + plan.command_timeout + lease_s) / plan.dt) + 1

    def _on_world(self, sample: Any) -> None:
        """The world's token (a Zenoh callback): noted here at once, so that the observation
        callback knows a jump ahead is a rejoin, then enqueued."""
        if "PUT" in str(sample.kind):
            self._world_gone_at = None
        else:
            self._world_gone_at = time.monotonic()
            self._lost_touch = True
        self.on_alive(sample)

    def _world_event(self, ev: Liveliness) -> str | None:
        """A token event in the main thread: logged; never a reason to stop by itself."""
        if ev.role != "world":
            return None
        if ev.up:
            if self._world_was_away:
                self.log.info("the world is back: going on")
            self._world_was_away = False
        else:
            self._world_was_away = True
            self.log.warning(
                "the world is out of touch (its liveliness token went): waiting up to %g s "
                "for it to come back",
                self.plan.rejoin_timeout,
            )
        return None

    def _world_lost(self) -> bool:
        """Has the world been out of touch for longer than rejoin_timeout?"""
        gone = self._world_gone_at
        return gone is not None and time.monotonic() - gone >= self.plan.rejoin_timeout

    def _until_world_lost(self, deadline: float) -> float:
        """``deadline``, or sooner when the world is out of touch and its time runs out."""
        gone = self._world_gone_at
        if gone is None:
            return deadline
        return min(deadline, gone + self.plan.rejoin_timeout)

    def _jump_ok(self, msg: Obs) -> bool:
        """May this observation skip steps? After a rejoin (the world says so, or its token
        went since the last one taken) the world's clock has moved on."""
        return msg.rejoined or self._lost_touch

    def _on_supervisor(self, sample: Any) -> None:
        if "PUT" in str(sample.kind):
            self._supervisor_seen.set()

    def _accept(self, payload: bytes, attachment: bytes | None = None) -> Obs | End | None:
        if not self.genuine(self._role, self._obs_key, payload, attachment):
            self.malformed += 1  # --secure: not from the world (its tag is not right)
            return None
        msg = self.decode(payload, OBS)
        if isinstance(msg, Obs) and any(n.id not in self.hears for n in msg.nbrs):
            self.malformed += 1  # the world never sends what this radio cannot hear
            return None
        return msg

    def _count(self, obs: Obs) -> None:
        """An observation taken: count the positions it brought."""
        for n in obs.nbrs:
            self.received[n.id] += 1

    def run(self) -> int:
        keys = self.keys
        with self.session() as s:
            import zenoh

            pub = s.declare_publisher(
                keys.cmd(self.id), congestion_control=zenoh.CongestionControl.BLOCK
            )
            self._pub = pub
            lockstep = self.clock == "lockstep"
            sub = s.declare_subscriber(
                keys.obs(self.id), self._on_obs_lockstep if lockstep else self._on_obs_realtime
            )
            # with history: told of the token that is there already, so also of its going
            s.liveliness().declare_subscriber(keys.alive_world, self._on_world, history=True)
            if self.expect_supervisor:
                # announce only once the supervisor's subscriptions are known here, so that
                # the first command already reaches the record
                s.liveliness().declare_subscriber(
                    keys.alive_supervisor, self._on_supervisor, history=True
                )
                if not self._supervisor_seen.wait(self.plan.ready_timeout):
                    raise LaunchError(
                        f"{self.name}: no supervisor after {self.plan.ready_timeout:g} s "
                        "(start one, or pass --no-supervisor)"
                    )
            self.settle_heap()
            token = s.liveliness().declare_token(keys.alive_agent(self.id))
            reason = "interrupted"
            try:
                reason = self._lockstep() if lockstep else self._realtime()
            finally:
                sub.undeclare()  # no observation is taken after this: the counts are final
                stats = Stats(
                    id=self.id, steps=self.steps, received=self.received, malformed=self.malformed
                )
                s.put(
                    keys.stats(self.id),
                    encode(stats),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                self.log.info(
                    "exit (%s): %d steps, received %s, %d malformed",
                    reason,
                    self.steps,
                    self.received,
                    self.malformed,
                )
                token.undeclare()
        return 0

    def _idle_s(self) -> float:
        """No observation at all for this long: the world is not coming (or is stuck). A
        lockstep world may wait up to rejoin_timeout for an agent out of touch."""
        plan = self.plan
        return plan.ready_timeout + plan.command_timeout + plan.rejoin_timeout

    def _idle_deadline(self) -> float:
        return time.monotonic() + self._idle_s()

    def _answer(self, pub: Any, obs: Obs) -> None:
        """Control from the newest position of each neighbour that is fresh enough, in
        hearing order (the order fleet sim uses), and send the command with their ages."""
        nbrs, ages = self.memory.usable(obs.t)
        c, err = self.law.step(obs.t, obs.x, obs.y, obs.theta, nbrs, ages)
        if err is not None:
            self.log.error("step %d: the control law raised: %s; stopped for good", obs.k, err)
        cmd = Cmd(k=obs.k, id=self.id, cmd=c, heard=list(nbrs), age_steps=ages, error=err)
        data = encode(cmd)
        tag = self.tag(self._role, self._cmd_key, data)
        # counted before it goes: once the world has it, a stop may end this agent (and report
        # its steps) before this thread would have come back from the put
        self.steps += 1
        if tag is None:
            pub.put(data)
        else:
            pub.put(data, attachment=tag)

    def _observation(self, sample: Any) -> Obs | None:
        """In a callback: the observation a sample holds, or None (the world's End is handed to
        the main thread; anything malformed is counted and dropped)."""
        att = sample.attachment
        msg = self._accept(sample.payload.to_bytes(), None if att is None else att.to_bytes())
        if isinstance(msg, End):
            self.inbox.put(_Ended(msg.reason))
            return None
        return msg

    def _on_obs_lockstep(self, sample: Any) -> None:
        """Lockstep, in Zenoh's callback thread: decode, control and publish the answer here,
        with no hand-off to the main thread (the fastest receive path measured). A put to the
        world from a data callback is safe (no lock of this session is held there); anything
        that goes wrong travels to the main thread, which only waits for the run's end."""
        try:
            msg = self._observation(sample)
            if msg is not None:
                nxt = self._answered + 1
                if not (
                    msg.k == nxt
                    or (nxt, msg.k) in self._resume
                    or (msg.k > nxt and msg.k <= self.plan.last_step and self._jump_ok(msg))
                ):
                    # lockstep steps come one by one (the world waits for this agent's answer
                    # or its deadline before the next), or skip a freeze of this agent's own
                    # ([[faults]]) or the time it was out of touch: anything else is a replay
                    # or a forgery
                    self.malformed += 1
                    return
                self._lost_touch = False
                self._count(msg)
                self.memory.receive(msg.t, msg.nbrs)
                self._answer(self._pub, msg)
                self._answered = msg.k
                self._last_obs = time.monotonic()
        except Exception as err:  # handed to the main thread, which raises it
            self.inbox.put(_Failed(err))

    def _lockstep(self) -> str:
        """Lockstep, main thread: wait for the end of the run (the answers are sent from the
        observation callback), the world's going, a stop, or too long without a step."""
        idle_s = self._idle_s()
        self._last_obs = time.monotonic()
        while True:
            ev = self.get(self._until_world_lost(self._last_obs + idle_s) - time.monotonic())
            if isinstance(ev, StopRequested):
                return "interrupted"
            if isinstance(ev, Liveliness):
                self._world_event(ev)
            if self._world_lost():
                return "world lost"
            if isinstance(ev, _Ended):
                return ev.reason
            if isinstance(ev, _Failed):
                raise ev.error
            if ev is None and time.monotonic() - self._last_obs >= idle_s:
                raise LaunchError(f"{self.name}: no observation from the world for too long")

    def _on_obs_realtime(self, sample: Any) -> None:
        """Realtime, in Zenoh's callback thread: take the observation and, if this agent may
        answer now (at most ``control_rate`` times a second), answer it here, with no hand-off
        to the main thread (with 100 agents on two cores at 20 Hz, the hand-off cost the
        agents ~8 % of their CPU). An answer the rate holds back is the main thread's, which
        it sends once the period is over."""
        try:
            msg = self._observation(sample)
            if msg is not None:
                with self._rt_lock:
                    if self._rt_take(msg) and not self._rt_answer_if_due():
                        self.inbox.put(_Pending())
        except Exception as err:  # handed to the main thread, which raises it
            self.inbox.put(_Failed(err))

    def _rt_take(self, msg: Obs) -> bool:
        """(The lock held.) Take an observation: True when it is a new step's, to answer."""
        obs = self._rt_obs
        if obs is not None and msg.k == obs.k:
            # positions the radio delayed past the step's own observation: kept for the next
            # answer
            self._count(msg)
            self.memory.receive(msg.t, msg.nbrs)
            return False
        if msg.k <= (-1 if obs is None else obs.k):
            return False  # older than the one taken: the newest wins
        if msg.k > self.plan.last_step or (
            msg.k > (0 if obs is None else obs.k) + self._max_gap and not self._jump_ok(msg)
        ):
            self.malformed += 1  # from the far future: not the world's clock
            return False
        self._lost_touch = False
        self._rt_obs = msg
        self._count(msg)
        self._last_obs = time.monotonic()
        self.memory.receive(msg.t, msg.nbrs)
        return True

    def _rt_answer_if_due(self) -> bool:
        """(The lock held.) Answer the newest observation if it is not answered yet and the
        rate allows it now; False when an answer is still pending."""
        obs = self._rt_obs
        if obs is None or obs.k == self._rt_answered:
            return True
        now = time.monotonic()
        if now < self._rt_last + self._period:
            return False
        self._answer(self._pub, obs)
        self._rt_answered = obs.k
        self._rt_last = now
        return True

    def _realtime(self) -> str:
        """Realtime, main thread: the answers go from the observation callback; this thread
        sends those the rate held back when their time comes, and waits for the end, the
        world's going, a stop, or too long without an observation."""
        idle_s = self._idle_s()
        self._last_obs = time.monotonic()
        while True:
            with self._rt_lock:
                done = self._rt_answer_if_due()
                due = self._rt_last + self._period
            now = time.monotonic()
            if now > self._last_obs + idle_s:
                raise LaunchError(f"{self.name}: no observation from the world for too long")
            wake = due if not done else self._last_obs + idle_s
            ev = self.get(self._until_world_lost(wake) - now)
            if isinstance(ev, StopRequested):
                return "interrupted"
            if isinstance(ev, Liveliness):
                self._world_event(ev)
            if isinstance(ev, _Ended):
                return ev.reason
            if isinstance(ev, _Failed):
                raise ev.error
            if self._world_lost():
                return "world lost"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_role_arguments(p)
    p.add_argument("--id", type=non_negative_int, required=True, help="the agent's id")
    add_agent_flags(p)


def add_agent_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--no-supervisor", action="store_true", help="do not wait for a supervisor to announce"
    )


def main(args: argparse.Namespace) -> int:
    """``fleet agent CONFIG --id N``: the scenario is validated here, then planned."""
    r = role_args(args, agent_role(args.id))
    plan = plan_for(r.sc, args.id)
    node = AgentNode(plan, r.keys, r.opts, r.clock, not args.no_supervisor)
    return run(node, node.run)


def main_plan(argv: list[str] | None = None) -> int:
    """``python -m agent --plan FILE``: an agent from a plan ``fleet up`` wrote (no pydantic)."""
    p = argparse.ArgumentParser(prog="python -m agent", description=main_plan.__doc__)
    p.add_argument("--plan", required=True, metavar="FILE", help="the agent's plan (JSON)")
    p.add_argument("--run-id", help="key prefix fleet/<run-id>/ (default: the scenario name)")
    p.add_argument("--clock", choices=["lockstep", "realtime"], help="override the plan's clock")
    add_zenoh_arguments(p)
    add_agent_flags(p)
    args = p.parse_args(argv)
    try:
        setup_logging()
        plan = load_plan(args.plan)
        keys = Keys(check_run_id(args.run_id or plan.run_name))
        opts = ZenohOptions.from_args(
            args,
            lease_ms=plan.lease_ms,
            role=agent_role(plan.id),
            connect_timeout_ms=int(plan.ready_timeout * 1000),
        )
        node = AgentNode(plan, keys, opts, args.clock or plan.clock, not args.no_supervisor)
        return run(node, node.run)
    except FleetError as err:
        kind = "error" if isinstance(err, BadInputError) else "failure"
        print(f"agent: {kind}: {err}", file=sys.stderr)
        return err.exit_code
