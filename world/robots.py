"""The robots beyond the paper's unicycle: what each does with a commanded (u, omega). No I/O.

Every law commands a unicycle's (u, omega). A robot's model turns that into what it can do,
before :func:`world.kinematics.step_all` integrates the step exactly (the same arc):

* ``"unicycle"``: the paper's; any speed and turn rate, as commanded.
* ``"diff_drive"``: two wheels of radius ``r`` an ``axle_length`` L apart. The command asks the
  right and left wheels for ``(u +- omega L / 2) / r`` rad/s; if either is above
  ``wheel_speed_max``, both are scaled by the same factor so that the faster one is at the
  limit, as the Robotarium does: the robot keeps the commanded curvature ``omega / u`` (its
  path) and goes slower along it. It then moves as a unicycle with
  ``u' = r (w_r + w_l) / 2`` and ``omega' = r (w_r - w_l) / L``.
* ``"bicycle"``: a car (the kinematic bicycle about its rear axle, ``wheelbase`` W). Its speed
  is u within ``speed_max``; it steers its front wheel to the commanded curvature,
  ``delta = atan(W omega / u)``, within ``steer_max`` (a turning radius of at least
  ``W / tan(steer_max)``); and it turns at ``v tan(delta) / W``. It cannot turn on the spot.
  For a constant (v, delta) over a step the exact solution is the same arc as the
  unicycle's, so the same integrator steps it.
* ``"diff_drive"`` with ``wheel_accel_max`` > 0: each step the wheels move from their speeds
  towards the saturated command's by at most ``wheel_accel_max dt`` (both changes scaled by
  one factor), and the robot moves by the mean wheel speeds of the step (a linear ramp, so
  the distance and the turn are exact; the path is the arc of those means).
* ``"double_integrator"``: a point mass (a quadrotor flown as one, Crazyswarm's model). Its
  command's two numbers are an acceleration (a_x, a_y), at most ``accel_max`` in norm, cut
  so that the speed stays within ``speed_max`` (fleet.core.robots.double_integrator); over a
  step the acceleration is constant and the step exact, ``v' = v + a dt`` and ``p' = p + v dt
  + a dt^2 / 2``; its heading is that of its velocity (kept while it stands). It starts at
  rest.

The world and ``fleet sim`` both call :meth:`Actuators.step`, so both make the same floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from fleet.core.config import Scenario
from fleet.core.robots import (
    DOUBLE_INTEGRATOR,
    Robot,
    diff_drive,
    diff_drive_accel,
    double_integrator,
)
from world.kinematics import Pose, step_all

__all__ = ["Actuators", "diff_drive"]


class Actuators:
    """Each agent's robot, in layout order, and the state its actuators carry from step to
    step (a ramped diff drive's wheel speeds, a point mass's velocity); :meth:`step` moves
    every agent one step."""

    def __init__(self, sc: Scenario) -> None:
        self.robots: list[Robot] = [sc.robot_of(i) for i in sc.ids]
        #: every agent a unicycle: the commands go through as they are
        self.identity = all(r.model == "unicycle" for r in self.robots)
        #: the ramped diff drives (wheel_accel_max > 0): their wheel speeds (right, left)
        self.wheels = {
            n: (0.0, 0.0)
            for n, r in enumerate(self.robots)
            if r.model == "diff_drive" and r.wheel_accel_max > 0.0
        }
        #: the point masses: their velocities
        self.velocity = {
            n: (0.0, 0.0) for n, r in enumerate(self.robots) if r.model == DOUBLE_INTEGRATOR
        }

    def apply(
        self, commands: Sequence[Sequence[float]], dt: float = 0.0
    ) -> list[tuple[float, float]]:
        """Each steered agent's (u, omega) as its robot carries it out over a step of ``dt``
        (a ramped diff drive's wheel speeds move on); a point mass's is (0, 0), as
        :meth:`step` moves it by itself."""
        out: list[tuple[float, float]] = []
        for n, (c, r) in enumerate(zip(commands, self.robots, strict=True)):
            if n in self.velocity:
                out.append((0.0, 0.0))
            elif n in self.wheels:
                self.wheels[n], uw = diff_drive_accel(c[0], c[1], self.wheels[n], r, dt)
                out.append(uw)
            else:
                out.append(r.actuate(c[0], c[1]))
        return out

    def step(
        self, poses: Sequence[Pose], commands: Sequence[Sequence[float]], dt: float
    ) -> list[Pose]:
        """Every agent's pose after one step of its command."""
        out = step_all(poses, self.apply(commands, dt), dt)
        for n, (vx, vy) in self.velocity.items():
            r = self.robots[n]
            c = commands[n]
            ax, ay = double_integrator(c[0], c[1], vx, vy, r.accel_max, r.speed_max, dt)
            x, y, theta = poses[n]
            wx, wy = vx + ax * dt, vy + ay * dt
            self.velocity[n] = (wx, wy)
            h = 0.5 * dt * dt
            heading = math.atan2(wy, wx) if (wx != 0.0 or wy != 0.0) else theta
            out[n] = (x + vx * dt + ax * h, y + vy * dt + ay * h, heading)
        return out
