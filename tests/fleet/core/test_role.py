"""The role frame's hang report: a real process, its real stderr."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from fleet.core.role import HangReport

DEADLINE_S = 60.0


def child(body: str) -> subprocess.CompletedProcess[str]:
    code = "import time\nfrom fleet.core.role import HangReport\n" + textwrap.dedent(body)
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=DEADLINE_S
    )


def test_a_loop_that_stops_moving_gets_every_threads_stack_on_stderr() -> None:
    # the child's loop kicks once, then hangs in a function of its own for longer than the
    # limit: the report names that function, and the process goes on to exit 0
    p = child(
        """
        def stuck_in_here():
            time.sleep(1.5)

        with HangReport(0.3) as hang:
            hang.kick()
            stuck_in_here()
        print("went on")
        """
    )
    assert p.returncode == 0, p.stderr
    assert "went on" in p.stdout
    assert "Timeout" in p.stderr and "stuck_in_here" in p.stderr, p.stderr


def test_a_cancelled_report_stays_silent() -> None:
    p = child(
        """
        hang = HangReport(0.3)
        hang.kick()
        hang.cancel()
        time.sleep(1.0)
        """
    )
    assert p.returncode == 0 and "Timeout" not in p.stderr, p.stderr


def test_a_limit_that_is_not_positive_is_refused() -> None:
    with pytest.raises(ValueError, match="limit"):
        HangReport(0.0)
