"""A fake agent process for the launcher tests (in the spirit of Gymnasium's AsyncVectorEnv
tests, which drive the vector env with workers that hang or crash).

It opens a Zenoh client session connected to the run's endpoint, like a real agent, and then:

  --mode hang                never publishes a command; declares its liveliness token and
                             sleeps until it is killed (SIGTERM's default action)
  --mode crash --after N     declares its token, counts the observations the world sends it and
                             dies (``os._exit``, no cleanup: a crash) with ``--code`` after
                             N poses (N = 0: right after becoming ready)
  --mode crash-before-ready  opens its session and dies with ``--code`` before declaring
                             its token, so the launcher never sees it ready

It never publishes a command in any mode. Usage (as a launcher override):

  python tests/system/fake_agent.py --mode crash --after 5 --id 2 --run-id R \
      --connect tcp/127.0.0.1:PORT
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
import time
from typing import Any

from fleet.core.wire import Keys
from fleet.net.session import ZenohOptions, open_session

#: the longest a crashing fake agent waits for its poses before it gives up (and exits 9)
POSE_WAIT_S = 120.0


def say(msg: str) -> None:
    print(f"[fake agent] {msg}", file=sys.stderr, flush=True)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--mode", choices=["hang", "crash", "crash-before-ready"], required=True)
    p.add_argument("--id", type=int, required=True)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", required=True)
    p.add_argument("--after", type=int, default=0, help="crash after this many poses")
    p.add_argument("--code", type=int, default=7, help="exit code of a crash")
    a = p.parse_args()
    keys = Keys(a.run_id)
    poses: queue.Queue[int] = queue.Queue()

    def on_pose(sample: Any) -> None:
        poses.put(1)  # enqueue only: no zenoh calls, no blocking in a callback

    opts = ZenohOptions(connect=(a.connect,), mode="client", lease_ms=1000)
    s = open_session(opts)
    if a.mode == "crash-before-ready":
        say(f"agent {a.id}: crashing before it is ready (exit {a.code})")
        os._exit(a.code)
    # held for the life of the process: a dropped token is undeclared
    _held = (
        s.declare_subscriber(keys.obs(a.id), on_pose),
        s.liveliness().declare_token(keys.alive_agent(a.id)),
    )
    say(f"agent {a.id}: ready ({a.mode})")
    if a.mode == "crash":
        deadline = time.monotonic() + POSE_WAIT_S
        seen = 0
        while seen < a.after:
            left = deadline - time.monotonic()
            if left <= 0:
                say(f"agent {a.id}: only {seen} of {a.after} poses came; giving up")
                os._exit(9)
            try:
                seen += poses.get(timeout=left)
            except queue.Empty:
                continue
        say(f"agent {a.id}: crashing after {seen} poses (exit {a.code})")
        os._exit(a.code)
    while True:  # hang: alive, subscribed, silent
        time.sleep(3600)


if __name__ == "__main__":
    sys.exit(main())
