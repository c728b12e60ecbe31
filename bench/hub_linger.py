"""How long a Zenoh hub stops receiving when the links of clients that went away are closed
(eclipse-zenoh/zenoh#1101: Zenoh 1.10 closes a TCP link with ``SO_LINGER`` = 10 s, and the
close then blocks the receive thread that makes it while the socket still holds unsent data).

    python -m bench.hub_linger [--cut freeze|netns|both] [--clients 6] [--away 2,6] [--reps 2]
                               [--variants tcp-2,tcp-8,tcp-scaled,ws,unixsock] [--down 12]

A bare hub (a Zenoh router, as the world is) publishes to each client ``--rate`` times a second
and counts each client's answers as they arrive; ``--away`` of the ``--clients`` clients go away
and come back, the others stay. Two ways to go away:

* ``freeze`` (one host, every variant): SIGSTOP for ``--down`` s, the hub flooding the frozen
  ones with ``--flood`` bytes a message (congestion control ``DROP``, so that the flood never
  holds the hub's loop) so that their socket buffers fill; the hub closes their links once
  their lease (1 s) runs out, with data unsent. What ``fleet up`` risks on one host.
* ``netns`` (TCP and WebSocket variants; root and ``ip``): the away clients run on a host of
  their own (network namespaces, bench/netns.py) whose link goes down for ``--down`` s. What a
  multi-host run risks.

The variants: ``tcp-2`` (Zenoh's default 2 receive threads), ``tcp-8`` (8), ``tcp-scaled`` (two
a client and two more: ``world.node.rx_threads``), ``ws`` (Zenoh's WebSocket link, no linger
set) and ``unixsock`` (``unixsock-stream/``, one host only: a Unix socket has no linger).

Per variant and way, the medians (and the worst) over ``--reps`` runs of: the longest time the
hub heard nothing from a client that stayed (``stall``), the longest gap of the hub's own
publishing loop (``loop``), how long after their return the away clients were heard again
(``back``), and the hub's threads and resident memory. Every process is started and ended here,
by pid; every namespace made is deleted.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.common import (
    bare_config,
    bench_module,
    end_by_pid,
    exit_on_sigterm,
    machine,
    proc_stat,
    spawn,
    tcp_endpoint,
)

VARIANTS = ("tcp-2", "tcp-8", "tcp-scaled", "ws", "unixsock")
#: the lease every process announces (ms), fleet's default
LEASE_MS = 1000
#: how long a run goes on before the cut, and after the return
WARM_S = 3.0
AFTER_S = 12.0
PORT = 7447


def rx_threads(clients: int) -> int:
    """``tcp-scaled``: the world's rule (world.node.rx_threads), for this many clients."""
    from world.node import rx_threads as world_rule

    return world_rule(clients)


def _config(mode: str, listen: Sequence[str], connect: Sequence[str]) -> Any:
    c = bare_config(mode, listen, connect, 30000)
    c.insert_json5("transport/link/tx/lease", json.dumps(LEASE_MS))
    return c


def run_hub(a: argparse.Namespace) -> int:
    """The hub: publish to every client, time every answer; at SIGTERM write the times."""
    import zenoh

    times: dict[int, list[float]] = {i: [] for i in range(a.clients)}
    loop: list[float] = []
    longest: list[float] = [-1, 0.0]  # the client of the longest put, and how long (s)
    stop = threading.Event()

    def on_cmd(sample: Any) -> None:
        times[int(str(sample.key_expr).split("/")[1])].append(time.monotonic())

    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    flood = set(range(a.away)) if a.flood else set()
    with zenoh.open(_config("router", [a.listen], [])) as s:
        # BLOCK, as the world's; the flood DROP, so that it fills the frozen clients' sockets
        # without holding the loop (a BLOCK put waits for the lease to close a full link)
        cc = zenoh.CongestionControl
        pubs = [
            s.declare_publisher(
                f"lg/{i}/obs", congestion_control=cc.DROP if i in flood else cc.BLOCK
            )
            for i in times
        ]
        s.declare_subscriber("lg/*/cmd", on_cmd)
        small, big = b"x" * 200, b"x" * max(a.flood, 1)
        period = 1.0 / a.rate
        t_next = time.monotonic()
        while not stop.is_set():
            loop.append(time.monotonic())
            for i, p in enumerate(pubs):
                t0 = time.monotonic()
                p.put(big if i in flood else small)
                took = time.monotonic() - t0
                if took > longest[1]:
                    longest[:] = [i, took]
            t_next += period
            left = t_next - time.monotonic()
            if left > 0:
                stop.wait(left)
            else:
                t_next = time.monotonic()
        Path(a.out).write_text(json.dumps({"times": times, "loop": loop, "put": longest}))
    return 0


def run_client(a: argparse.Namespace) -> int:
    """A client: answer every message of its own with one of its own."""
    import zenoh

    exit_on_sigterm()
    with zenoh.open(_config("client", [], [a.connect])) as s:
        pub = s.declare_publisher(f"lg/{a.id}/cmd")
        s.declare_subscriber(f"lg/{a.id}/obs", lambda _s: pub.put(b"c"))
        token = s.liveliness().declare_token(f"lg/alive/{a.id}")
        try:
            threading.Event().wait()
        finally:
            token.undeclare()  # type: ignore[no-untyped-call]
    return 0


@dataclass(frozen=True)
class Result:
    stall: float  # s: the longest silence of a client that stayed
    loop: float  # s: the longest gap of the hub's publishing loop
    back: float  # s: from the return to the first answer of the slowest away client
    put: float  # s: the longest single put of the hub's loop
    put_to_away: bool  # was it a put to a client that went away?
    threads: int
    rss_mb: float


def _longest_gap(ts: list[float], start: float, end: float) -> float:
    inside = [start, *(t for t in ts if start < t < end), end]
    return max(b - a for a, b in itertools.pairwise(inside))


def _threads(pid: int) -> int:
    try:
        return len(os.listdir(f"/proc/{pid}/task"))
    except OSError:
        return 0


def _hub_env(variant: str, clients: int) -> dict[str, str]:
    env = dict(os.environ)
    env.pop("ZENOH_RUNTIME", None)
    threads = {"tcp-8": 8, "tcp-scaled": rx_threads(clients), "ws": rx_threads(clients)}
    if variant in threads:
        env["ZENOH_RUNTIME"] = f"(rx: (worker_threads: {threads[variant]}))"
    return env


def _endpoint(variant: str, host: str, tmp: Path) -> str:
    if variant == "unixsock":
        return f"unixsock-stream/{tmp / 'hub.sock'}"
    if variant == "ws":
        return f"ws/{host}:{PORT}"
    return f"tcp/{host}:{PORT}"


def one_run(variant: str, way: str, n_away: int, a: argparse.Namespace) -> Result:
    """One hub and its clients; ``n_away`` of them go away (``way``) and come back."""
    with contextlib.ExitStack() as stack:
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="hub-linger-")))
        net = None
        if way == "netns":
            from bench import netns

            net = netns.build(("hub", "away", "stay"))
            stack.callback(net.delete)
            host = net["hub"].addr
        else:
            host = "127.0.0.1"
        ep = _endpoint(variant, host, tmp)
        if way == "freeze" and variant != "unixsock":  # loopback, on a port free now
            port = tcp_endpoint().rpartition(":")[2]
            ep = f"{'ws' if variant == 'ws' else 'tcp'}/127.0.0.1:{port}"

        def where(name: str, argv: list[str]) -> list[str]:
            return argv if net is None else net.argv(name, argv)

        out = tmp / "hub.json"
        hub_argv = bench_module(
            "hub_linger", "hub", "--listen", ep, "--clients", str(a.clients), "--out", str(out),
            "--rate", str(a.rate), "--away", str(n_away),
            "--flood", str(a.flood if way == "freeze" else 0),
        )  # fmt: skip
        hub = spawn(where("hub", hub_argv), env=_hub_env(variant, a.clients))
        procs = [hub]
        stack.callback(end_by_pid, [p.pid for p in procs])
        for i in range(a.clients):
            argv = bench_module("hub_linger", "client", "--connect", ep, "--id", str(i))
            procs.append(spawn(where("away" if i < n_away else "stay", argv)))
        time.sleep(WARM_S)  # the run under way before the cut: the bench's timeline
        away = procs[1 : 1 + n_away]
        threads = _threads(hub.pid)
        st = proc_stat(hub.pid)
        t_cut = time.monotonic()
        if net is None:
            for p in away:
                os.kill(p.pid, signal.SIGSTOP)
        else:
            net.link_down("away")
        time.sleep(a.down)
        t_back = time.monotonic()
        if net is None:
            for p in away:
                os.kill(p.pid, signal.SIGCONT)
        else:
            net.link_up("away")
        time.sleep(AFTER_S)
        t_end = time.monotonic()
        threads = max(threads, _threads(hub.pid))
        st2 = proc_stat(hub.pid)
        hub.send_signal(signal.SIGTERM)
        hub.wait(timeout=30)
        end_by_pid([p.pid for p in procs[1:]])
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        data = json.loads(out.read_text())
    times = {int(k): v for k, v in data["times"].items()}
    stall = max(
        (_longest_gap(times[i], t_cut, t_end) for i in range(n_away, a.clients)), default=0.0
    )
    loop = _longest_gap(data["loop"], t_cut, t_end)
    back = 0.0
    for i in range(n_away):
        after = [t for t in times[i] if t > t_back]
        back = max(back, (after[0] - t_back) if after else t_end - t_back)
    rss = max(x.rss_mb for x in (st, st2) if x is not None) if (st or st2) else 0.0
    who, took = data["put"]
    return Result(stall, loop, back, took, 0 <= who < n_away, threads, rss)


def _fmt(values: list[float]) -> str:
    return f"{statistics.median(values):6.2f} (worst {max(values):5.2f})"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("role", nargs="?", choices=["hub", "client"], help=argparse.SUPPRESS)
    p.add_argument("--cut", choices=["freeze", "netns", "both"], default="both")
    p.add_argument("--clients", type=int, default=6, help="clients of the hub (default 6)")
    p.add_argument("--away", default="2,6", help="how many go away, comma-separated (default 2,6)")
    p.add_argument("--reps", type=int, default=2, help="runs of each case (default 2)")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--down", type=float, default=12.0, help="s away (default 12)")
    p.add_argument("--rate", type=float, default=100.0, help="messages a second to each")
    p.add_argument("--flood", type=int, default=256_000, help="freeze: bytes a message")
    # the roles' own flags
    p.add_argument("--listen", default="")
    p.add_argument("--connect", default="")
    p.add_argument("--id", type=int, default=0)
    p.add_argument("--out", default="")
    a = p.parse_args(argv)
    if a.role == "hub":
        a.away = int(a.away)
        return run_hub(a)
    if a.role == "client":
        return run_client(a)
    variants = [v for v in a.variants.split(",") if v]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        p.error(f"--variants: unknown {bad} (choose from {', '.join(VARIANTS)})")
    ways = ["freeze", "netns"] if a.cut == "both" else [a.cut]
    print(machine(), flush=True)
    print(
        f"hub_linger: {a.clients} clients, {a.rate:g} msg/s each, away {a.down:g} s, lease "
        f"{LEASE_MS} ms, {a.reps} runs a case; medians (worst) in s",
        flush=True,
    )
    for way in ways:
        if way == "netns":
            from bench import netns

            why = netns.unavailable_reason()
            if why:
                print(f"netns: skipped: {why}", flush=True)
                continue
        for n_away in (int(x) for x in a.away.split(",")):
            for variant in variants:
                if way == "netns" and variant == "unixsock":
                    continue  # a Unix socket does not cross hosts
                rs = [one_run(variant, way, n_away, a) for _ in range(a.reps)]
                print(
                    f"  {way:6} {n_away} of {a.clients} away  {variant:10}  stall "
                    f"{_fmt([r.stall for r in rs])}  loop {_fmt([r.loop for r in rs])}  back "
                    f"{_fmt([r.back for r in rs])}  put {_fmt([r.put for r in rs])} "
                    f"({sum(r.put_to_away for r in rs)} to one away)  "
                    f"threads {max(r.threads for r in rs):3}  "
                    f"rss {max(r.rss_mb for r in rs):5.1f} MB",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
