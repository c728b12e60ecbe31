"""``fleet sim``: a whole scenario in one process, through the same controller, kinematics,
range filter and monitor that the networked fleet uses."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agent.params import controller_for
from fleet.core.config import Scenario
from fleet.core.control import Command
from fleet.core.record import Recorder
from fleet.core.wire import Step
from fleet.supervisor.monitor import Monitor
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
    stop_when_done = sc.run.stop_when_done
    steps = [(ctl.step, i) for ctl, i in zip(controllers, ids, strict=True)]
    k = 0
    for k in range(last + 1):
        t = k * dt
        world.step = k
        up, audible, obs = world.sense()
        poses = world.poses
        cmds: list[Command] = [
            step(t, p[0], p[1], p[2], obs[i]) for (step, i), p in zip(steps, poses, strict=True)
        ]
        # the monitor reads x and y only: the poses will do for positions
        check = monitor.observe(k, t, poses, None, up)
        if recorder is not None:
            step = Step(
                k=k,
                t=t,
                x=[p[0] for p in poses],
                y=[p[1] for p in poses],
                theta=[p[2] for p in poses],
                cmd=cmds,
                heard=[audible[i] for i in ids],
                links=up,
                c_agents=check.c_agents,
                c_obstacles=check.c_obstacles,
                c_region=check.c_region,
            )
            recorder.write_step(step, check.events)
        if progress is not None and k % 200 == 0:
            progress(k, last)
        if stop_when_done and monitor.all_reached():
            reason = "all_reached"
            break
        if k == last:
            break
        world.advance(cmds)  # each command starts with (u, omega)
    return SimResult(k + 1, reason, monitor, monitor.errors(world.positions))
