"""bench/under_load.py stops the hogs it started, and its pytest, when it is itself stopped."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from syshelp import wait_for

from bench.common import ROOT, alive

#: a test that says it started (a file), then waits to be stopped
WAITING_TEST = """
import pathlib, time
def test_waits():
    pathlib.Path({mark!r}).write_text("started")
    time.sleep(120)
    assert False, "never stopped"
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stopped_run_stops_its_hogs_and_its_tests(tmp_path: Path, sig: signal.Signals) -> None:
    mark = tmp_path / "started"
    test = tmp_path / "test_waiting.py"
    test.write_text(WAITING_TEST.format(mark=str(mark)), encoding="utf-8")
    argv = [sys.executable, "-m", "bench.under_load", "--hogs", "1", str(test), "-q", "-p"]
    argv += ["no:cacheprovider", "--rootdir", str(tmp_path)]
    p = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None
        first = p.stdout.readline()
        m = re.match(r"under_load: 1 CPU hogs, pids \[(\d+)\]", first)
        assert m, first
        hog = int(m[1])
        wait_for("the waiting test", mark.exists, 60.0)
        assert alive(hog)
        p.send_signal(sig)
        rc = p.wait(timeout=60)
        rest = p.stdout.read()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert rc != 0, rest
    assert "under_load: hogs stopped" in rest, rest
    assert not alive(hog), f"hog {hog} was left running"
