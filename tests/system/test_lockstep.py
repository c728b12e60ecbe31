"""A lockstep networked run makes the very run ``fleet sim`` makes.

``fleet up`` (world, supervisor and one process per agent, over Zenoh on 127.0.0.1) and the
same processes started one by one by hand must both record per-step trajectories identical
to ``fleet sim``'s on the same config: the same floats, compared with ``==``.
"""

from __future__ import annotations

import secrets
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from syshelp import PAPER, Proc, Procs, assert_same_run, raw_topic, try_read

from fleet.core.config import load_scenario
from fleet.net.session import free_tcp_port
from fleet.record.foxglove import TOPICS as SCENE_TOPICS
from fleet.record.reader import RecordData, iter_messages, read_record

#: seconds a whole paper run may take on a busy 2-core machine (it takes ~4-6 s idle)
RUN_DEADLINE_S = 120.0


@dataclass
class UpRun:
    rc: int
    proc: Proc
    record: RecordData | None
    run_id: str


@pytest.fixture(scope="module")
def paper_up(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UpRun]:
    """One ``fleet up configs/paper.toml`` (lockstep), shared by the tests below. No --logs:
    the launcher keeps its logs only when something went wrong, and says where."""
    tmp = tmp_path_factory.mktemp("paper-up")
    procs = Procs(tmp / "procs")
    run_id = f"t-paper-up-{secrets.token_hex(3)}"
    try:
        out = tmp / "up.mcap"
        up = procs.fleet("fleet up", "up", PAPER, "--out", out, "--run-id", run_id, "--quiet")
        rc = up.wait(RUN_DEADLINE_S)
        yield UpRun(rc, up, try_read(out), run_id)
    finally:
        procs.cleanup()


@pytest.mark.timeout(180)
def test_up_lockstep_is_the_same_run_as_sim(
    paper_up: UpRun, sim_record: Callable[[Path], RecordData]
) -> None:
    up = paper_up.proc
    assert paper_up.rc == 0, f"fleet up exited {paper_up.rc}\n{up.output()}"
    rec = paper_up.record
    assert rec is not None
    assert rec.complete
    assert rec.config.mode == "up" and rec.config.clock == "lockstep"
    assert rec.summary is not None and rec.summary.reason == "all_reached", rec.summary
    assert_same_run(rec, sim_record(PAPER))
    assert [e.agents for e in rec.events if e.kind == "goal_reached"] == [[3], [4], [2], [1]]
    assert not up.left_over(), f"processes left: {up.left_over()}"


def _viewer_messages(path: str) -> list[tuple[str, int, bytes]]:
    """The record's Foxglove channels (fleet/record/foxglove.py), as stored: topic, time, bytes."""
    return [(t, m.log_time, m.data) for t, m in iter_messages(path) if t in SCENE_TOPICS]


@pytest.mark.timeout(180)
def test_up_lockstep_records_the_same_scene_as_sim(
    paper_up: UpRun, sim_record: Callable[[Path], RecordData]
) -> None:
    """The scene, /tf, the log and the plot are built from the steps and events alone, so the
    lockstep networked record holds them byte for byte as fleet sim's does."""
    rec = paper_up.record
    assert rec is not None, paper_up.proc.output()
    up, sim = _viewer_messages(rec.path), _viewer_messages(sim_record(PAPER).path)
    assert {t for t, _, _ in sim} == set(SCENE_TOPICS)
    assert len(up) == len(sim)
    for n, (a, b) in enumerate(zip(up, sim, strict=True)):
        assert a == b, f"message {n}: {a[:2]} (up) differs from {b[:2]} (sim)"


@pytest.mark.timeout(180)
def test_up_record_holds_every_wire_message(paper_up: UpRun) -> None:
    """The supervisor records every message of the run on its /raw/<key> channel: one
    observation per agent and step (plus the End), one command per agent and step, one state
    per step, the world's Done and every agent's Stats. O(N) messages a step, whoever hears
    whom: there is no per-link key any more."""
    rec = paper_up.record
    assert rec is not None, paper_up.proc.output()
    sc = load_scenario(PAPER)
    rid = paper_up.run_id
    steps = len(rec.steps)
    want = {raw_topic(rid, "world/state"): steps, raw_topic(rid, "world/done"): 1}
    for i in sc.ids:
        want[raw_topic(rid, f"agent/{i}/obs")] = steps + 1
        want[raw_topic(rid, f"agent/{i}/cmd")] = steps
        want[raw_topic(rid, f"agent/{i}/stats")] = 1
    assert {t: n for t, n in rec.raw_counts.items() if t in want} == want
    # and, at the end, the launcher's word of each process that ended (launcher/exit), as many
    # as the supervisor was still recording to hear: one an agent at most
    extra = {t: n for t, n in rec.raw_counts.items() if t not in want}
    assert set(extra) <= {raw_topic(rid, "launcher/exit")}, extra
    assert all(n <= len(sc.ids) for n in extra.values()), extra
    assert rec.summary is not None
    assert rec.summary.received == {str(i): {str(j): steps for j in sc.hears(i)} for i in sc.ids}
    assert rec.summary.malformed == {
        "supervisor": 0,
        "world": 0,
        "agents": {str(i): 0 for i in sc.ids},
    }


@pytest.mark.timeout(180)
def test_clean_up_run_reports_no_failure_and_leaves_no_logs(paper_up: UpRun) -> None:
    """A run where every process ends in order: no worker is reported as exiting during the
    run, nothing is printed as a failure, and the temporary log folder is removed."""
    out = paper_up.proc.stdout + paper_up.proc.stderr
    assert paper_up.rc == 0, paper_up.proc.output()
    assert "exited with code" not in out, out
    assert "failure" not in out, out
    left = sorted(Path(tempfile.gettempdir()).glob(f"fleet-{paper_up.run_id}-*"))
    assert not left, f"log folders left behind: {left}"


@pytest.mark.timeout(180)
def test_single_roles_started_by_hand_make_the_same_run(
    tmp_path: Path, procs: Procs, run_id: str, sim_record: Callable[[Path], RecordData]
) -> None:
    """``fleet world``, ``fleet supervisor`` and ``fleet agent --id N`` as separate processes,
    in peer mode (the option ``fleet up``'s star does not use): the world listens on a free
    port, every other process connects to it as a peer."""
    sc = load_scenario(PAPER)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    peer = ["--connect", endpoint, "--listen", "tcp/127.0.0.1:0"]
    out = tmp_path / "hand.mcap"
    started = [
        procs.fleet("world", "world", PAPER, "--run-id", run_id, "--listen", endpoint),
        procs.fleet("supervisor", "supervisor", PAPER, "--out", out, "--run-id", run_id, *peer),
    ]
    started += [
        procs.fleet(f"agent {i}", "agent", PAPER, "--id", str(i), "--run-id", run_id, *peer)
        for i in sc.ids
    ]
    codes = {p.name: p.wait(RUN_DEADLINE_S) for p in started}
    assert codes == dict.fromkeys(codes, 0), "\n".join(
        [str(codes)] + [p.output() for p in started if p.popen.returncode]
    )
    rec = read_record(out)
    assert rec.complete
    assert rec.config.run_id == run_id
    assert_same_run(rec, sim_record(PAPER))
    # every observation the world sent reached the supervisor: one per agent and step
    steps = len(rec.steps)
    for i in sc.ids:
        assert rec.raw_counts.get(raw_topic(run_id, f"agent/{i}/obs")) == steps + 1, i
    assert rec.raw_counts.get(raw_topic(run_id, "world/state")) == steps
