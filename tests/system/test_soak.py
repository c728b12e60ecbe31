"""A short soak (``python -m bench.soak``): a handful of realtime runs with faults, host
cut-offs and CPU hogs, every one of which must end whole.

The soak checks each run itself (and says which failed, and why); this test runs it, asserts its
verdict, and checks the same things again from what it kept: every record complete and holding
every step the world ran, no hang report in any world's log, no process of any run left (by pid
and start time in /proc), and that the runs did exercise a rejoin (a cut or a freeze long enough
that a session must drop). The figures (wall times, how far behind) are the soak's to print, not
this test's to judge.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from syshelp import is_gone

from bench import netns, soak
from fleet.record.reader import read_record

#: the seed draws a fleet up run with a partition, a kill, a blackout and a freeze past the
#: lease, and a hosts run with a host cut sure to drop a session (bench/soak.py runs hundreds)
RUNS, HORIZON, SEED = 2, 5.0, 2
#: a cut or a freeze this long always outlasts the lease (1 s): the session drops; and over
#: this long before the end, the process has time to come back
SURE_DROP_S, BACK_S = 2.0, 1.5


def sure_to_rejoin(at: float, duration: float) -> bool:
    return duration >= SURE_DROP_S and at + duration + BACK_S <= HORIZON


@pytest.mark.timeout(300)
def test_a_short_soak_ends_every_run_whole(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    hosts = netns.unavailable_reason() is None
    plans = soak.plan_runs(RUNS, SEED, HORIZON, hosts, 1.0)
    sure = [
        p.n
        for p in plans
        if (p.cut and sure_to_rejoin(p.cut[1], p.cut[2]))
        or (p.freeze and sure_to_rejoin(p.freeze[1], p.freeze[2]))
        or any(f["kind"] == "freeze" and sure_to_rejoin(f["at"], f["duration"]) for f in p.faults)
    ]
    assert sure, f"seed {SEED}: no run drops a session; pick another ({plans})"
    report = tmp_path / "soak.json"
    argv = ["--runs", str(RUNS), "--horizon", str(HORIZON), "--seed", str(SEED), "--hogs", "2"]
    rc = soak.main([*argv, "--out", str(tmp_path / "runs"), "--keep", "--json", str(report)])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert f"soak: {RUNS} runs, {RUNS} clean, 0 failed" in out, out
    runs = json.loads(report.read_text())
    assert [r["run"] for r in runs] == list(range(RUNS))
    assert {r["kind"] for r in runs} == ({"up", "hosts"} if hosts else {"up"})
    for r in runs:
        assert r["clean"] and r["problems"] == [], r
        rec = read_record(r["record"])
        assert rec.complete and rec.summary is not None and rec.summary.world_k is not None, r
        assert [s.k for s in rec.steps] == list(range(rec.summary.world_k + 1)), r
        assert rec.summary.missing_steps is None, r
        log = Path(r["world_log"]).read_text(encoding="utf-8", errors="replace")
        assert "done after step" in log and not soak.HANG.search(log), r
        left = [int(p) for p, st in r["pids"].items() if not is_gone(int(p), st)]
        assert r["pids"] and left == [], (r["run"], left)
    assert all(runs[n]["rejoined"] for n in sure), [runs[n] for n in sure]
