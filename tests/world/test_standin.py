"""The stand-in robot (``fleet robot``, world/standin.py) without a session: the commands it
hears reach its wheels after its actuation delay, its watchdog stops it, its robot model
limits it, and its poses are its own (noise from its own seed)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import pytest

from fleet.core.config import Scenario, load_scenario
from fleet.core.control import Command
from fleet.core.errors import BadInputError
from fleet.core.wire import Cmd, End, Keys, encode
from fleet.net.role import Sample, StopRequested
from fleet.net.session import ZenohOptions
from world.kinematics import step_pose
from world.standin import StandIn

HIL = Path(__file__).resolve().parents[2] / "configs" / "hil.toml"
KEYS = Keys("t-robot")


@pytest.fixture(scope="module")
def sc() -> Scenario:
    return load_scenario(HIL)


def robot(sc: Scenario, **kw: float) -> StandIn:
    opts: dict[str, float] = {"noise": 0.0, "slip": 0.0, **kw}
    return StandIn(sc, 4, KEYS, ZenohOptions(), **opts)  # type: ignore[arg-type]


def cmd(r: StandIn, u: float, omega: float, now: float, k: int = 0, who: int = 4) -> None:
    data = encode(Cmd(k=k, id=who, cmd=Command(u, omega, 0.0, 0.0, 0), heard=[]))
    r._handle(Sample(KEYS.cmd(4), data, time.time_ns()), now)


def test_a_command_reaches_the_wheels_after_the_actuation_delay(sc: Scenario) -> None:
    r = robot(sc, delay=0.03)
    x0, y0, th0 = r.pose
    cmd(r, 0.5, 0.0, now=100.0)
    p = r.tick(100.02, 0.02)  # not yet at the wheels: still
    assert (p.x, p.y, p.theta) == (x0, y0, th0)
    p = r.tick(100.04, 0.02)
    assert (p.x, p.y, p.theta) == pytest.approx(step_pose(x0, y0, th0, 0.5, 0.0, 0.02))
    assert r.commands == 1 and p.id == 4


def test_the_watchdog_stops_a_robot_whose_commands_stopped(sc: Scenario) -> None:
    r = robot(sc, delay=0.0, watchdog=0.25)
    cmd(r, 0.5, 0.0, now=10.0)
    r.tick(10.0, 0.02)
    moving = r.tick(10.2, 0.02)
    still = r.tick(10.3, 0.02)  # 0.3 s since the command reached the wheels
    assert (still.x, still.y) == (moving.x, moving.y)


def test_its_wheels_saturate_as_its_model_says(sc: Scenario) -> None:
    r = robot(sc, delay=0.0)
    cmd(r, 5.0, 0.0, now=1.0)  # far faster than its wheels turn
    x0, y0, _ = r.pose
    p = r.tick(1.0, 1.0)
    top = r.robot.wheel_radius * r.robot.wheel_speed_max
    assert math.hypot(p.x - x0, p.y - y0) == pytest.approx(top)


def test_only_its_own_commands_count_and_the_end_of_the_run_ends_it(sc: Scenario) -> None:
    r = robot(sc)
    cmd(r, 0.5, 0.0, now=1.0, who=3)  # another agent's id on its key
    r._handle(Sample(KEYS.cmd(4), b"junk", time.time_ns()), 1.0)
    assert r.commands == 0 and r.malformed == 2 and r.ended is None
    r._handle(Sample(KEYS.obs(4), encode(End(k=9, reason="horizon")), time.time_ns()), 1.0)
    assert r.ended == "the run ended after step 9 (horizon)"
    r2 = robot(sc)
    r2._handle(StopRequested(15), 1.0)
    assert r2.ended == "interrupted"


def test_its_noise_is_its_own_seeds(sc: Scenario) -> None:
    a, b, c = (robot(sc, noise=0.01, seed=s) for s in (1, 1, 2))
    pa, pb, pc = (r.tick(0.0, 0.02) for r in (a, b, c))
    assert (pa.x, pa.y, pa.theta) == (pb.x, pb.y, pb.theta) != (pc.x, pc.y, pc.theta)
    assert abs(pa.x - sc.agent(4).start[0]) < 0.05


def test_a_robot_that_is_not_external_is_refused(sc: Scenario) -> None:
    with pytest.raises(BadInputError, match=r"agents\[0\].external is false"):
        StandIn(sc, 1, KEYS, ZenohOptions())
