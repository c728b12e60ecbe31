"""``fleet robot CONFIG --id N``: a stand-in for a real robot in the loop (``external = true``).

It does, as a process of its own, what a real robot does when it joins an emulated fleet
(docs/hardware.md), so that the loop can be tried, and tested, before a robot exists:

* it executes each command it hears on ``agent/<N>/cmd`` (the agent's law runs in ``fleet
  agent`` as for any agent) ``--delay`` s after it arrives (its actuation delay), through its
  robot model (the scenario's for agent N: a differential drive's wheels saturated together,
  a car's steering limit; fleet/core/robots.py), each wheel speed off by a Gaussian relative
  error of ``--slip`` (its wheels slip);
* it stops when its newest command is older than ``--watchdog`` s, as a robot's own
  firmware does when its controller falls silent;
* it integrates its motion on its own clock (the exact arc over each tick of ``1 / --rate``
  s), and publishes its localisation, the true pose plus Gaussian noise of ``--noise`` m (and
  ``--noise`` rad), at ``--rate`` Hz on ``agent/<N>/pose``, stamped with its clock;
* it ends with the run (the world's ``end`` on ``agent/<N>/obs``), on SIGINT or SIGTERM, or
  once the world has been gone for ``[network] rejoin_timeout``.

Its random draws come from its own generator (``--seed``). It speaks only the wire's
:class:`~fleet.core.wire.Pose` and reads :class:`~fleet.core.wire.Cmd` and
:class:`~fleet.core.wire.End`: the messages a real robot's bridge would.
"""

from __future__ import annotations

import argparse
import collections
import math
import time
from typing import Any

import numpy as np

from fleet.core.config import Scenario
from fleet.core.errors import BadInputError
from fleet.core.robots import Robot
from fleet.core.wire import Cmd, Codec, End, Keys, Obs, Pose, encode
from fleet.net.identity import agent_role
from fleet.net.role import (
    Liveliness,
    RoleNode,
    Sample,
    StopRequested,
    add_role_arguments,
    non_negative_int,
    role_args,
    run,
)
from fleet.net.session import ZenohOptions, make_config
from world.kinematics import step_pose

ROLE = "robot"
#: the robot's exit code when the world went and did not come back
EXIT_WORLD_LOST = 3

CMD: Codec[Cmd] = Codec(Cmd)
OBS_OR_END: Codec[Obs | End] = Codec(Obs | End)


class StandIn(RoleNode):
    """One stand-in robot: its pose, the commands on their way to its wheels, its clock."""

    def __init__(
        self,
        sc: Scenario,
        agent_id: int,
        keys: Keys,
        opts: ZenohOptions,
        *,
        rate: float = 50.0,
        delay: float = 0.03,
        noise: float = 0.002,
        slip: float = 0.02,
        watchdog: float = 0.25,
        seed: int = 0,
    ) -> None:
        super().__init__(ROLE, keys, opts, sc.ids)
        a = sc.agent(agent_id)
        if not a.external:
            n = sc.index_of(agent_id)
            raise BadInputError(
                f"--id: agent {agent_id} is not external (agents[{n}].external is false): the "
                "world drives it itself"
            )
        self.sc = sc
        self.id = agent_id
        self.robot: Robot = sc.robot_of(agent_id)
        self.pose = (a.start[0], a.start[1], a.start_heading())
        self.rate, self.delay, self.noise, self.slip = rate, delay, noise, slip
        self.watchdog = watchdog
        self.rng = np.random.default_rng(seed)
        #: commands heard and not yet at the wheels: (when they reach them, u, omega)
        self.pending: collections.deque[tuple[float, float, float]] = collections.deque()
        #: the command at the wheels, and when it reached them (None: none yet)
        self.acting = (0.0, 0.0)
        self.acting_since: float | None = None
        self.commands = 0
        #: since when the world has been out of sight (its token gone, or not seen yet)
        self.world_gone_at: float | None = time.monotonic()
        self.world_seen = False
        self.ended: str | None = None

    # ---- what comes in ----
    def _handle(self, ev: Any, now: float) -> None:
        if isinstance(ev, StopRequested):
            self.ended = "interrupted"
        elif isinstance(ev, Liveliness) and ev.role == "world":
            self.world_gone_at = None if ev.up else now
            self.world_seen = self.world_seen or ev.up
        elif isinstance(ev, Sample):
            if ev.key == self.keys.cmd(self.id):
                self._command(ev, now)
            else:
                msg = self.decode(ev.payload, OBS_OR_END)
                if isinstance(msg, End):
                    self.ended = f"the run ended after step {msg.k} ({msg.reason})"

    def _command(self, ev: Sample, now: float) -> None:
        c = self.decode(ev.payload, CMD)
        if c is None:
            return
        if c.id != self.id or not self.genuine(
            agent_role(self.id), ev.key, ev.payload, ev.attachment
        ):
            self.malformed += 1
            return
        if self.commands == 0:
            self.log.info("first command (step %d): driving", c.k)
        self.commands += 1
        self.pending.append((now + self.delay, float(c.cmd[0]), float(c.cmd[1])))

    # ---- the robot ----
    def tick(self, now: float, dt: float) -> Pose:
        """Move for ``dt`` s with what is at the wheels, and say where it thinks it is."""
        while self.pending and self.pending[0][0] <= now:
            _, u, omega = self.pending.popleft()
            self.acting, self.acting_since = (u, omega), now
        u, omega = self.acting
        if self.acting_since is None or now - self.acting_since > self.watchdog:
            u = omega = 0.0  # no fresh command: the robot stops itself
        u, omega = self.robot.actuate(u, omega)
        if self.slip > 0.0 and (u or omega):
            err = [1.0 + float(e) for e in self.rng.normal(0.0, self.slip, 2)]
            if self.robot.model == "diff_drive":  # each wheel's own (m/s at the rim)
                half = 0.5 * self.robot.axle_length * omega
                right, left = (u + half) * err[0], (u - half) * err[1]
                u, omega = 0.5 * (right + left), (right - left) / self.robot.axle_length
            else:
                u, omega = u * err[0], omega * err[0]
        x, y, theta = self.pose
        self.pose = step_pose(x, y, theta, u, omega, dt)
        nx, ny, nt = self.rng.normal(0.0, self.noise, 3) if self.noise > 0.0 else (0, 0, 0)
        x, y, theta = self.pose
        return Pose(
            id=self.id,
            stamp=time.time(),
            x=x + float(nx),
            y=y + float(ny),
            theta=math.remainder(theta + float(nt), 2.0 * math.pi),
        )

    def run(self) -> int:
        keys = self.keys
        with self.session() as s:
            import zenoh

            pub = s.declare_publisher(
                keys.pose(self.id), congestion_control=zenoh.CongestionControl.DROP
            )
            s.declare_subscriber(keys.cmd(self.id), self.on_sample)
            s.declare_subscriber(keys.obs(self.id), self.on_sample)
            s.liveliness().declare_subscriber(keys.alive_world, self.on_alive, history=True)
            self.log.info(
                "external robot %d (%s): poses at %g Hz on %s, commands from %s",
                self.id,
                self.robot.model,
                self.rate,
                keys.pose(self.id),
                keys.cmd(self.id),
            )
            period = 1.0 / self.rate
            t0 = last = time.monotonic()
            n = 0
            while self.ended is None:
                n += 1
                due = t0 + n * period
                if time.monotonic() - due > period:  # behind (it was frozen): no catching up
                    t0, n = time.monotonic(), 0
                    continue
                while (left := due - time.monotonic()) > 0 and self.ended is None:
                    ev = self.get(left)
                    if ev is not None:
                        self._handle(ev, time.monotonic())
                now = time.monotonic()
                gone = self.world_gone_at
                net = self.sc.network
                limit = net.rejoin_timeout if self.world_seen else net.ready_timeout
                if gone is not None and now - gone >= limit:
                    self.log.error(
                        "no world for %.1f s (%s): stopping",
                        now - gone,
                        "gone" if self.world_seen else "never seen",
                    )
                    return EXIT_WORLD_LOST
                pose = self.tick(now, now - last)
                last = now
                data = encode(pose)
                pub.put(data, attachment=self.tag(agent_role(self.id), keys.pose(self.id), data))
            self.log.info(
                "%s; %d commands executed, %d malformed", self.ended, self.commands, self.malformed
            )
        return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_role_arguments(p)
    p.add_argument("--id", type=non_negative_int, required=True, help="the external agent's id")
    p.add_argument("--rate", type=float, default=50.0, help="poses a second (default 50)")
    p.add_argument("--delay", type=float, default=0.03, help="actuation delay, s (default 0.03)")
    p.add_argument(
        "--noise", type=float, default=0.002, help="localisation noise, m and rad (0.002)"
    )
    p.add_argument("--slip", type=float, default=0.02, help="wheel-speed error, relative (0.02)")
    p.add_argument(
        "--watchdog",
        type=float,
        default=0.25,
        help="stop after this long with no command, s (0.25)",
    )
    p.add_argument("--seed", type=int, default=0, help="its noise's seed (default 0)")


def main(args: argparse.Namespace) -> int:
    for flag in ("rate", "delay", "noise", "slip", "watchdog"):
        v = getattr(args, flag)
        if not math.isfinite(v) or v < 0 or (flag == "rate" and v == 0):
            raise BadInputError(f"--{flag}: must be a finite number >= 0 (> 0 for --rate), got {v}")
    r = role_args(args, agent_role(args.id))
    make_config(r.opts)  # the connection flags, checked before the scenario's agent
    node = StandIn(
        r.sc,
        args.id,
        r.keys,
        r.opts,
        rate=args.rate,
        delay=args.delay,
        noise=args.noise,
        slip=args.slip,
        watchdog=args.watchdog,
        seed=args.seed,
    )
    return run(node, node.run)
