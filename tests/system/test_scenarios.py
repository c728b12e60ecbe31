"""Fault scenarios through ``fleet up``: a link that drops out of range, and a collision.

configs/out_of_range.toml: the leader (proximity = false) drives away from its follower
until their distance reaches the radio range 2 R0 = 6; from that step on the world must stop
sending the leader's position to the follower, and every record of the run must agree.

configs/collision.toml: two agents that do not hear each other cross; ``fleet up`` must flag
the violation (pair and step) in the record and on its console, and exit 1.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from syshelp import (
    COLLISION,
    OUT_OF_RANGE,
    Procs,
    assert_same_run,
    events,
    log_tails,
    raw_topic,
)

from fleet.core.config import load_scenario
from fleet.core.wire import Obs, decode
from fleet.record.reader import RecordData, iter_messages, read_record

RUN_DEADLINE_S = 120.0


def _first_out_of_range(rec: RecordData, i: int, j: int, wireless_range: float) -> int:
    """The first step whose positions put i and j at least the wireless range apart
    (the link is up while the squared distance is below range^2, as the radio computes it)."""
    n_i, n_j = rec.ids.index(i), rec.ids.index(j)
    r2 = wireless_range * wireless_range
    for s in rec.steps:
        dx = s.x[n_i] - s.x[n_j]
        dy = s.y[n_i] - s.y[n_j]
        if not dx * dx + dy * dy < r2:
            return s.k
    raise AssertionError(f"agents {i} and {j} never got out of range")


@pytest.mark.timeout(180)
def test_out_of_range_neighbour_stops_reaching_the_agent(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    sc = load_scenario(OUT_OF_RANGE)  # fails here if a goal outside O is still refused
    out = tmp_path / "oor.mcap"
    logs = tmp_path / "logs"
    up = procs.fleet(
        "fleet up", "up", OUT_OF_RANGE, "--out", out, "--run-id", run_id, "--logs", logs, "--quiet"
    )
    rc = up.wait(RUN_DEADLINE_S)
    # the leader leaves the disc O on purpose; it does not encode the proximity term, so that
    # is a link drop, not a violation, and both agents reach their goals
    assert rc == 0, f"fleet up exited {rc}\n{up.output()}\n{log_tails(logs)}"
    rec = read_record(out)
    assert rec.complete
    assert_same_run(rec, sim_record(OUT_OF_RANGE))

    drop = _first_out_of_range(rec, 2, 1, 2 * sc.region.R0)
    assert 0 < drop < len(rec.steps) - 1, drop
    n2 = rec.ids.index(2)

    # what agent 2 reports it used, step by step: 1 up to the drop; then 1's last position,
    # for neighbour_timeout; never from then on
    hold = round(sc.network.neighbour_timeout / sc.run.dt)
    # (the step's count of positions used, and the oldest one's age in steps)
    heard = [(s.k, s.heard[n2], s.oldest[n2]) for s in rec.steps]
    assert all(h == 1 and a == 0 for k, h, a in heard if k < drop), heard[:drop]
    held = [(k, h, a) for k, h, a in heard if drop <= k <= drop + hold - 1]
    assert [(h, a) for _, h, a in held] == [(1, n) for n in range(1, hold + 1)], held
    gone = [x for x in heard if x[0] > drop + hold]
    assert gone and all(h == 0 and a == -1 for _, h, a in gone), gone[:5]

    # the link_drop event, for (2, 1), at the step the distance first reaches 2 R0
    drops = events(rec, "link_drop")
    assert [(e.step, e.agents) for e in drops] == [(drop, [2, 1])], drops
    assert "out of range" in drops[0].detail
    assert events(rec, "link_restored") == []

    # the raw channel agent/2/obs: one observation per step (and the End); agent 1's
    # position is in it exactly while the link is up
    topic = raw_topic(run_id, "agent/2/obs")
    assert rec.raw_counts.get(topic) == len(rec.steps) + 1
    sent = [decode(m.data) for t, m in iter_messages(out) if t == topic]
    obs = [o for o in sent if isinstance(o, Obs)]
    assert [o.k for o in obs] == list(range(len(rec.steps)))
    assert [o.k for o in obs if [n.id for n in o.nbrs] == [1]] == list(range(drop))
    assert all(o.nbrs == [] for o in obs if o.k >= drop)

    # agent 2's own count of what it received agrees
    assert rec.summary is not None
    received = rec.summary.received or {}
    assert received.get("2") == {"1": drop}, rec.summary


@pytest.mark.timeout(180)
def test_collision_is_flagged_with_pair_and_step(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    out = tmp_path / "collision.mcap"
    logs = tmp_path / "logs"
    up = procs.fleet(
        "fleet up", "up", COLLISION, "--out", out, "--run-id", run_id, "--logs", logs, "--quiet"
    )
    rc = up.wait(RUN_DEADLINE_S)
    assert rc == 1, f"fleet up exited {rc}, expected 1\n{up.output()}\n{log_tails(logs)}"
    rec = read_record(out)
    pair = (rec.ids.index(1), rec.ids.index(2))

    def c12(s: Any) -> float:  # the pair's c where the step has it (a near pair), else inf
        return next((c for a, b, c in s.near if (a, b) == pair), math.inf)

    first = next((s.k for s in rec.steps if c12(s) < 0), None)
    assert first is not None, "the agents never collided"

    collisions = [e for e in events(rec, "violation") if e.agents == [1, 2]]
    assert len(collisions) == 1, collisions
    ev = collisions[0]
    assert ev.step == first
    assert "collision" in ev.detail
    assert ev.value == c12(rec.steps[first])

    # the event line on the console of `fleet up`, as it happened
    line = re.compile(rf"^step {first} t=\S+s violation: agents 1-2: collision", re.M)
    assert line.search(up.stdout), up.output()
    # the report printed at the end lists it too, and says the run failed
    assert re.search(rf"step +{first} t=\S+s violation 1-2: collision", up.stdout), up.stdout
    assert "result: FAILED" in up.stdout

    assert_same_run(rec, sim_record(COLLISION))
