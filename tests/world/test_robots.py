"""The robots beyond the unicycle (world/robots.py): the differential drive's wheel
saturation against its closed form, and the world stepping each agent's robot."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fleet.core.config import ConfigError, parse_scenario
from fleet.core.robots import bicycle
from world.kinematics import step_pose
from world.model import WorldModel
from world.robots import Actuators, diff_drive

PAPER = Path(__file__).resolve().parents[2] / "configs" / "paper.toml"
R, L, WMAX = 0.016, 0.105, 12.5  # the GRITSbot's


def wheels(u: float, omega: float) -> tuple[float, float]:
    return (u + 0.5 * L * omega) / R, (u - 0.5 * L * omega) / R


def test_a_command_the_wheels_can_follow_is_followed() -> None:
    u, omega = 0.1, 1.0
    assert max(map(abs, wheels(u, omega))) < WMAX
    got = diff_drive(u, omega, R, L, WMAX)
    assert got == pytest.approx((u, omega), rel=1e-12)


def test_at_the_edge_the_faster_wheel_is_at_its_limit() -> None:
    u = WMAX * R  # straight ahead, both wheels exactly at the limit: unchanged
    assert diff_drive(u, 0.0, R, L, WMAX) == pytest.approx((u, 0.0))
    u2, w2 = diff_drive(2.0 * u, 0.0, R, L, WMAX)  # twice as fast: halved
    assert (u2, w2) == pytest.approx((u, 0.0))
    spin = diff_drive(0.0, 100.0, R, L, WMAX)  # on the spot: the most it can turn
    assert spin == pytest.approx((0.0, 2 * R * WMAX / L))


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-2.0, 2.0, allow_nan=False),
    st.floats(-20.0, 20.0, allow_nan=False),
)
def test_saturation_keeps_the_commanded_curvature_and_the_wheel_limit(
    u: float, omega: float
) -> None:
    """Robotarium-style: both wheels scaled together, so omega'/u' = omega/u (the path kept),
    no wheel above the limit, the faster at it when the command asked for more, and the
    robot never faster than asked."""
    u2, w2 = diff_drive(u, omega, R, L, WMAX)
    right, left = wheels(u2, w2)
    assert max(abs(right), abs(left)) <= WMAX * (1 + 1e-9)
    asked = max(map(abs, wheels(u, omega)))
    if asked > WMAX:
        assert max(abs(right), abs(left)) == pytest.approx(WMAX)
        scale = WMAX / asked
        assert u2 == pytest.approx(u * scale, abs=1e-12)
        assert w2 == pytest.approx(omega * scale, abs=1e-9)
    else:
        assert (u2, w2) == pytest.approx((u, omega), abs=1e-12)
    assert abs(u2) <= abs(u) + 1e-15 and abs(w2) <= abs(omega) + 1e-12


def scenario(**robot: Any) -> Any:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["robot"] = robot
    doc["agents"][2]["model"] = "unicycle"  # agent 3 stays the paper's
    return parse_scenario(doc)


def test_the_world_steps_each_robot_as_its_model_says() -> None:
    """[robot] model = "diff_drive" for the fleet, agent 3 a unicycle by its own key: one
    step of a fast command moves each diff-drive agent along the saturated arc (exactly
    world.kinematics' arc of the saturated command), and agent 3 along the commanded one."""
    sc = scenario(model="diff_drive")
    assert [sc.robot_of(i).model for i in sc.ids] == ["diff_drive"] * 2 + ["unicycle", "diff_drive"]
    w = WorldModel(sc)
    before = list(w.poses)
    cmds = [(1.0, 2.0)] * len(sc.ids)
    w.advance(cmds)
    dt = sc.run.dt
    for n, (p0, p1) in enumerate(zip(before, w.poses, strict=True)):
        u, omega = (1.0, 2.0) if n == 2 else diff_drive(1.0, 2.0, R, L, WMAX)
        assert p1 == pytest.approx(step_pose(*p0, u, omega, dt), abs=1e-15)
    moved = [
        math.hypot(p1[0] - p0[0], p1[1] - p0[1]) for p0, p1 in zip(before, w.poses, strict=True)
    ]
    assert moved[2] == pytest.approx(1.0 * dt, rel=1e-3)
    assert all(m < 0.21 * dt for k, m in enumerate(moved) if k != 2)  # 0.2 m/s at most


def test_unicycles_change_nothing_and_an_unknown_model_is_refused() -> None:
    assert Actuators(scenario()).identity
    with pytest.raises(ConfigError) as err:
        scenario(model="tank")
    assert err.value.problems[0][0] == "robot.model" and "'diff_drive'" in err.value.problems[0][1]
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["agents"][1]["model"] = "hovercraft"
    with pytest.raises(ConfigError) as err:
        parse_scenario(doc)
    assert err.value.problems[0][0] == "agents[1].model"


W, STEER, VMAX = 0.33, 0.42, 1.0


def test_a_car_keeps_the_commanded_curvature_within_its_steering_and_speed() -> None:
    """Within its limits a car turns exactly as commanded; beyond them its speed is capped
    and its steering angle stops at steer_max (a turning radius of W / tan(steer_max)); it
    cannot turn on the spot."""
    u, omega = 0.5, 0.4  # curvature 0.8: delta = atan(0.264), within 0.42
    assert bicycle(u, omega, W, STEER, VMAX) == pytest.approx((u, omega), rel=1e-12)
    v, w = bicycle(3.0, 2.4, W, STEER, VMAX)  # too fast, same curvature 0.8
    assert (v, w) == pytest.approx((1.0, 0.8), rel=1e-12)
    v, w = bicycle(0.5, 5.0, W, STEER, VMAX)  # curvature 10: steering saturates
    assert v == 0.5 and w == pytest.approx(0.5 * math.tan(STEER) / W, rel=1e-12)
    assert abs(v / w) == pytest.approx(W / math.tan(STEER))  # the tightest turn it has
    assert bicycle(0.0, 3.0, W, STEER, VMAX) == (0.0, 0.0)
    v, w = bicycle(-0.5, 0.4, W, STEER, VMAX)  # reversing, same curvature sign rule
    assert (v, w) == pytest.approx((-0.5, 0.4), rel=1e-12)


@settings(max_examples=300, deadline=None)
@given(st.floats(-3.0, 3.0, allow_nan=False), st.floats(-30.0, 30.0, allow_nan=False))
def test_a_car_never_exceeds_its_limits(u: float, omega: float) -> None:
    v, w = bicycle(u, omega, W, STEER, VMAX)
    assert abs(v) <= VMAX
    if abs(v) > 1e-12:  # (a subnormal speed loses the curvature's digits)
        assert abs(math.atan(W * w / v)) <= STEER + 1e-12
        if abs(math.atan(W * omega / u)) <= STEER and abs(u) <= VMAX:
            assert (v, w) == pytest.approx((u, omega), rel=1e-9, abs=1e-12)


def test_each_law_declares_the_robots_it_drives_and_refuses_the_others() -> None:
    """cbf_qp drives every model, the paper's law every steered one (not the point mass its
    (u, omega) does not command), safe only those its clamp's proof covers;
    a law given a robot it does not drive is a config error naming agents[n].model."""
    from agent.law import law_models
    from agent.params import check_laws
    from fleet.core.robots import ROBOT_MODELS, STEERED

    assert law_models("cbf_qp") == ROBOT_MODELS
    assert law_models("paper") == STEERED == ("unicycle", "diff_drive", "bicycle")
    assert law_models("safe") == ("unicycle", "diff_drive")
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["agents"][2]["model"] = "bicycle"
    check_laws(parse_scenario(doc))  # the paper's law: fine
    doc["controller"]["law"] = "safe"
    with pytest.raises(ConfigError) as err:
        check_laws(parse_scenario(doc))
    (field, words), *_ = err.value.problems
    assert field == "agents[2].model" and "law 'safe' (controller.law) drives" in words
    doc["agents"][2]["model"] = "diff_drive"
    check_laws(parse_scenario(doc))
    doc["controller"]["law"] = "paper"
    doc["agents"][1]["model"] = "double_integrator"
    with pytest.raises(ConfigError) as err:
        check_laws(parse_scenario(doc))
    assert err.value.problems[0][0] == "agents[1].model"
    doc["controller"]["law"] = "cbf_qp"
    check_laws(parse_scenario(doc))


# ---- the point mass (double_integrator) and ramped wheels (wheel_accel_max) ----------------


def point_world(**agent: Any) -> tuple[Any, WorldModel]:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["agents"][1].update(model="double_integrator", **agent)
    sc = parse_scenario(doc)
    return sc, WorldModel(sc)


def test_a_point_mass_under_a_constant_acceleration_is_the_closed_form() -> None:
    """From rest, a constant (a_x, a_y) within the limits for n steps: p = p0 + a t^2 / 2,
    v = a t, its heading that of its velocity; the others move as they would."""
    sc, w = point_world(accel_max=2.0, speed_max=5.0)
    a = (0.6, -0.8)  # |a| = 1
    x0, y0, _ = w.poses[1]
    dt, n = sc.run.dt, 150
    for _ in range(n):
        w.advance([(0.0, 0.0)] + [a] + [(0.0, 0.0)] * 2)
    t = n * dt
    x, y, theta = w.poses[1]
    assert (x, y) == pytest.approx((x0 + 0.5 * a[0] * t * t, y0 + 0.5 * a[1] * t * t), abs=1e-12)
    assert w.actuators.velocity[1] == pytest.approx((a[0] * t, a[1] * t), abs=1e-12)
    assert theta == pytest.approx(math.atan2(a[1], a[0]), abs=1e-12)


def test_a_point_mass_keeps_within_its_acceleration_and_its_speed() -> None:
    sc, w = point_world(accel_max=1.0, speed_max=0.5)
    dt = sc.run.dt
    speeds = []
    for _ in range(200):  # 4 m/s^2 asked for: 1 m/s^2 done, up to 0.5 m/s, then held there
        before = w.actuators.velocity[1]
        w.advance([(0.0, 0.0), (0.0, 4.0), (0.0, 0.0), (0.0, 0.0)])
        after = w.actuators.velocity[1]
        dv = math.hypot(after[0] - before[0], after[1] - before[1])
        assert dv <= 1.0 * dt * (1 + 1e-12)
        speeds.append(math.hypot(*after))
    assert speeds[9] == pytest.approx(10 * dt)  # at accel_max, along the command
    assert max(speeds) == pytest.approx(0.5) and speeds[-1] == pytest.approx(0.5)
    assert all(v <= 0.5 * (1 + 1e-12) for v in speeds)


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-10, 10), st.floats(-10, 10), st.floats(-1, 1), st.floats(-1, 1),
)  # fmt: skip
def test_the_point_mass_limits_never_pass_their_bounds(
    ax: float, ay: float, vx: float, vy: float
) -> None:
    from fleet.core.robots import double_integrator

    if math.hypot(vx, vy) > 1.0:
        return  # it never is: it starts at rest and every step keeps it within speed_max
    dt = 0.05
    bx, by = double_integrator(ax, ay, vx, vy, 2.0, 1.0, dt)
    assert math.hypot(bx, by) <= 2.0 * (1 + 1e-9)
    assert math.hypot(vx + bx * dt, vy + by * dt) <= 1.0 * (1 + 1e-9)
    if math.hypot(ax, ay) <= 2.0 and math.hypot(vx + ax * dt, vy + ay * dt) <= 1.0:
        assert (bx, by) == (ax, ay)  # within both: carried out as it is


def test_ramped_wheels_move_at_most_wheel_accel_max_a_step_and_reach_the_command() -> None:
    """wheel_accel_max: from rest, a command within the wheels' limits is reached after
    ceil(target / (accel dt)) steps, each wheel's speed changing by at most accel dt a step
    (both by the same factor); the distance of each step is the mean wheel speed's."""
    from fleet.core.robots import Robot, diff_drive_accel, wheel_rates

    robot = Robot(model="diff_drive", wheel_accel_max=50.0)
    dt = 0.01
    u, omega = 0.15, 0.5
    target = wheel_rates(u, omega, R, L)
    wheels = (0.0, 0.0)
    steps = 0
    while wheels != pytest.approx(target, abs=1e-12) and steps < 100:
        steps += 1
        new, (u2, w2) = diff_drive_accel(u, omega, wheels, robot, dt)
        step = max(abs(new[0] - wheels[0]), abs(new[1] - wheels[1]))
        assert step <= 50.0 * dt * (1 + 1e-12)
        mean = (0.5 * (new[0] + wheels[0]), 0.5 * (new[1] + wheels[1]))
        assert (u2, w2) == pytest.approx((0.5 * R * sum(mean), R * (mean[0] - mean[1]) / L))
        wheels = new
    assert steps == math.ceil(max(map(abs, target)) / (50.0 * dt))
    # once there it stays, and the command is carried out as a plain diff drive would
    again, uw = diff_drive_accel(u, omega, wheels, robot, dt)
    assert again == pytest.approx(target) and uw == pytest.approx((u, omega))
    # no limit (0): at once, as diff_drive
    at_once, uw = diff_drive_accel(u, omega, (0.0, 0.0), Robot(model="diff_drive"), dt)
    assert at_once == pytest.approx(target)
    assert uw == pytest.approx((0.5 * u, 0.5 * omega))  # the ramp of one step from rest


def test_cbf_qp_tracks_the_point_mass_velocity_exactly_and_brings_it_to_its_goal() -> None:
    """cbf_qp on a point mass: its velocity from its positions and its own commands equals the
    world's, step after step (fleet sim's floats), and it ends at its goal."""
    from agent.params import law_runner

    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["controller"]["law"] = "cbf_qp"
    doc["agents"] = [doc["agents"][0] | {"model": "double_integrator", "hears": []}]
    sc = parse_scenario(doc)
    w = WorldModel(sc)
    run = law_runner(sc, 1)
    law = run._law
    for k in range(3000):
        x, y, theta = w.poses[0]
        c = run.step(k * sc.run.dt, x, y, theta, {}, [])[0]
        assert law._v == pytest.approx(w.actuators.velocity[0], abs=1e-9)
        w.advance([c])
    a = sc.agents[0]
    assert math.hypot(w.poses[0][0] - a.goal[0], w.poses[0][1] - a.goal[1]) < sc.run.goal_tolerance
