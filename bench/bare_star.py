"""A bare Zenoh lockstep star: the floor that ``fleet up`` (wire v2) is compared against.

    python -m bench.bare_star hub   --n N --steps S --listen tcp/127.0.0.1:PORT [--hears all|paper]
    python -m bench.bare_star agent --id I --n N --connect tcp/127.0.0.1:PORT
    python -m bench.bare_star sup   --n N --steps S --connect tcp/127.0.0.1:PORT [--out FILE]

Started by ``bench.scale`` (each role its own OS process, never forked after
``zenoh.open``). The same process layout and message pattern as ``fleet up`` now, with none of
its work (no model, no controller, no monitor, no MCAP):

* ``hub`` plays the world: a Zenoh *router* listening on 127.0.0.1 (multicast scouting off).
  Each step k it puts ONE msgpack ``obs`` map on ``bare/<rid>/agent/<i>/obs`` per agent,
  shaped and sized like fleet's ``Obs`` (pose + a ``[id, x, y, age]`` list per neighbour the
  agent hears), waits for all N ``cmd`` answers (callback subscriber that only enqueues, a
  deadline), then puts one ``world/state`` map sized like fleet's ``State`` (poses, commands,
  heard lists, link flags). ``BLOCK`` congestion control everywhere.
* ``agent`` is a *client*: subscribes to its own obs key, answers each step with one ``cmd``
  map sized like fleet's ``Cmd``; it leaves on an ``end`` message.
* ``sup`` is a *client* "supervisor": subscribes to ``bare/<rid>/**`` and, with ``--out``,
  appends every payload (4-byte length, key index, bytes) to a buffered file: a minimal record,
  no decoding except the state's step number. Once it has the last state it puts an ``ack``
  (the end handshake: the hub waits for it, with a deadline, before it closes).

Readiness: every agent and the supervisor declare a liveliness token after their subscribers;
the hub waits for all N + 1 (deadline). ``--hears all``: every agent hears every other one;
``paper``: agent i hears every j < i (the paper's lists). The hub prints one JSON line:
``{"steps": S, "wall_s": W, "first_step_ns": T, "ready_s": R}`` (wall clock of step 0; R from
the hub's own start). SIGTERM raises SystemExit so that every session is closed.
"""

from __future__ import annotations

import argparse
import json
import queue
import struct
import sys
import time
from collections.abc import Callable
from typing import Any

import msgpack
import zenoh

from bench.common import await_answers, await_tokens, bare_config, exit_on_sigterm

READY_TIMEOUT_S = 60.0
STEP_TIMEOUT_S = 10.0
END_TIMEOUT_S = 10.0
#: a client's connection attempt (ms)
CONNECT_TIMEOUT_MS = 30000
ONE_CMD = [0.1234567, -0.5678912, 1.2345678, 0.0123456, 1]

packb: Callable[[Any], bytes] = msgpack.Packer(use_bin_type=True, autoreset=True).pack
unpackb = msgpack.unpackb
BLOCK = zenoh.CongestionControl.BLOCK


def hears(i: int, n: int, kind: str) -> list[int]:
    if kind == "paper":
        return list(range(1, i))
    return [j for j in range(1, n + 1) if j != i]


def client(connect: str) -> Any:
    return bare_config("client", [], [connect], CONNECT_TIMEOUT_MS)


def step_of(data: bytes) -> int:
    return int(unpackb(data)["k"])


class Hub:
    """The hub's session (a router): an obs publisher per agent, the state's, the commands
    and the tokens and the supervisor's ack it takes; the obs and state payloads' fixed parts."""

    def __init__(self, s: Any, a: argparse.Namespace) -> None:
        root = f"bare/{a.rid}"
        self.root = root
        self.ids = ids = list(range(1, a.n + 1))
        self.cmds: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self.events: queue.SimpleQueue[tuple[str, str]] = queue.SimpleQueue()
        self.obs = {
            i: s.declare_publisher(f"{root}/agent/{i}/obs", congestion_control=BLOCK) for i in ids
        }
        self.state = s.declare_publisher(f"{root}/world/state", congestion_control=BLOCK)
        s.declare_subscriber(
            f"{root}/agent/*/cmd", lambda smp: self.cmds.put(smp.payload.to_bytes())
        )
        s.declare_subscriber(f"{root}/sup/ack", lambda smp: self.events.put(("ack", "")))
        s.liveliness().declare_subscriber(
            f"{root}/alive/**",
            lambda smp: self.events.put((str(smp.kind), str(smp.key_expr))),
            history=True,
        )
        self.nb = {i: hears(i, a.n, a.hears) for i in ids}
        self.links = [True] * sum(len(v) for v in self.nb.values())
        self.heard = [self.nb[i] for i in ids]
        self.xs = [-3.1234567 + 0.01 * i for i in ids]

    def step(self, k: int) -> bool:
        """One step: an obs to every agent, every command in, the state out; False if the
        commands did not all come in time."""
        t = k * 0.01
        xs = self.xs
        for i in self.ids:
            self.obs[i].put(
                packb(
                    {
                        "ty": "obs",
                        "v": 2,
                        "k": k,
                        "t": t,
                        "x": xs[i - 1],
                        "y": 1.2345678,
                        "theta": 0.5123456,
                        "nbrs": [[j, xs[j - 1], 1.2345678, 0.0] for j in self.nb[i]],
                    }
                )
            )
        n = len(self.ids)
        got = await_answers(self.cmds, n, k, step_of, STEP_TIMEOUT_S)
        if got < n:
            print(f"hub: step {k}: {got}/{n} commands", file=sys.stderr)
            return False
        self.state.put(
            packb(
                {
                    "ty": "state",
                    "v": 2,
                    "k": k,
                    "t": t,
                    "x": xs,
                    "y": xs,
                    "theta": xs,
                    "cmd": [ONE_CMD] * n,
                    "heard": self.heard,
                    "links": self.links,
                    "stopped": [],
                    "rtf": None,
                    "late": None,
                    "dead": [],
                }
            )
        )
        return True

    def await_ack(self) -> bool:
        """The supervisor's ack of the last state, within END_TIMEOUT_S."""
        deadline = time.monotonic() + END_TIMEOUT_S
        while True:
            try:
                kind, _ = self.events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                return False
            if kind == "ack":
                return True


def run_hub(a: argparse.Namespace) -> int:
    t_start = time.monotonic()
    with zenoh.open(bare_config("router", [a.listen], [])) as s:
        hub = Hub(s, a)
        want = {f"{hub.root}/alive/agent/{i}" for i in hub.ids} | {f"{hub.root}/alive/sup"}
        missing = await_tokens(hub.events, want, READY_TIMEOUT_S)
        if missing:
            print(
                f"hub: not ready after {READY_TIMEOUT_S:g} s: {len(missing)} missing",
                file=sys.stderr,
            )
            return 2
        print("hub: all ready", file=sys.stderr, flush=True)
        first_ns = time.time_ns()
        ready_s = time.monotonic() - t_start
        t0 = time.monotonic()
        k = -1
        for k in range(a.steps):
            if not hub.step(k):
                return 3
        wall = time.monotonic() - t0
        end = packb({"ty": "end", "v": 2, "k": k, "reason": "horizon"})
        for i in hub.ids:
            hub.obs[i].put(end)
        print(f"hub: done after step {k}, {wall:.3f} s wall", file=sys.stderr, flush=True)
        acked = hub.await_ack()
        result = {"steps": a.steps, "wall_s": wall, "first_step_ns": first_ns, "ready_s": ready_s}
        print(json.dumps({**result, "acked": acked}), flush=True)
    return 0 if acked else 3


def run_agent(a: argparse.Namespace) -> int:
    root = f"bare/{a.rid}"
    i = a.id
    q: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    with zenoh.open(client(a.connect)) as s:
        pub = s.declare_publisher(f"{root}/agent/{i}/cmd", congestion_control=BLOCK)
        s.declare_subscriber(f"{root}/agent/{i}/obs", lambda smp: q.put(smp.payload.to_bytes()))
        token = s.liveliness().declare_token(f"{root}/alive/agent/{i}")
        try:
            while True:
                try:
                    m = unpackb(q.get(timeout=READY_TIMEOUT_S + STEP_TIMEOUT_S))
                except queue.Empty:
                    print(f"agent {i}: nothing from the hub", file=sys.stderr)
                    return 2
                if m["ty"] == "end":
                    return 0
                nbrs = [n[0] for n in m["nbrs"]]
                pub.put(
                    packb(
                        {
                            "ty": "cmd",
                            "v": 2,
                            "k": m["k"],
                            "id": i,
                            "cmd": ONE_CMD,
                            "heard": nbrs,
                        }
                    )
                )
        finally:
            token.undeclare()  # type: ignore[no-untyped-call]


def run_sup(a: argparse.Namespace) -> int:
    root = f"bare/{a.rid}"
    q: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    state_key = f"{root}/world/state"
    last = a.steps - 1
    keys: dict[str, int] = {}
    out = open(a.out, "wb", buffering=1 << 20) if a.out else None  # noqa: SIM115
    n_msgs = 0
    try:
        with zenoh.open(client(a.connect)) as s:
            pub_ack = s.declare_publisher(f"{root}/sup/ack", congestion_control=BLOCK)
            s.declare_subscriber(
                f"{root}/**", lambda smp: q.put((str(smp.key_expr), smp.payload.to_bytes()))
            )
            token = s.liveliness().declare_token(f"{root}/alive/sup")
            try:
                while True:
                    try:
                        key, data = q.get(timeout=READY_TIMEOUT_S + STEP_TIMEOUT_S)
                    except queue.Empty:
                        print("sup: nothing from the hub", file=sys.stderr)
                        return 2
                    n_msgs += 1
                    if out is not None:
                        kid = keys.setdefault(key, len(keys))
                        out.write(struct.pack("<IH", len(data), kid))
                        out.write(data)
                    if key == state_key and unpackb(data)["k"] >= last:
                        pub_ack.put(b"ack")
                        print(f"sup: {n_msgs} messages, last state {last}", file=sys.stderr)
                        return 0
            finally:
                token.undeclare()  # type: ignore[no-untyped-call]
    finally:
        if out is not None:
            out.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("role", choices=["hub", "agent", "sup"])
    p.add_argument("--n", type=int, default=4)
    p.add_argument("--id", type=int, default=1)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--hears", choices=["all", "paper"], default="all")
    p.add_argument("--listen", default="tcp/127.0.0.1:7447")
    p.add_argument("--connect", default="tcp/127.0.0.1:7447")
    p.add_argument("--rid", default="bench")
    p.add_argument("--out", default="", help="sup: append every payload to this file")
    a = p.parse_args(argv)
    exit_on_sigterm()
    role = {"hub": run_hub, "agent": run_agent, "sup": run_sup}[a.role]
    try:
        return role(a)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
