"""Eq. (1), the unicycle, integrated exactly over a step for a constant command.

For constant (u, omega) over T the solution is an arc:

    theta' = theta + omega T
    x' = x + u T [cos(theta) S(omega T) - sin(theta) C(omega T)]
    y' = y + u T [sin(theta) S(omega T) + cos(theta) C(omega T)]

with S(a) = sin(a)/a and C(a) = (1 - cos a)/a = 2 sin^2(a/2)/a, both taken by their series near
a = 0 so that a straight line is exact too. theta is wrapped to (-pi, pi].
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from fleet.core.geometry import wrap_angle

Pose = tuple[float, float, float]
#: above this many agents the world steps with numpy across agents
VECTOR_THRESHOLD = 64
_SMALL = 1e-4
_TWO_PI = 2.0 * math.pi


def _sc(a: float) -> tuple[float, float]:
    """(sin a / a, (1 - cos a) / a), accurate for small a."""
    if abs(a) < _SMALL:
        a2 = a * a
        return 1.0 - a2 / 6.0, a * (0.5 - a2 / 24.0)
    h = math.sin(0.5 * a)
    return math.sin(a) / a, 2.0 * h * h / a


def step_pose(x: float, y: float, theta: float, u: float, omega: float, dt: float) -> Pose:
    """One exact step of eq. (1)."""
    a = omega * dt
    s, c = _sc(a)
    ct = math.cos(theta)
    st = math.sin(theta)
    d = u * dt
    return (
        x + d * (ct * s - st * c),
        y + d * (st * s + ct * c),
        wrap_angle(theta + a),
    )


def step_many(
    x: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    theta: npt.NDArray[np.float64],
    u: npt.NDArray[np.float64],
    omega: npt.NDArray[np.float64],
    dt: float,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Eq. (1) for many agents at once, vectorised (for large N)."""
    a = omega * dt
    small = np.abs(a) < _SMALL
    safe = np.where(small, 1.0, a)
    h = np.sin(0.5 * safe)
    s = np.where(small, 1.0 - a * a / 6.0, np.sin(safe) / safe)
    c = np.where(small, a * (0.5 - a * a / 24.0), 2.0 * h * h / safe)
    ct = np.cos(theta)
    st = np.sin(theta)
    d = u * dt
    th = np.mod(theta + a + np.pi, 2.0 * np.pi) - np.pi
    th = np.where(th == -np.pi, np.pi, th)
    return x + d * (ct * s - st * c), y + d * (st * s + ct * c), th


def step_all(
    poses: Sequence[Sequence[float]], commands: Sequence[Sequence[float]], dt: float
) -> list[Pose]:
    """Advance every agent one step. The world and ``fleet sim`` both call this, so both make
    the same floats; scalar math for small fleets, numpy across agents for large ones.

    ``poses[n]`` is ``(x, y, theta)``, ``commands[n]`` starts with ``(u, omega)`` (a
    :class:`~agent.lbf.Command` will do)."""
    n = len(poses)
    if len(commands) != n:  # on both paths: numpy would broadcast a single command
        raise ValueError(f"step_all: {n} poses but {len(commands)} commands")
    if n < VECTOR_THRESHOLD:
        # step_pose, _sc and wrap_angle inline: the same operations, without the calls
        sin = math.sin
        cos = math.cos
        fmod = math.fmod
        pi = math.pi
        two_pi = _TWO_PI
        out: list[Pose] = []
        for i in range(n):
            pose = poses[i]
            theta = pose[2]
            cmd = commands[i]
            a = cmd[1] * dt
            if abs(a) < _SMALL:
                a2 = a * a
                s = 1.0 - a2 / 6.0
                c = a * (0.5 - a2 / 24.0)
            else:
                h = sin(0.5 * a)
                s = sin(a) / a
                c = 2.0 * h * h / a
            ct = cos(theta)
            st = sin(theta)
            d = cmd[0] * dt
            w = fmod(theta + a + pi, two_pi)
            if w < 0.0:
                w += two_pi
            w -= pi
            if w == -pi:
                w = pi
            out.append((pose[0] + d * (ct * s - st * c), pose[1] + d * (st * s + ct * c), w))
        return out
    arr = np.asarray([(p[0], p[1], p[2]) for p in poses], dtype=np.float64)
    cmd_arr = np.asarray([(c[0], c[1]) for c in commands], dtype=np.float64)
    xs, ys, ts = step_many(arr[:, 0], arr[:, 1], arr[:, 2], cmd_arr[:, 0], cmd_arr[:, 1], dt)
    return list(zip(xs.tolist(), ys.tolist(), ts.tolist(), strict=True))
