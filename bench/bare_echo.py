"""A bare Zenoh lockstep round trip, the floor that ``fleet up`` is compared against.

    python -m bench.bare_echo pub  --n 4 --steps 3000 --listen tcp/127.0.0.1:PORT [--minimal]
    python -m bench.bare_echo echo --id I --n 4 --connect tcp/127.0.0.1:PORT [--minimal]

Started by ``bench.up_speed``: one ``pub`` process and N ``echo`` processes, each its own OS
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
import sys
import time
from collections.abc import Callable
from typing import Any

import msgpack
import zenoh

from bench.common import await_answers, await_tokens, bare_config, exit_on_sigterm

READY_TIMEOUT_S = 30.0
STEP_TIMEOUT_S = 5.0
FOUR = [0.1, 0.2, 0.3, 0.4]

packb: Callable[[Any], bytes] = msgpack.Packer(use_bin_type=True, autoreset=True).pack


def hears(i: int) -> list[int]:
    """The paper's hearing lists generalised: agent i hears every j < i (1 hears nobody)."""
    return list(range(1, i))


def step_of(data: bytes) -> int:
    return int(msgpack.unpackb(data)["k"])


def pos_msg(k: int, t: float, j: int) -> bytes:
    return packb({"ty": "pos", "k": k, "t": t, "id": j, "x": -3.1234567, "y": 1.2345678, "v": 1})


def pose_msg(k: int, t: float, nbrs: list[int]) -> bytes:
    return packb({"ty": "pose", "k": k, "t": t, "x": -3.1, "y": 1.2, "th": 0.5, "n": nbrs, "v": 1})


def state_msg(k: int, t: float, heard: list[list[int]]) -> bytes:
    return packb(
        {
            "ty": "state",
            "k": k,
            "t": t,
            "x": FOUR,
            "y": FOUR,
            "th": FOUR,
            "u": FOUR,
            "w": FOUR,
            "V": FOUR,
            "phi": FOUR,
            "st": [0] * 4,
            "h": heard,
            "stop": [],
            "dead": [],
            "rtf": 6.0,
            "late": 0,
            "v": 1,
        }
    )


class Pub:
    """The publisher's session: a pose publisher per agent, a position publisher per link
    (none with ``--minimal``), the state's, and the answers and tokens it takes."""

    def __init__(self, s: Any, a: argparse.Namespace) -> None:
        root = f"bare/{a.rid}"
        block = zenoh.CongestionControl.BLOCK
        self.a = a
        self.root = root
        self.ids = list(range(1, a.n + 1))
        self.answers: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self.alive: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        self.pose = {
            i: s.declare_publisher(f"{root}/agent/{i}/pose", congestion_control=block)
            for i in self.ids
        }
        self.pos = {
            (i, j): s.declare_publisher(f"{root}/agent/{i}/from/{j}", congestion_control=block)
            for i in self.ids
            for j in ([] if a.minimal else hears(i))
        }
        self.state = s.declare_publisher(f"{root}/world/state", congestion_control=block)
        s.declare_subscriber(
            f"{root}/agent/*/cmd", lambda smp: self.answers.put(bytes(smp.payload.to_bytes()))
        )
        s.liveliness().declare_subscriber(
            f"{root}/alive/**",
            lambda smp: self.alive.put((str(smp.kind), str(smp.key_expr))),
            history=True,
        )

    def step(self, k: int, heard: list[list[int]]) -> int | None:
        """One step: every position and pose out, every answer in, the state out; the
        messages it counted, or None if the answers did not all come in time."""
        a, t, msgs = self.a, k * 0.01, 0
        for i in self.ids:
            if not a.minimal:
                for j in hears(i):
                    self.pos[(i, j)].put(pos_msg(k, t, j))
                    msgs += 1
            self.pose[i].put(pose_msg(k, t, [] if a.minimal else hears(i)))
            msgs += 1
        got = await_answers(self.answers, len(self.ids), k, step_of, STEP_TIMEOUT_S)
        msgs += got
        if got < len(self.ids):
            print(
                f"pub: step {k}: {got}/{len(self.ids)} answers in {STEP_TIMEOUT_S} s",
                file=sys.stderr,
            )
            return None
        if not a.minimal:
            self.state.put(state_msg(k, t, heard))
            msgs += 1
        return msgs


def run_pub(a: argparse.Namespace) -> int:
    with zenoh.open(bare_config("peer", [a.listen], [])) as s:
        pub = Pub(s, a)
        # readiness: every echoer's token (declared after its subscribers)
        want = {f"{pub.root}/alive/{i}" for i in pub.ids}
        missing = await_tokens(pub.alive, want, READY_TIMEOUT_S)
        if missing:
            print(f"pub: not ready after {READY_TIMEOUT_S} s: {sorted(missing)}", file=sys.stderr)
            return 2
        heard = [hears(i) for i in pub.ids]
        msgs = 0
        print("pub: all ready", file=sys.stderr, flush=True)
        t0 = time.monotonic()
        for k in range(a.steps):
            n = pub.step(k, heard)
            if n is None:
                return 3
            msgs += n
        wall = time.monotonic() - t0
        print(f"pub: done after step {a.steps - 1}, {wall:.2f} s wall", file=sys.stderr, flush=True)
        end = packb({"ty": "end", "k": -1, "v": 1})
        for i in pub.ids:
            pub.pose[i].put(end)
        print(json.dumps({"steps": a.steps, "wall_s": wall, "messages": msgs}), flush=True)
    return 0


def run_echo(a: argparse.Namespace) -> int:
    root = f"bare/{a.rid}"
    i = a.id
    need = [] if a.minimal else hears(i)
    q: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()

    def on_from(j: int) -> Any:
        return lambda smp: q.put((j, bytes(smp.payload.to_bytes())))

    with zenoh.open(bare_config("peer", ["tcp/127.0.0.1:0"], [a.connect])) as s:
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
            token.undeclare()  # type: ignore[no-untyped-call]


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
    exit_on_sigterm()
    return run_pub(a) if a.role == "pub" else run_echo(a)


if __name__ == "__main__":
    sys.exit(main())
