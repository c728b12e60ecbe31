"""A robot's actuation limits (``"unicycle"``, ``"diff_drive"``, ``"bicycle"``), as pure math
shared by the world (world/robots.py, which applies them) and the laws that plan within them
(agent/safe.py). No I/O."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: every robot model there is (fleet.core.config.RobotModel)
ROBOT_MODELS = ("unicycle", "diff_drive", "bicycle")


@dataclass(frozen=True)
class Robot:
    """An agent's robot: ``model`` and, for ``"diff_drive"``, its wheels."""

    model: str = "unicycle"
    wheel_radius: float = 0.016
    axle_length: float = 0.105
    wheel_speed_max: float = 12.5
    wheelbase: float = 0.33
    steer_max: float = 0.42
    speed_max: float = 1.0

    def actuate(self, u: float, omega: float) -> tuple[float, float]:
        """What this robot does with a commanded (u, omega)."""
        if self.model == "diff_drive":
            return diff_drive(u, omega, self.wheel_radius, self.axle_length, self.wheel_speed_max)
        if self.model == "bicycle":
            return bicycle(u, omega, self.wheelbase, self.steer_max, self.speed_max)
        return u, omega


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


def bicycle(
    u: float, omega: float, wheelbase: float, steer_max: float, speed_max: float
) -> tuple[float, float]:
    """What a car-like robot (kinematic bicycle, rear axle) does with (u, omega): its speed
    ``v`` is u within ``speed_max``; its steering angle ``delta = atan(wheelbase omega / u)``
    (the commanded curvature) within ``steer_max``; and it turns at ``v tan(delta) /
    wheelbase``. It cannot turn on the spot: u = 0 moves it nowhere."""
    v = max(-speed_max, min(speed_max, u))
    if u == 0.0:
        return 0.0, 0.0
    delta = math.atan(wheelbase * omega / u)
    delta = max(-steer_max, min(steer_max, delta))
    return v, v * math.tan(delta) / wheelbase
