"""``fleet sim``: a whole scenario in one process, through the same controller, kinematics,
range filter and monitor that the networked fleet uses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agent.lbf import Command
from agent.params import controller_for
from fleet.config import Scenario
from fleet.monitor import Monitor
from fleet.record import Recorder
from world.model import WorldModel


@dataclass
class SimResult:
    steps: int
    reason: str  # "all_reached" | "horizon"
    monitor: Monitor
    final_errors: list[float]

    @property
    def ok(self) -> bool:
        return self.monitor.all_reached() and self.monitor.counts["violation"] == 0


def run_sim(
    sc: Scenario,
    recorder: Recorder | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SimResult:
    """Run ``sc`` to its horizon (or until every agent is within tolerance of its goal)."""
    world = WorldModel(sc)
    controllers = [controller_for(sc, i) for i in sc.ids]
    monitor = Monitor(sc)
    last = sc.steps
    reason = "horizon"
    dt = sc.run.dt
    ids = sc.ids
    k = 0
    for k in range(last + 1):
        t = k * dt
        world.step = k
        up, audible, obs = world.sense()
        poses = world.poses
        cmds: list[Command] = [
            ctl.step(t, p[0], p[1], p[2], obs[i])
            for ctl, p, i in zip(controllers, poses, ids, strict=True)
        ]
        check = monitor.observe(k, t, world.positions, None, up)
        if recorder is not None:
            recorder.write_step(k, t, poses, cmds, [audible[i] for i in ids], check)
        if progress is not None and k % 200 == 0:
            progress(k, last)
        if sc.run.stop_when_done and monitor.all_reached():
            reason = "all_reached"
            break
        if k == last:
            break
        world.advance([(c.u, c.omega) for c in cmds])
    return SimResult(k + 1, reason, monitor, monitor.errors(world.positions))
