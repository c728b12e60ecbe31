"""The agent process: one robot's controller over Zenoh.

It subscribes to its own pose (``agent/<i>/pose``) and to one key per neighbour it may hear
(``agent/<i>/from/<j>``), and to nothing else, so an access-control list can enforce who
hears whom. It computes the LBF control with :class:`agent.lbf.AgentController`, the same
object ``fleet sim`` uses, and publishes (u, omega) on ``agent/<i>/cmd``. Its liveliness token
``alive/agent/<i>`` is declared last, once every subscriber is in place.

lockstep: on the pose of step k it waits (deadline ``neighbour_timeout``) for the positions
the world says it sent for step k, then answers with the command for step k.
realtime: it runs its own loop at ``control_rate`` on the latest pose and positions, and
drops a neighbour position older than ``neighbour_timeout`` (sim time).
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
from typing import Any

from agent.lbf import AgentController
from agent.params import controller_for
from fleet.core.config import Scenario
from fleet.core.errors import LaunchError, WireError
from fleet.core.transport import ZenohOptions, log, open_session, role_setup, run_role
from fleet.core.wire import Cmd, End, Keys, Pose, Position, Stats, decode, encode


class AgentNode:
    def __init__(
        self,
        sc: Scenario,
        agent_id: int,
        run_id: str,
        opts: ZenohOptions,
        clock: str,
        expect_supervisor: bool = True,
    ) -> None:
        self.sc = sc
        self.expect_supervisor = expect_supervisor
        self._supervisor_seen = threading.Event()
        self.id = agent_id
        sc.agent(agent_id)  # raises BadInputError for an unknown id
        self.role = f"agent {agent_id}"
        self.keys = Keys(run_id)
        self.opts = opts
        self.clock = clock
        self.hears = sc.hears(agent_id)
        self.ctl: AgentController = controller_for(sc, agent_id)
        self.q: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()
        self.received = dict.fromkeys(self.hears, 0)
        self.malformed = 0
        self.steps = 0
        self._answered = -1  # the last step this agent answered

    def _on_pose(self, sample: Any) -> None:
        self.q.put((-1, bytes(sample.payload.to_bytes())))

    def _on_from(self, j: int) -> Any:
        def cb(sample: Any) -> None:
            self.q.put((j, bytes(sample.payload.to_bytes())))

        return cb

    def _on_supervisor(self, sample: Any) -> None:
        if "PUT" in str(sample.kind):
            self._supervisor_seen.set()

    def _on_alive(self, sample: Any) -> None:
        if "DELETE" in str(sample.kind):
            self.q.put((-2, b""))

    def _decode(self, src: int, payload: bytes) -> Pose | End | Position | None:
        try:
            msg = decode(payload)
        except WireError:
            self.malformed += 1
            return None
        if src == -1 and isinstance(msg, Pose | End):
            return msg
        if src >= 0 and isinstance(msg, Position) and msg.id == src:
            self.received[src] += 1
            return msg
        self.malformed += 1
        return None

    def run(self) -> int:
        keys = self.keys
        with open_session(self.opts) as s:
            import zenoh

            pub = s.declare_publisher(
                keys.cmd(self.id), congestion_control=zenoh.CongestionControl.BLOCK
            )
            s.declare_subscriber(keys.pose(self.id), self._on_pose)
            for j in self.hears:
                s.declare_subscriber(keys.heard_from(self.id, j), self._on_from(j))
            s.liveliness().declare_subscriber(keys.alive_world, self._on_alive)
            if self.expect_supervisor:
                # announce only once the supervisor's subscriptions are known here, so that
                # the first command already reaches the record
                s.liveliness().declare_subscriber(
                    keys.alive_supervisor, self._on_supervisor, history=True
                )
                if not self._supervisor_seen.wait(self.sc.network.ready_timeout):
                    raise LaunchError(
                        f"{self.role}: no supervisor after {self.sc.network.ready_timeout:g} s "
                        "(start one, or pass --no-supervisor)"
                    )
            token = s.liveliness().declare_token(keys.alive_agent(self.id))
            reason = "interrupted"
            try:
                reason = self._lockstep(pub) if self.clock == "lockstep" else self._realtime(pub)
            finally:
                s.put(
                    keys.stats(self.id),
                    encode(Stats(self.id, self.steps, self.received, self.malformed)),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
                log(
                    self.role,
                    f"exit ({reason}): {self.steps} steps, received {self.received}, "
                    f"{self.malformed} malformed",
                )
                token.undeclare()
        return 0

    def _idle_deadline(self) -> float:
        # no pose at all for this long: the world is not coming (or is gone)
        return time.monotonic() + self.sc.network.ready_timeout + self.sc.network.command_timeout

    def _lockstep(self, pub: Any) -> str:
        pending: dict[int, dict[int, tuple[float, float]]] = {}  # step -> neighbour -> position
        pose: Pose | None = None
        wait_until = 0.0
        idle = self._idle_deadline()
        timeout = self.sc.network.neighbour_timeout
        while True:
            if pose is not None:
                have = pending.get(pose.k, {})
                if all(j in have for j in pose.sent) or time.monotonic() >= wait_until:
                    lost = [j for j in pose.sent if j not in have]
                    if lost:
                        log(
                            self.role,
                            f"step {pose.k}: no position from {lost} within {timeout:g} s",
                        )
                    self._answer(pub, pose, {j: have[j] for j in pose.sent if j in have})
                    for old in [s for s in pending if s <= pose.k]:
                        del pending[old]
                    pose = None
                    idle = self._idle_deadline()
                    continue
                left = wait_until - time.monotonic()
            else:
                left = idle - time.monotonic()
                if left <= 0:
                    raise LaunchError(f"{self.role}: no pose from the world for too long")
            try:
                src, payload = self.q.get(timeout=max(left, 0.0))
            except queue.Empty:
                continue
            if src == -2:
                return "world gone"
            msg = self._decode(src, payload)
            if msg is None:
                continue
            if isinstance(msg, End):
                return msg.reason
            if isinstance(msg, Pose):
                if pose is not None:
                    # a newer pose while waiting: answer the old step with what came
                    have = pending.get(pose.k, {})
                    self._answer(pub, pose, {j: have[j] for j in pose.sent if j in have})
                pose = msg
                wait_until = time.monotonic() + timeout
            elif isinstance(msg, Position) and (
                (pose is None and self._answered < msg.k <= self._answered + 2)
                or (pose is not None and pose.k <= msg.k <= pose.k + 1)
            ):
                # only the step being answered or the next: a forged far-future step must
                # not grow this without bound
                pending.setdefault(msg.k, {})[msg.id] = (msg.x, msg.y)

    def _answer(self, pub: Any, pose: Pose, nbrs: dict[int, tuple[float, float]]) -> None:
        # neighbours in the order the world listed them: the order fleet sim uses
        c = self.ctl.step(pose.t, pose.x, pose.y, pose.theta, nbrs)
        pub.put(encode(Cmd(pose.k, self.id, c.u, c.omega, c.V, c.phi, c.status, tuple(nbrs))))
        self.steps += 1
        self._answered = pose.k

    def _realtime(self, pub: Any) -> str:
        period = 1.0 / self.sc.network.control_rate
        stale = self.sc.network.neighbour_timeout
        pose: Pose | None = None
        answered = -1
        latest: dict[int, Position] = {}
        next_tick = time.monotonic()
        idle = self._idle_deadline()
        while True:
            now = time.monotonic()
            if now >= next_tick:
                next_tick += period
                if next_tick < now:
                    next_tick = now + period
                if pose is not None and pose.k != answered:
                    nbrs = {j: (p.x, p.y) for j, p in latest.items() if pose.t - p.t <= stale}
                    self._answer(pub, pose, nbrs)
                    answered = pose.k
                continue
            if time.monotonic() > idle:
                raise LaunchError(f"{self.role}: no pose from the world for too long")
            try:
                src, payload = self.q.get(timeout=max(next_tick - now, 0.0))
            except queue.Empty:
                continue
            if src == -2:
                return "world gone"
            msg = self._decode(src, payload)
            if isinstance(msg, End):
                return msg.reason
            if isinstance(msg, Pose):
                if pose is None or msg.k > pose.k:
                    pose = msg
                    idle = self._idle_deadline()
            elif isinstance(msg, Position):
                prev = latest.get(msg.id)
                if prev is None or msg.k >= prev.k:
                    latest[msg.id] = msg


def main(args: argparse.Namespace) -> int:
    r = role_setup(args)
    node = AgentNode(r.sc, args.id, r.run_id, r.opts, r.clock, not args.no_supervisor)
    return run_role(node.role, node.run)
