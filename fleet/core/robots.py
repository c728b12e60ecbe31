"""A robot's actuation limits, as pure math shared by the world (world/robots.py, which
applies them) and the laws that plan within them (agent/safe.py). No I/O."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Robot:
    """An agent's robot: ``model`` and, for ``"diff_drive"``, its wheels."""

    model: str = "unicycle"
    wheel_radius: float = 0.016
    axle_length: float = 0.105
    wheel_speed_max: float = 12.5

    def actuate(self, u: float, omega: float) -> tuple[float, float]:
        """What this robot does with a commanded (u, omega)."""
        if self.model == "diff_drive":
            return diff_drive(u, omega, self.wheel_radius, self.axle_length, self.wheel_speed_max)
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
