"""A robot's actuation limits (``"unicycle"``, ``"diff_drive"``, ``"bicycle"``,
``"double_integrator"``), as pure math shared by the world (world/robots.py, which applies
them) and the laws that plan within them (agent/safe.py, agent/cbf_qp.py). No I/O."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: the robots commanded by a unicycle's (u, omega)
STEERED = ("unicycle", "diff_drive", "bicycle")
#: the robot commanded by an acceleration (a_x, a_y): a quadrotor flown as a point mass
DOUBLE_INTEGRATOR = "double_integrator"
#: every robot model there is (fleet.core.config.RobotModel)
ROBOT_MODELS = (*STEERED, DOUBLE_INTEGRATOR)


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
    #: diff_drive: rad/s^2 a wheel's speed changes at most (0: at once)
    wheel_accel_max: float = 0.0
    #: double_integrator: m/s^2 of acceleration at most (Crazyswarm-like)
    accel_max: float = 2.0

    @property
    def top_speed(self) -> float:
        """The most speed this robot has (m/s; a unicycle's is unbounded)."""
        if self.model == "diff_drive":
            return self.wheel_radius * self.wheel_speed_max
        if self.model in ("bicycle", DOUBLE_INTEGRATOR):
            return self.speed_max
        return math.inf

    def actuate(self, u: float, omega: float) -> tuple[float, float]:
        """What this robot does with a commanded (u, omega)."""
        if self.model == "diff_drive":
            return diff_drive(u, omega, self.wheel_radius, self.axle_length, self.wheel_speed_max)
        if self.model == "bicycle":
            return bicycle(u, omega, self.wheelbase, self.steer_max, self.speed_max)
        return u, omega


def wheel_rates(
    u: float, omega: float, wheel_radius: float, axle_length: float
) -> tuple[float, float]:
    """The (right, left) wheel speeds (rad/s) of a differential drive doing (u, omega)."""
    half = 0.5 * axle_length * omega
    return (u + half) / wheel_radius, (u - half) / wheel_radius


def diff_drive_accel(
    u: float,
    omega: float,
    wheels: tuple[float, float],
    robot: Robot,
    dt: float,
) -> tuple[tuple[float, float], tuple[float, float]]:
    """A differential drive with ``wheel_accel_max``: the wheel speeds it reaches over one
    step from ``wheels`` (right, left) towards those of the saturated (u, omega), each moved
    by at most ``wheel_accel_max * dt`` (both scaled by the same factor, so the change keeps
    its direction in wheel space); and the (u', omega') of the mean wheel speeds over the
    step (a linear ramp: the exact distance and turn)."""
    u, omega = diff_drive(u, omega, robot.wheel_radius, robot.axle_length, robot.wheel_speed_max)
    r0, l0 = wheels
    r1, l1 = wheel_rates(u, omega, robot.wheel_radius, robot.axle_length)
    step = robot.wheel_accel_max * dt
    top = max(abs(r1 - r0), abs(l1 - l0))
    if step > 0.0 and top > step:
        f = step / top
        r1, l1 = r0 + f * (r1 - r0), l0 + f * (l1 - l0)
    rm, lm = 0.5 * (r0 + r1), 0.5 * (l0 + l1)
    return (r1, l1), (
        0.5 * robot.wheel_radius * (rm + lm),
        robot.wheel_radius * (rm - lm) / robot.axle_length,
    )


def double_integrator(
    ax: float, ay: float, vx: float, vy: float, accel_max: float, speed_max: float, dt: float
) -> tuple[float, float]:
    """The acceleration a point mass at velocity (vx, vy) carries out over a step of a
    commanded (ax, ay): its norm at most ``accel_max`` (scaled, its direction kept), then cut
    so that the velocity at the end of the step is at most ``speed_max`` (the step's end
    velocity is scaled back onto that circle and the acceleration is the one that reaches
    it). Constant over the step, so the step is exact: ``v' = v + a dt``, ``p' = p + v dt +
    a dt^2 / 2``."""
    ax, ay = clip_norm(ax, ay, accel_max)
    wx, wy = vx + ax * dt, vy + ay * dt
    speed = math.hypot(wx, wy)
    if speed > speed_max:
        wx, wy = wx * speed_max / speed, wy * speed_max / speed
        ax, ay = (wx - vx) / dt, (wy - vy) / dt
    return ax, ay


def clip_norm(x: float, y: float, top: float) -> tuple[float, float]:
    """(x, y) scaled down to norm ``top`` if it is longer (its direction kept)."""
    n = math.hypot(x, y)
    if n > top:
        return x * top / n, y * top / n
    return x, y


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


#: a part of a robot's body as drawn, in its own frame (x ahead, y to its left, m): the
#: centre (cx, cy), the length along x and the width along y
Box = tuple[float, float, float, float]


def body_boxes(robot: Robot, radius: float) -> list[Box]:
    """A robot's body, to scale, as the views draw it beside its disc of ``radius``: a
    diff-drive's two wheels (each ``2 wheel_radius`` long, ``axle_length / 2`` to each side),
    a car's chassis (``wheelbase`` long ahead of its rear axle, half as wide), a point mass's
    four rotors (on its diagonals, within its disc); none for the paper's unicycle."""
    if robot.model == "diff_drive":
        d, w = 2.0 * robot.wheel_radius, 0.25 * robot.wheel_radius
        return [(0.0, side * 0.5 * robot.axle_length, d, w) for side in (1.0, -1.0)]
    if robot.model == "bicycle":
        length = robot.wheelbase
        return [(0.5 * length, 0.0, length, 0.5 * length)]
    if robot.model == DOUBLE_INTEGRATOR:
        arm, d = 0.5 * radius, 0.3 * radius
        return [(sx * arm, sy * arm, d, d) for sx in (1.0, -1.0) for sy in (1.0, -1.0)]
    return []


def box_corners(x: float, y: float, theta: float, box: Box) -> list[tuple[float, float]]:
    """The four corners of one box of a body (:func:`body_boxes`) of a robot at (x, y, theta)."""
    c, sn = math.cos(theta), math.sin(theta)
    cx, cy, hx, hy = box[0], box[1], 0.5 * box[2], 0.5 * box[3]
    return [
        (x + c * (cx + px) - sn * (cy + py), y + sn * (cx + px) + c * (cy + py))
        for px, py in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))
    ]
