"""A bare Zenoh lockstep round trip, the floor that ``fleet up`` is compared against.

    python bench/bare_echo.py pub  --n 4 --steps 3000 --listen tcp/127.0.0.1:PORT [--minimal]
    python bench/bare_echo.py echo --id I --n 4 --connect tcp/127.0.0.1:PORT [--minimal]

Started by ``bench/up_speed.py``: one ``pub`` process and N ``echo`` processes, each its own OS
process (never forked after ``zenoh.open``). The topology is fleet's: a peer mesh on 127.0.0.1,
the publisher listening on a known port, every echoer listening on ``tcp/127.0.0.1:0`` and
connecting to it; multicast scouting off; ``BLOCK`` congestion control; callback subscribers
that only enqueue.

Per step, the same pattern as the fleet world ("same", the default): for each agent i, one
message on ``bare/<rid>/agent/<i>/from/<j>`` per neighbour j it hears (j < i, as in the paper),
then one on ``bare/<rid>/agent/<i>/pose``; each echoer waits for its step's pose and positions
and answers once on ``bare/<rid>/agent/<i>/cmd``; the publisher waits for all N answers, then
puts a ``world/state``-sized message (nobody subscribes to it, as in fleet without the
supervisor). Payloads are msgpack maps shaped like fleet's (53, 68, 75 and ~360 bytes).
``--minimal``: only the pose out and the answer back, one message each way per agent per step.

Readiness: each echoer declares its liveliness token after its subscribers; the publisher waits
for all N tokens (deadline). The end: the publisher puts a pose with ``k = -1``. Every wait has
a deadline; every session is closed. The publisher prints one JSON line:
``{"steps": S, "wall_s": W, "messages": M}``.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import time
from types import FrameType
from typing import Any

import msgpack
import zenoh

READY_TIMEOUT_S = 30.0
STEP_TIMEOUT_S = 5.0
RETRY = {"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}

packb = msgpack.Packer(use_bin_type=True, autoreset=True).pack


def hears(i: int) -> list[int]:
    """The paper's hearing lists generalised: agent i hears every j < i (1 hears nobody)."""
    return list(range(1, i))


def config(listen: list[str], connect: list[str]) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps("peer"))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(connect))
        c.insert_json5("connect/retry", json.dumps(RETRY))
    return c


class Stop(SystemExit):
    pass


def _on_term(signum: int, frame: FrameType | None) -> None:
    raise Stop(128 + signum)


def run_pub(a: argparse.Namespace) -> int:
    root = f"bare/{a.rid}"
    ids = list(range(1, a.n + 1))
    block = zenoh.CongestionControl.BLOCK
    q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    alive: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
    with zenoh.open(config([a.listen], [])) as s:
        pub_pose = {
            i: s.declare_publisher(f"{root}/agent/{i}/pose", congestion_control=block) for i in ids
        }
        pub_from = {
            (i, j): s.declare_publisher(f"{root}/agent/{i}/from/{j}", congestion_control=block)
            for i in ids
            for j in ([] if a.minimal else hears(i))
        }
        pub_state = s.declare_publisher(f"{root}/world/state", congestion_control=block)
        s.declare_subscriber(
            f"{root}/agent/*/cmd", lambda smp: q.put(bytes(smp.payload.to_bytes()))
        )
        s.liveliness().declare_subscriber(
            f"{root}/alive/**",
            lambda smp: alive.put((str(smp.kind), str(smp.key_expr))),
            history=True,
        )
        # readiness: every echoer's token (declared after its subscribers)
        seen: set[str] = set()
        want = {f"{root}/alive/{i}" for i in ids}
        deadline = time.monotonic() + READY_TIMEOUT_S
        while seen != want:
            left = deadline - time.monotonic()
            if left <= 0:
                print(
                    f"pub: not ready after {READY_TIMEOUT_S} s: {sorted(want - seen)}",
                    file=sys.stderr,
                )
                return 2
            try:
                kind, key = alive.get(timeout=left)
            except queue.Empty:
                continue
            if "PUT" in kind:
                seen.add(key)
        four = [0.1, 0.2, 0.3, 0.4]
        state_h = [hears(i) for i in ids]
        msgs = 0
        print("pub: all ready", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        for k in range(a.steps):
            t = k * 0.01
            for i in ids:
                if not a.minimal:
                    for j in hears(i):
                        pub_from[(i, j)].put(
                            packb(
                                {
                                    "ty": "pos",
                                    "k": k,
                                    "t": t,
                                    "id": j,
                                    "x": -3.1234567,
                                    "y": 1.2345678,
                                    "v": 1,
                                }
                            )
                        )
                        msgs += 1
                pub_pose[i].put(
                    packb(
                        {
                            "ty": "pose",
                            "k": k,
                            "t": t,
                            "x": -3.1,
                            "y": 1.2,
                            "th": 0.5,
                            "n": [] if a.minimal else hears(i),
                            "v": 1,
                        }
                    )
                )
                msgs += 1
            got = 0
            deadline = time.monotonic() + STEP_TIMEOUT_S
            while got < len(ids):
                left = deadline - time.monotonic()
                if left <= 0:
                    print(
                        f"pub: step {k}: {got}/{len(ids)} answers in {STEP_TIMEOUT_S} s",
                        file=sys.stderr,
                    )
                    return 3
                try:
                    data = q.get(timeout=left)
                except queue.Empty:
                    continue
                if msgpack.unpackb(data)["k"] == k:
                    got += 1
                    msgs += 1
            if not a.minimal:
                pub_state.put(
                    packb(
                        {
                            "ty": "state",
                            "k": k,
                            "t": t,
                            "x": four,
                            "y": four,
                            "th": four,
                            "u": four,
                            "w": four,
                            "V": four,
                            "phi": four,
                            "st": [0] * 4,
                            "h": state_h,
                            "stop": [],
                            "dead": [],
                            "rtf": 6.0,
                            "late": 0,
                            "v": 1,
                        }
                    )
                )
                msgs += 1
        wall = time.monotonic() - t0
        print(f"pub: done after step {a.steps - 1}, {wall:.2f} s wall", file=sys.stderr, flush=True)
        end = packb({"ty": "end", "k": -1, "v": 1})
        for i in ids:
            pub_pose[i].put(end)
        print(json.dumps({"steps": a.steps, "wall_s": wall, "messages": msgs}), flush=True)
    return 0


def run_echo(a: argparse.Namespace) -> int:
    root = f"bare/{a.rid}"
    i = a.id
    need = [] if a.minimal else hears(i)
    q: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()

    def on_from(j: int) -> Any:
        return lambda smp: q.put((j, bytes(smp.payload.to_bytes())))

    with zenoh.open(config(["tcp/127.0.0.1:0"], [a.connect])) as s:
        pub = s.declare_publisher(
            f"{root}/agent/{i}/cmd", congestion_control=zenoh.CongestionControl.BLOCK
        )
        s.declare_subscriber(
            f"{root}/agent/{i}/pose", lambda smp: q.put((-1, bytes(smp.payload.to_bytes())))
        )
        for j in need:
            s.declare_subscriber(f"{root}/agent/{i}/from/{j}", on_from(j))
        token = s.liveliness().declare_token(f"{root}/alive/{i}")
        pending: dict[int, set[int]] = {}
        pose_k: int | None = None
        idle = READY_TIMEOUT_S + STEP_TIMEOUT_S
        try:
            while True:
                try:
                    src, data = q.get(timeout=idle)
                except queue.Empty:
                    print(f"echo {i}: nothing for {idle} s", file=sys.stderr)
                    return 2
                k = msgpack.unpackb(data)["k"]
                if src == -1:
                    if k < 0:
                        return 0
                    pose_k = k
                else:
                    pending.setdefault(k, set()).add(src)
                if pose_k is not None and all(j in pending.get(pose_k, ()) for j in need):
                    pub.put(
                        packb(
                            {
                                "ty": "cmd",
                                "k": pose_k,
                                "id": i,
                                "u": 0.1234,
                                "w": -0.5678,
                                "V": 1.2345,
                                "phi": 0.01,
                                "st": 1,
                                "h": need,
                                "v": 1,
                            }
                        )
                    )
                    for old in [m for m in pending if m <= pose_k]:
                        del pending[old]
                    pose_k = None
        finally:
            token.undeclare()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("role", choices=["pub", "echo"])
    p.add_argument("--n", type=int, default=4)
    p.add_argument("--id", type=int, default=1)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--listen", default="tcp/127.0.0.1:7447")
    p.add_argument("--connect", default="tcp/127.0.0.1:7447")
    p.add_argument("--rid", default="bench")
    p.add_argument("--minimal", action="store_true")
    a = p.parse_args(argv)
    signal.signal(signal.SIGTERM, _on_term)
    try:
        return run_pub(a) if a.role == "pub" else run_echo(a)
    except Stop as stop:
        return int(stop.code) if isinstance(stop.code, int) else 130


if __name__ == "__main__":
    sys.exit(main())
