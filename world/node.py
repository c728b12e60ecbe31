"""The world process: ground truth, the emulated radio and the clock, over Zenoh.

Every step k it publishes, for each live agent i, the positions of the neighbours i may hear
and that are in range (``agent/<i>/from/<j>``), then i's own pose (``agent/<i>/pose``, which
also lists the neighbours sent, so a lockstep agent knows when its step's inputs are in).
It then collects the commands, publishes the ground truth (``world/state``) and integrates.

Clock modes:
  lockstep  step k+1 waits for every live agent's command of step k (deadline
            ``command_timeout``); a missing command stops that agent for the step.
  realtime  steps on the wall clock at dt; applies each agent's latest command (zero-order
            hold) and stops an agent whose command is older than ``stale_after``.
"""

from __future__ import annotations

import argparse
import math
import queue
import signal
import time
from types import FrameType
from typing import Any

from fleet.core.config import Scenario
from fleet.core.control import Command
from fleet.core.errors import LaunchError, WireError
from fleet.core.transport import ZenohOptions, log, open_session, role_setup, run_role
from fleet.core.wire import Cmd, Done, End, Keys, Pose, Position, State, decode, encode
from world.model import WorldModel

ROLE = "world"
#: what an agent without a fresh command is given for the step (and recorded with)
STOP = Command(0.0, 0.0, 0.0, 0.0, 0)


class _Interrupted(Exception):
    """A stop signal arrived during a wait: end the run before the current step's state."""


class WorldNode:
    def __init__(
        self,
        sc: Scenario,
        run_id: str,
        opts: ZenohOptions,
        clock: str,
        expect_supervisor: bool = True,
    ) -> None:
        self.sc = sc
        self.keys = Keys(run_id)
        self.opts = opts
        self.clock = clock
        self.expect_supervisor = expect_supervisor
        self.ids = sc.ids
        self.index = {a: n for n, a in enumerate(self.ids)}
        self.q: queue.SimpleQueue[tuple[str, Any, Any]] = queue.SimpleQueue()
        self.alive: set[int] = set()
        self.dead: set[int] = set()
        self.supervisor_up = False
        self.malformed = 0
        self.late = 0
        self.model = WorldModel(sc)
        self._cmd_keys = {self.keys.cmd(i): i for i in self.ids}
        self.k = -1  # the last step whose ground truth (world/state) was published
        self.stop_requested = False

    # callbacks: enqueue only (zenoh threads must not block or call zenoh)
    def _on_cmd(self, sample: Any) -> None:
        self.q.put(("cmd", bytes(sample.payload.to_bytes()), str(sample.key_expr)))

    def _on_alive(self, sample: Any) -> None:
        self.q.put(("alive", str(sample.key_expr), str(sample.kind)))

    def _handle_alive(self, key: str, kind: str) -> None:
        who = self.keys.parse_alive(key)
        if who is None:
            return
        role, i = who
        up = "PUT" in kind
        if role == "agent" and i is not None and i in self.index:
            if up:
                self.alive.add(i)
                self.dead.discard(i)
            elif i in self.alive:
                self.alive.discard(i)
                self.dead.add(i)
                log(ROLE, f"agent {i} is gone; it is stopped from now on")
        elif role == "supervisor":
            self.supervisor_up = up

    def _decode_cmd(self, payload: bytes, key: str) -> Cmd | None:
        """A command, or None (counted as malformed) if it does not decode or if its id is
        not the agent whose key it came on: the key, not the payload, says who sent it."""
        try:
            msg = decode(payload)
        except WireError:
            self.malformed += 1
            return None
        if not isinstance(msg, Cmd) or self._cmd_keys.get(key) != msg.id:
            self.malformed += 1
            return None
        return msg

    def _on_stop(self, signum: int, frame: FrameType | None) -> None:
        """SIGINT/SIGTERM: end the run between two steps (never halfway through one), so that
        Done names exactly the last step whose state went out. The queue item wakes any wait."""
        self.stop_requested = True
        self.q.put(("stop", None, None))

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.sc.network.ready_timeout
        want = set(self.ids)
        while True:
            missing = want - self.alive
            sup_ok = self.supervisor_up or not self.expect_supervisor
            if not missing and sup_ok:
                return
            left = deadline - time.monotonic()
            if left <= 0:
                what = [f"agent {i}" for i in sorted(missing)]
                if not sup_ok:
                    what.append("the supervisor")
                raise LaunchError(
                    f"world: not ready after {self.sc.network.ready_timeout:g} s: "
                    f"waiting for {', '.join(what)}"
                )
            try:
                kind, a, b = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if kind == "stop":
                raise _Interrupted
            if kind == "alive":
                self._handle_alive(a, b)
            else:
                self._decode_cmd(a, b)  # counts garbage; a good command this early is stale

    def run(self) -> int:
        keys = self.keys
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_stop)
        with open_session(self.opts) as s:
            import zenoh

            block = zenoh.CongestionControl.BLOCK
            pub_pose = {
                i: s.declare_publisher(keys.pose(i), congestion_control=block) for i in self.ids
            }
            pub_from = {
                (i, j): s.declare_publisher(keys.heard_from(i, j), congestion_control=block)
                for i, j in self.sc.hearing_pairs()
            }
            pub_state = s.declare_publisher(keys.state, congestion_control=block)
            pub_done = s.declare_publisher(keys.done, congestion_control=block)
            s.declare_subscriber(keys.cmd_all, self._on_cmd)
            s.liveliness().declare_subscriber(keys.alive_all, self._on_alive, history=True)
            token = s.liveliness().declare_token(keys.alive_world)
            try:
                log(
                    ROLE,
                    f"run {keys.run_id}: waiting for {len(self.ids)} agents"
                    + (" and the supervisor" if self.expect_supervisor else ""),
                )
                t_wall0 = time.monotonic()
                reason = "interrupted"
                try:
                    self._wait_ready()
                    log(
                        ROLE,
                        f"all ready; {self.clock} clock, {self.sc.steps} steps "
                        f"at dt = {self.sc.run.dt:g}",
                    )
                    t_wall0 = time.monotonic()
                    reason = self._loop(pub_pose, pub_from, pub_state, t_wall0)
                except _Interrupted:
                    reason = "interrupted"
                finally:
                    k = self.k
                    wall = time.monotonic() - t_wall0
                    end = encode(End(k, reason))
                    for i in self.ids:
                        pub_pose[i].put(end)
                    pub_done.put(encode(Done(k, reason, self.malformed, self.late, wall)))
                    log(
                        ROLE,
                        f"done after step {k} ({reason}), {wall:.2f} s wall, "
                        f"{self.malformed} malformed, {self.late} late",
                    )
            finally:
                token.undeclare()
        return 130 if self.stop_requested else 0  # 130: the documented code for a stop

    def _publish_inputs(
        self, k: int, t: float, pub_pose: dict[int, Any], pub_from: dict[tuple[int, int], Any]
    ) -> None:
        _up, _aud, obs = self.model.sense()
        poses = self.model.poses
        for i in self.ids:
            if i in self.dead:
                continue
            heard = obs[i]
            for j, (px, py) in heard.items():
                pub_from[(i, j)].put(encode(Position(k, t, j, px, py)))
            p = poses[self.index[i]]
            pub_pose[i].put(encode(Pose(k, t, p[0], p[1], p[2], tuple(heard))))

    def _all_within(self) -> bool:
        tol = self.sc.run.goal_tolerance
        return all(
            math.hypot(p[0] - a.goal[0], p[1] - a.goal[1]) <= tol
            for p, a in zip(self.model.poses, self.sc.agents, strict=True)
        )

    def _publish_state(
        self,
        pub_state: Any,
        k: int,
        t: float,
        cmds: dict[int, Command],
        heard: dict[int, tuple[int, ...]],
        stopped: list[int],
        rtf: float,
    ) -> None:
        poses = self.model.poses
        cs = [cmds.get(i, STOP) for i in self.ids]
        pub_state.put(
            encode(
                State(
                    k,
                    t,
                    tuple(p[0] for p in poses),
                    tuple(p[1] for p in poses),
                    tuple(p[2] for p in poses),
                    tuple(c.u for c in cs),
                    tuple(c.omega for c in cs),
                    tuple(c.V for c in cs),
                    tuple(c.phi for c in cs),
                    tuple(c.status for c in cs),
                    tuple(heard.get(i, ()) for i in self.ids),
                    tuple(stopped),
                    tuple(sorted(self.dead)),
                    rtf,
                    self.late,
                )
            )
        )

    def _loop(
        self,
        pub_pose: dict[int, Any],
        pub_from: dict[tuple[int, int], Any],
        pub_state: Any,
        t_wall0: float,
    ) -> str:
        sc = self.sc
        dt = sc.run.dt
        last = sc.steps
        lockstep = self.clock == "lockstep"
        latest: dict[int, Cmd] = {}
        stale_steps = max(1, math.floor(sc.network.stale_after / dt + 1e-9))
        k = 0
        for k in range(last + 1):
            if self.stop_requested:
                return "interrupted"
            t = k * dt
            self.model.step = k
            self._publish_inputs(k, t, pub_pose, pub_from)
            stopped: list[int] = []
            cmds: dict[int, Command] = {}
            heard: dict[int, tuple[int, ...]] = {}
            if lockstep:
                got = self._collect(k)
                for i in self.ids:
                    c = got.get(i)
                    if c is None:
                        stopped.append(i)
                    else:
                        cmds[i] = Command(c.u, c.omega, c.V, c.phi, c.status)
                        heard[i] = c.heard
            else:
                self._drain(latest, k)
                for i in self.ids:
                    c = latest.get(i)
                    if c is None or i in self.dead or k - c.k > stale_steps:
                        stopped.append(i)
                    else:
                        cmds[i] = Command(c.u, c.omega, c.V, c.phi, c.status)
                        heard[i] = c.heard
            wall = time.monotonic() - t_wall0
            rtf = t / wall if wall > 0 else 0.0
            self._publish_state(pub_state, k, t, cmds, heard, stopped, rtf)
            self.k = k
            if sc.run.stop_when_done and self._all_within():
                return "all_reached"
            if k == last:
                break
            self.model.advance([cmds.get(i, STOP)[:2] for i in self.ids])
            if not lockstep:
                self._sleep_until(t_wall0 + (k + 1) * dt, latest, k)
        return "horizon"

    def _collect(self, k: int) -> dict[int, Cmd]:
        """Lockstep: every live agent's command for step k, or what came by the deadline."""
        got: dict[int, Cmd] = {}
        deadline = time.monotonic() + self.sc.network.command_timeout
        while True:
            if all(i in got for i in self.alive):
                return got
            left = deadline - time.monotonic()
            if left <= 0:
                missing = sorted(self.alive - set(got))
                log(
                    ROLE,
                    f"step {k}: no command from agent(s) {missing} within "
                    f"{self.sc.network.command_timeout:g} s; stopped for this step",
                )
                return got
            try:
                kind, a, b = self.q.get(timeout=left)
            except queue.Empty:
                continue
            if kind == "stop":
                raise _Interrupted
            if kind == "alive":
                self._handle_alive(a, b)
                continue
            c = self._decode_cmd(a, b)
            if c is None:
                continue
            if c.k == k:
                got[c.id] = c
            elif c.k < k:
                self.late += 1

    def _take(self, latest: dict[int, Cmd], k: int, item: tuple[str, Any, Any]) -> None:
        kind, a, b = item
        if kind == "stop":
            raise _Interrupted
        if kind == "alive":
            self._handle_alive(a, b)
            return
        c = self._decode_cmd(a, b)
        if c is None:
            return
        if c.k < k - 1:
            self.late += 1
        prev = latest.get(c.id)
        if prev is None or c.k >= prev.k:
            latest[c.id] = c

    def _drain(self, latest: dict[int, Cmd], k: int) -> None:
        while True:
            try:
                item = self.q.get_nowait()
            except queue.Empty:
                return
            self._take(latest, k, item)

    def _sleep_until(self, when: float, latest: dict[int, Cmd], k: int) -> None:
        while True:
            left = when - time.monotonic()
            if left <= 0:
                return
            try:
                item = self.q.get(timeout=left)
            except queue.Empty:
                return
            self._take(latest, k, item)


def main(args: argparse.Namespace) -> int:
    r = role_setup(args)
    node = WorldNode(r.sc, r.run_id, r.opts, r.clock, expect_supervisor=not args.no_supervisor)
    return run_role(ROLE, node.run)
