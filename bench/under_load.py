"""Run tests (by default the system tests) with CPU hogs beside them, as a loaded CI machine.

    python -m bench.under_load [--hogs 2] [PYTEST ARGS ...]

It starts ``--hogs`` busy-loop processes (one per core of the 2-core CI machine by default),
runs pytest with the remaining arguments (default ``tests/system -q``), and always stops the
hogs it started, by pid, before it exits with pytest's exit code (on SIGTERM or Ctrl-C too,
ending its pytest first). ``.ci/run`` runs it as a
second pass over the system tests, after the README's test command.
"""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys
from types import FrameType

from bench.common import end_by_pid, spawn

HOG = "while True: pass"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hogs", type=int, default=2, help="busy-loop processes (default 2)")
    args, rest = p.parse_known_args()
    if args.hogs < 0:
        p.error(f"--hogs: expected a number >= 0, got {args.hogs}")

    def on_term(signum: int, frame: FrameType | None) -> None:
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, on_term)  # so that the hogs are stopped on SIGTERM too
    hogs = [spawn([sys.executable, "-c", HOG]) for _ in range(args.hogs)]
    print(f"under_load: {len(hogs)} CPU hogs, pids {[h.pid for h in hogs]}", flush=True)
    tests: subprocess.Popen[bytes] | None = None
    try:
        cmd = [sys.executable, "-m", "pytest", *(rest or ["tests/system", "-q"])]
        tests = subprocess.Popen(cmd)
        return tests.wait()
    finally:
        if tests is not None and tests.poll() is None:  # stopped early: pytest goes too
            end_by_pid([tests.pid])
            tests.wait()
        end_by_pid([h.pid for h in hogs])
        for h in hogs:
            h.wait()
        print("under_load: hogs stopped", flush=True)


if __name__ == "__main__":
    sys.exit(main())
