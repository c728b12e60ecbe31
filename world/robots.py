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

The world and ``fleet sim`` both call :func:`actuate`, so both make the same floats.
"""

from __future__ import annotations

from collections.abc import Sequence

from fleet.core.config import Scenario
from fleet.core.robots import Robot, diff_drive

__all__ = ["Actuators", "diff_drive"]


class Actuators:
    """Each agent's robot, in layout order; :meth:`apply` maps the commands of a step."""

    def __init__(self, sc: Scenario) -> None:
        self.robots: list[Robot] = [sc.robot_of(i) for i in sc.ids]
        #: every agent a unicycle: the commands go through as they are
        self.identity = all(r.model == "unicycle" for r in self.robots)

    def apply(self, commands: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
        """Each agent's (u, omega) as its robot carries it out."""
        return [r.actuate(c[0], c[1]) for c, r in zip(commands, self.robots, strict=True)]
