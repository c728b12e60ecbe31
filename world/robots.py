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

The world and ``fleet sim`` both call :func:`actuate`, so both make the same floats.
"""

from __future__ import annotations

from collections.abc import Sequence

from fleet.core.config import RobotConfig, Scenario


def diff_drive(
    u: float, omega: float, wheel_radius: float, axle_length: float, wheel_speed_max: float
) -> tuple[float, float]:
    """What a differential-drive robot does with (u, omega): its (u', omega'), wheel speeds
    saturated together at ``wheel_speed_max`` (the curvature kept)."""
    half = 0.5 * axle_length * omega
    right = (u + half) / wheel_radius
    left = (u - half) / wheel_radius
    top = max(abs(right), abs(left))
    if top > wheel_speed_max:
        scale = wheel_speed_max / top
        right *= scale
        left *= scale
    return (
        0.5 * wheel_radius * (right + left),
        wheel_radius * (right - left) / axle_length,
    )


class Actuators:
    """Each agent's robot, in layout order; :meth:`apply` maps the commands of a step."""

    def __init__(self, sc: Scenario) -> None:
        self.robots: list[RobotConfig] = [sc.robot_of(i) for i in sc.ids]
        #: every agent a unicycle: the commands go through as they are
        self.identity = all(r.model == "unicycle" for r in self.robots)

    def apply(self, commands: Sequence[Sequence[float]]) -> list[tuple[float, float]]:
        """Each agent's (u, omega) as its robot carries it out."""
        out: list[tuple[float, float]] = []
        for cmd, r in zip(commands, self.robots, strict=True):
            if r.model == "diff_drive":
                out.append(
                    diff_drive(cmd[0], cmd[1], r.wheel_radius, r.axle_length, r.wheel_speed_max)
                )
            else:
                out.append((cmd[0], cmd[1]))
        return out
