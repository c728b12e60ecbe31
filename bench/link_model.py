"""The cost of the emulated radio's link model, per message, next to the perfect radio's.

    python -m bench.link_model [--reps 9] [--agents 20 50] [--messages 50000] [--no-zenoh]

A message is one position of agent j sent to agent i in one step (one allowed link in range:
world/radio.py). For each fleet (configs/paper.toml, N = 4 with 6 links; and fleets made by
``fleet gen`` with ``hears = "all"``, e.g. N = 20 with 361 links and N = 50 with 2401, the
leader hearing nobody), it times ``WorldModel.sense()`` over many steps and divides by the
messages sent, for:

* the perfect radio: no ``[links]`` and no faults, ``WorldModel._perfect``'s fast path;
* the link model (``Radio.transmit``) with loss only, with latency + jitter (the values of
  configs/lossy.toml), with Gilbert-Elliott bursts, with distance loss, and all together;
* the medium (world/medium.py: line of sight past the generated fleets' 3 obstacles, the
  paper's one; log-distance path loss with shadowing; duplicates) alone, the air
  (world/air.py: 54 Mbit/s radios with CSMA, and bit errors) alone, and both with every link
  model above ("every model").

The agents stand still (the model's work per message does not depend on where they are), and
the step counter moves on, so delayed messages arrive and the bursts' states run on. And, as a
yardstick, what the world does anyway with each step's messages: one msgpack-encoded ``Obs``
per agent (``encode(Obs(...))``, as world/node.py does), and one Zenoh ``put`` of it on a
declared publisher (``BLOCK`` congestion control) of a local peer session (listening on
tcp/127.0.0.1, multicast scouting off): first with nobody subscribed (the floor of a put: no
bytes on a wire), then with a subscriber in another process (a peer connected over TCP,
taking the samples into a ring in Zenoh's own threads; its CPU is not counted), each divided
by the messages of that step.

Each variant runs ``--reps`` blocks of about ``--messages`` messages, interleaved with the
others so drift hits all alike; the table gives the median block, by CPU time of the process
(``--clock cpu``, the default: other load on the machine changes it least) or by wall clock,
with the other clock's median beside it. Python's cyclic garbage collector runs as in the
world (it costs the delayed messages, held in flight, most); ``--no-gc`` turns it off.
"+ns" is the link model's extra cost over the perfect radio, per message, also as a ratio to
the encode's and the put's cost per message (the put with a subscriber, when it ran). It only
prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import gc
import math
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from typing import Any

from bench.common import (
    PAPER,
    ROOT,
    Timing,
    add_clock_option,
    machine,
    run_interleaved,
    tcp_endpoint,
    wait_all,
)
from fleet.core.config import Scenario, parse_scenario
from fleet.core.wire import Keys, Obs, encode
from fleet.gen import generate, parse_spec
from world.model import WorldModel

LOSSY = ROOT / "configs" / "lossy.toml"
#: ns per message
NS = 1e9

#: the bursts and the distance loss (no config file has them): one message in ten lost in
#: bursts of 5 on average; up to 30 % lost at the edge of the range, from a quarter of it
BURSTS = {"burst_loss": 0.1, "burst_length": 5.0}
DISTANCE = {"edge_loss": 0.3, "edge_start": 0.25}
SUBSCRIBER_TIMEOUT_S = 15.0
#: the medium (world/medium.py), all of it: line of sight past the fleet's 3 obstacles,
#: log-distance path loss with shadowing, duplicates
MEDIUM: dict[str, Any] = {
    "line_of_sight": "block",
    "pathloss": "log_distance",
    "shadowing_db": 4.0,
    "duplicate": 0.1,
}
OBSTACLES = 3


#: the air (world/air.py): SubT's 54 Mbit/s radios, listening first, and bit errors
AIR: dict[str, Any] = {"bitrate": 54e6, "mac": "csma", "ber": 1e-5}


def variants() -> dict[str, dict[str, Any]]:
    """Each variant's ``[links]`` table; loss, latency and jitter are configs/lossy.toml's."""
    lossy = tomllib.loads(LOSSY.read_text(encoding="utf-8"))["links"]
    loss = {"loss": float(lossy["loss"])}
    delay = {"latency": float(lossy["latency"]), "jitter": float(lossy["jitter"])}
    return {
        "perfect radio": {},
        "loss": loss,
        "latency+jitter": delay,
        "bursts": dict(BURSTS),
        "distance": dict(DISTANCE),
        "all together": {**loss, **delay, **BURSTS, **DISTANCE},
        "medium": dict(MEDIUM),
        "air": dict(AIR),
        "every model": {**loss, **delay, **BURSTS, **DISTANCE, **MEDIUM, **AIR},
    }


def fleet_doc(n: int | None) -> dict[str, Any]:
    """The paper's scenario (``n`` None) or a generated ``hears = "all"`` fleet of ``n``."""
    if n is None:
        return tomllib.loads(PAPER.read_text(encoding="utf-8"))
    return generate(parse_spec({"agents": n, "hears": "all", "obstacles": OBSTACLES}))


def scenario(doc: dict[str, Any], links: dict[str, Any]) -> Scenario:
    data = {k: v for k, v in doc.items() if k != "links"}
    if links:
        data["links"] = links
    return parse_scenario(data, source="<bench>")


def describe(links: dict[str, Any]) -> str:
    return (
        ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}" for k, v in links.items())
        or "no [links]"
    )


class SenseCase:
    """One fleet with one ``[links]``: a world whose sense() is timed, a block at a time."""

    def __init__(self, sc: Scenario, messages: int) -> None:
        self.model = WorldModel(sc)
        self.counts = self.model.radio.counts()
        per_step = len(sc.hearing_pairs())
        self.steps = max(1, math.ceil(messages / max(1, per_step)))
        self.block(max(50, self.steps // 10))  # warm-up: fill the delay pipeline, the caches

    def sent(self) -> int:
        return sum(c.sent for c in self.counts)

    def lost(self) -> float:
        sent = self.sent()
        return sum(c.lost for c in self.counts) / sent if sent else 0.0

    def block(self, steps: int | None = None) -> int:
        m = self.model
        sense = m.sense
        before = self.sent()
        for _ in range(self.steps if steps is None else steps):
            sense()
            m.step += 1
        return self.sent() - before


def observations(sc: Scenario) -> tuple[list[Obs], int]:
    """One step's observations as the world makes them (perfect radio), and its messages."""
    m = WorldModel(sc)
    _, got = m.sense()
    out = []
    for i, p in zip(m.ids, m.poses, strict=True):
        out.append(Obs(k=m.step, t=m.t, x=p[0], y=p[1], theta=p[2], nbrs=got[i]))
    return out, sum(len(v) for v in got.values())


class EncodeCase:
    """Encode one step's observations, as world/node.py does (the Obs built, then encoded)."""

    def __init__(self, obs: list[Obs], per_step: int, messages: int) -> None:
        self.rows = [(o.k, o.t, o.x, o.y, o.theta, o.nbrs) for o in obs]
        self.per_step = per_step
        self.steps = max(1, math.ceil(messages / max(1, per_step)))
        self.block(10)

    def block(self, steps: int | None = None) -> int:
        rows = self.rows
        n = self.steps if steps is None else steps
        for _ in range(n):
            for k, t, x, y, th, nbrs in rows:
                encode(Obs(k=k, t=t, x=x, y=y, theta=th, nbrs=nbrs))
        return n * self.per_step


class PutCase:
    """Put one step's encoded observations, one per agent on its own declared publisher."""

    def __init__(self, session: Any, payloads: list[bytes], per_step: int, messages: int) -> None:
        import zenoh

        keys = self.keys = Keys("bench-link-model")
        block = zenoh.CongestionControl.BLOCK
        self.pubs = [
            (session.declare_publisher(keys.obs(n + 1), congestion_control=block), data)
            for n, data in enumerate(payloads)
        ]
        self.per_step = per_step
        self.steps = max(1, math.ceil(messages / max(1, per_step)))
        self.block(10)

    def block(self, steps: int | None = None) -> int:
        n = self.steps if steps is None else steps
        pubs = self.pubs
        for _ in range(n):
            for pub, data in pubs:
                pub.put(data)
        return n * self.per_step

    def close(self) -> None:
        for pub, _ in self.pubs:
            pub.undeclare()


def open_local_session() -> tuple[Any, str]:
    """A peer session as fleet opens one (multicast scouting off), and its endpoint."""
    from fleet.net.session import ZenohOptions, open_session

    endpoint = tcp_endpoint()
    return open_session(ZenohOptions(listen=(endpoint,), mode="peer")), endpoint


#: the subscriber process: a peer that connects to the bench's session and takes every
#: observation into a ring of one, in Zenoh's own threads (no Python per sample), until its
#: stdin closes
SUBSCRIBER = """
import sys, zenoh
from fleet.net.session import ZenohOptions, open_session
opts = ZenohOptions(connect=(sys.argv[1],), listen=("tcp/127.0.0.1:0",), mode="peer")
with open_session(opts) as s:
    sub = s.declare_subscriber(sys.argv[2], zenoh.handlers.RingChannel(1))
    print("ready", flush=True)
    sys.stdin.read()
"""


def start_subscriber(endpoint: str, key: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", SUBSCRIBER, endpoint, key],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def stop_subscriber(proc: subprocess.Popen[str]) -> None:
    """Close its stdin (it closes its session and exits); end it, by pid, if it does not."""
    if proc.stdin is not None:
        proc.stdin.close()
    wait_all([proc], 10.0)
    if proc.stdout is not None:
        proc.stdout.close()


def wait_matched(case: PutCase, proc: subprocess.Popen[str], timeout: float) -> bool:
    """Has every publisher a subscriber (the other process's), within ``timeout`` s?"""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if all(pub.matching_status.matching for pub, _ in case.pubs):
            return True
        time.sleep(0.02)
    return False


@dataclass
class Yardsticks:
    encode: Timing
    put: Timing | None  # nobody subscribed
    put_sub: Timing | None  # a subscriber in another process
    observations: int
    messages: int  # a step
    note: str = ""


def yardsticks(sc: Scenario, args: argparse.Namespace) -> Yardsticks:
    """Encode, and put, per message; and the step's observations and messages."""
    obs, per_step = observations(sc)
    reps, messages = args.reps, args.messages
    enc = run_interleaved({"encode": EncodeCase(obs, per_step, messages).block}, reps, NS)["encode"]
    out = Yardsticks(enc, None, None, len(obs), per_step)
    if not args.zenoh:
        return out
    session, endpoint = open_local_session()
    try:
        case = PutCase(session, [encode(o) for o in obs], per_step, messages)
        try:
            out.put = run_interleaved({"put": case.block}, reps, NS)["put"]
            if args.subscriber:
                proc = start_subscriber(endpoint, f"{case.keys.root}/**")
                try:
                    if wait_matched(case, proc, SUBSCRIBER_TIMEOUT_S):
                        case.block(10)
                        out.put_sub = run_interleaved({"put": case.block}, reps, NS)["put"]
                    else:
                        out.note = f"no subscriber matched within {SUBSCRIBER_TIMEOUT_S:g} s"
                finally:
                    stop_subscriber(proc)
        finally:
            case.close()
    finally:
        session.close()
    return out


def report(label: str, n: int | None, args: argparse.Namespace) -> None:
    doc = fleet_doc(n)
    vs = variants()
    cases = {name: SenseCase(scenario(doc, links), args.messages) for name, links in vs.items()}
    sense = run_interleaved({name: c.block for name, c in cases.items()}, args.reps, NS)
    base = scenario(doc, {})
    ys = yardsticks(base, args)
    clock, other = args.clock, "wall" if args.clock == "cpu" else "cpu"
    steps = cases["perfect radio"].steps
    print()
    print(
        f"{label}: {len(base.agents)} agents, {ys.messages} messages a step, {ys.observations} "
        f"observations a step; {args.reps} blocks of {steps} steps each; per message, median, "
        f"by {clock} time (and by {other}):"
    )
    print(
        f"  {'':<30}{'us/msg':>8}{'ns/msg':>8}{other + ' ns':>9}{'lost':>6}{'x perfect':>10}"
        f"{'+ns/msg':>9}{'+ / encode':>11}{'+ / put':>9}"
    )
    p = sense["perfect radio"].by(clock)
    e = ys.encode.by(clock)
    put = ys.put_sub or ys.put
    u = put.by(clock) if put is not None else math.nan
    for name, r in sense.items():
        v = r.by(clock)
        extra = v - p
        lost = f"{100 * cases[name].lost():>5.0f}%"
        cols = f"{v / 1000:>8.3f}{v:>8.0f}{r.by(other):>9.0f}{lost}{v / p:>10.2f}"
        if name == "perfect radio":
            print(f"  {name:<30}{cols}")
            continue
        rp = f"{extra / u:>9.2f}" if put is not None else f"{'-':>9}"
        print(f"  {name:<30}{cols}{extra:>9.0f}{extra / e:>11.2f}{rp}")
    rows = [("encode Obs (yardstick)", ys.encode), ("put, nobody subscribed", ys.put)]
    rows.append(("put, subscriber process", ys.put_sub))
    for name, y in rows:
        if y is not None:
            v = y.by(clock)
            print(f"  {name:<30}{v / 1000:>8.3f}{v:>8.0f}{y.by(other):>9.0f}{'':>6}{v / p:>10.2f}")
    if not args.zenoh:
        print("  put: skipped (--no-zenoh)")
    elif ys.note:
        print(f"  put, subscriber process: skipped ({ys.note})")
    per = ys.messages / ys.observations
    line = f"  per observation ({per:.1f} messages on average): encode {e * per / 1000:.2f} us"
    for name, y in rows[1:]:
        if y is not None:
            line += f", {name} {y.by(clock) * per / 1000:.2f} us"
    print(line)
    if put is not None:
        which = "with a subscriber process" if ys.put_sub is not None else "nobody subscribed"
        print(f"  ('+ / put': the put {which})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--reps", type=int, default=9, help="timed blocks of each variant (default 9)")
    ap.add_argument(
        "--agents",
        type=int,
        nargs="*",
        default=[20, 50],
        help='sizes of the generated hears="all" fleets (default 20 50; none: the paper only)',
    )
    ap.add_argument(
        "--paper",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the paper's fleet, N = 4 (default on)",
    )
    ap.add_argument(
        "--messages",
        type=int,
        default=50_000,
        help="messages in a timed block, about (default 50000)",
    )
    add_clock_option(ap)
    ap.add_argument(
        "--gc",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="Python's cyclic garbage collector on, as in the world (default on)",
    )
    ap.add_argument(
        "--zenoh",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="time a Zenoh put too, on a local peer session (default on)",
    )
    ap.add_argument(
        "--subscriber",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="and again with a subscriber in another process (default on)",
    )
    args = ap.parse_args(argv)
    if args.reps < 1 or args.messages < 1:
        ap.error("--reps and --messages: expected numbers >= 1")
    if any(n < 2 for n in args.agents):
        ap.error("--agents: expected sizes >= 2")
    t0 = time.perf_counter()
    if not args.gc:
        gc.disable()  # nothing in the timed loops makes cycles: reference counts free it all
    print(machine("msgspec") + ("" if args.gc else "; gc off (--no-gc)"))
    print(
        "(a message: one position of agent j sent to agent i in one step; the link model's "
        "extra cost is '+ns/msg', over the perfect radio's)"
    )
    for name, links in variants().items():
        print(f"  {name}: {describe(links)}")
    fleets: list[tuple[str, int | None]] = [("paper.toml", None)] if args.paper else []
    fleets += [(f'generated hears="all" N={n}', n) for n in args.agents]
    for label, n in fleets:
        report(label, n, args)
    print()
    print(f"({time.perf_counter() - t0:.1f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
