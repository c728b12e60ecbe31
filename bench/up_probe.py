"""Where the fleet lockstep step time goes: fleet's own nodes, monkeypatched, no source edited.

    python bench/up_probe.py run [CONFIG] [--steps 3000] [--reps 3] [--variants base,direct,...]
    python bench/up_probe.py list

``run`` starts the world, the agents and (if the variant says so) the supervisor by hand, each
through ``python bench/up_probe.py node --patch P,Q -- <fleet cli args>``, which installs the
named patches and then calls :func:`fleet.cli.main`. Timing is the world's own
"done after step K (...), W s wall"; CPU per step of each process is read from /proc at the
world's "all ready" line and again at its "done" line (the steady state, without start-up).
Variants run in a shuffled order each round; the median, the best run, the median step time
(from the world's step starts) and the CPU per step are printed. It only prints.

Patches (``up_probe.py list`` shows which variant uses which, for which role):
  direct    callback subscribers as zenoh.handlers.Callback(cb, indirect=False)
  express   publishers declared with express=True
  once      the main thread wakes once per step (HoldingQueue replaces the node's queue)
  nobatch / lowlat   zenoh tx batching off / unicast lowlatency transport (qos off)
  switch    sys.setswitchinterval(0.0002)
  rev       the world publishes to the agent that hears most first
  narrow    the supervisor subscribes to world/state, world/done and agent/*/stats only,
            instead of fleet/<run>/** (so no /raw channels for poses, positions, commands)
  nostate / noctl   the world puts no world/state / the agents reuse their first command
  timing / puttime  wall time of the world's phases and the agents' _answer / of put()
  env ZENOH_RUNTIME=RT1   one worker thread per zenoh runtime (rx has 2 by default)
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import queue
import random
import secrets
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from up_speed import (
    DEFAULT_CONFIG,
    DONE_RE,
    RUN_TIMEOUT_S,
    _read_proc,
    agent_no_sup_flags,
    bench_config,
    free_port,
    machine,
    wait_all,
)

HERE = Path(__file__).resolve()
#: one worker thread for each of zenoh's tokio runtimes (the default rx runtime has 2)
RT1 = (
    "(rx: (worker_threads: 1), tx: (worker_threads: 1), net: (worker_threads: 1), "
    "acc: (worker_threads: 1), app: (worker_threads: 1))"
)

# ---- patches (run inside a node process, before fleet.cli.main) ---------------------------


class SessionProxy:
    """Wraps a zenoh.Session: rewrites declare_subscriber / declare_publisher arguments."""

    def __init__(self, s: Any, patches: set[str], role: str) -> None:
        self._s = s
        self._patches = patches
        self._role = role

    def __enter__(self) -> SessionProxy:
        self._s.__enter__()
        return self

    def __exit__(self, *exc: Any) -> Any:
        return self._s.__exit__(*exc)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._s, name)

    def declare_subscriber(self, key: Any, handler: Any = None, **kw: Any) -> Any:
        import zenoh

        if "direct" in self._patches and callable(handler):
            handler = zenoh.handlers.Callback(handler, indirect=False)
        if "narrow" in self._patches and self._role == "supervisor" and str(key).endswith("/**"):
            root = str(key)[:-3]
            subs = [
                self._s.declare_subscriber(f"{root}/{k}", handler, **kw)
                for k in ("world/state", "world/done", "agent/*/stats")
            ]
            return subs[0]
        return self._s.declare_subscriber(key, handler, **kw)

    def declare_publisher(self, key: Any, **kw: Any) -> Any:
        if "express" in self._patches:
            kw["express"] = True
        pub = self._s.declare_publisher(key, **kw)
        return TimedPublisher(pub) if "puttime" in self._patches else pub


PUT_TIMES: list[float] = []


class TimedPublisher:
    """Records how long each put() takes (printed as PUTTIME p50 p90 n at exit)."""

    def __init__(self, pub: Any) -> None:
        self._pub = pub
        if not PUT_TIMES:
            import atexit

            atexit.register(_dump_put_times)
            PUT_TIMES.append(float("nan"))  # marks "registered"

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)

    def put(self, *a: Any, **k: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return self._pub.put(*a, **k)
        finally:
            PUT_TIMES.append(time.perf_counter() - t0)


def _dump_put_times() -> None:
    d = sorted(x for x in PUT_TIMES[1:])
    if d:
        print(
            f"PUTTIME {1e6 * d[len(d) // 2]:.1f} {1e6 * d[int(len(d) * 0.9)]:.1f} {len(d)}",
            file=sys.stderr,
            flush=True,
        )


def install(patches: set[str], role: str) -> None:
    import fleet.core.transport as tr

    if "switch" in patches:
        sys.setswitchinterval(0.0002)
    extra: dict[str, Any] = {}
    if "nobatch" in patches:
        extra["transport/link/tx/queue/batching/enabled"] = False
    if "lowlat" in patches:
        extra["transport/unicast/lowlatency"] = True
        extra["transport/unicast/qos/enabled"] = False
    orig_make = tr.make_config

    def make_config(opts: Any) -> Any:
        conf = orig_make(opts)
        for k, v in extra.items():
            conf.insert_json5(k, json.dumps(v))
        return conf

    tr.make_config = make_config
    orig_open = tr.open_session

    def open_session(opts: Any) -> Any:
        return SessionProxy(orig_open(opts), patches, role)

    import agent.node as an
    import fleet.supervisor as sv
    import world.node as wn

    for mod in (an, wn, sv):
        mod.open_session = open_session  # type: ignore[attr-defined]

    if "once" in patches and role == "agent":
        _patch_agent_once(an)
    if "once" in patches and role == "world":
        _patch_world_once(wn)
    if "rev" in patches and role == "world":
        f_pub = wn.WorldNode._publish_inputs

        def publish_heaviest_first(self: Any, *a: Any, **k: Any) -> Any:
            ids = self.ids
            self.ids = sorted(ids, key=lambda i: -len(self.sc.hears(i)))
            try:
                return f_pub(self, *a, **k)
            finally:
                self.ids = ids

        wn.WorldNode._publish_inputs = publish_heaviest_first
    if "nostate" in patches and role == "world":
        wn.WorldNode._publish_state = lambda self, *a, **k: None  # type: ignore[method-assign]
    if "timing" in patches:
        _patch_timing(an, wn)
    if "noctl" in patches and role == "agent":
        import agent.lbf as lbf

        f = lbf.PaperLaw.step
        memo: list[Any] = []

        def step(self: Any, *a: Any, **k: Any) -> Any:
            if not memo:
                memo.append(f(self, *a, **k))
            return memo[0]

        lbf.PaperLaw.step = step
    if role == "world":
        _patch_steptime(wn)


def _patch_steptime(wn: Any) -> None:
    """Record when each step starts; print the median and p90 step time at exit. The median
    step is far less disturbed than the mean by other work on the machine."""
    starts: list[float] = []
    f = wn.WorldNode._publish_inputs

    def g(*a: Any, **k: Any) -> Any:
        starts.append(time.perf_counter())
        return f(*a, **k)

    wn.WorldNode._publish_inputs = g
    import atexit

    def dump() -> None:
        d = sorted(b - a for a, b in itertools.pairwise(starts))
        if d:
            p50, p90 = d[len(d) // 2], d[int(len(d) * 0.9)]
            print(f"STEPTIME {1e6 * p50:.1f} {1e6 * p90:.1f}", file=sys.stderr, flush=True)

    atexit.register(dump)


class HoldingQueue:
    """A SimpleQueue stand-in that holds some items back and releases them in one go, so the
    consumer blocked in get() wakes once for the lot. ``hold(item)`` says whether to hold an
    item; ``release(item, held)`` whether putting it (or, for None, the held list reaching its
    current length) releases what is held. A get() that times out releases what is held."""

    def __init__(self, hold: Any, release: Any) -> None:
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._held: list[Any] = []
        self._lock = threading.Lock()
        self._hold = hold
        self._release = release

    def put(self, item: Any) -> None:
        with self._lock:
            if self._hold(item):
                self._held.append(item)
                if not self._release(None, self._held):
                    return
                item = None
            elif not self._release(item, self._held):
                self._q.put(item)
                return
            for x in self._held:
                self._q.put(x)
            self._held.clear()
            if item is not None:
                self._q.put(item)

    def _flush(self) -> bool:
        with self._lock:
            for x in self._held:
                self._q.put(x)
            n = len(self._held)
            self._held.clear()
        return n > 0

    def get(self, block: bool = True, timeout: float | None = None) -> Any:
        try:
            return self._q.get(block, timeout)
        except queue.Empty:
            if self._flush():
                return self._q.get_nowait()
            raise

    def get_nowait(self) -> Any:
        return self.get(False)

    def empty(self) -> bool:
        return self._q.empty() and not self._held

    def qsize(self) -> int:
        return self._q.qsize() + len(self._held)


def _patch_agent_once(an: Any) -> None:
    """Wake the agent's main thread once per step: positions (items with src >= 0) are held
    until the pose (src -1) comes; while a pose is being answered they pass straight in."""
    cls = an.AgentNode
    orig_init = cls.__init__
    orig_answer = cls._answer

    def __init__(self: Any, *a: Any, **k: Any) -> None:
        orig_init(self, *a, **k)
        state = {"armed": False}
        self._once_state = state

        def hold(item: Any) -> bool:
            return item[0] >= 0 and not state["armed"]

        def release(item: Any, held: list[Any]) -> bool:
            if item is not None and item[0] == -1:
                state["armed"] = True
                return True
            return False

        self.q = HoldingQueue(hold, release)

    def _answer(self: Any, *a: Any, **k: Any) -> None:
        self._once_state["armed"] = False
        orig_answer(self, *a, **k)

    cls.__init__ = __init__
    cls._answer = _answer


def _patch_world_once(wn: Any) -> None:
    """Wake the world's main thread once per step: commands are held until as many as there
    are live agents are in."""
    cls = wn.WorldNode
    orig_init = cls.__init__

    def __init__(self: Any, *a: Any, **k: Any) -> None:
        orig_init(self, *a, **k)
        node = self

        def hold(item: Any) -> bool:
            return item[0] == "cmd"

        def release(item: Any, held: list[Any]) -> bool:
            return item is None and len(held) >= max(1, len(node.alive))

        self.q = HoldingQueue(hold, release)

    cls.__init__ = __init__


def _patch_timing(an: Any, wn: Any) -> None:
    """Accumulate wall time of the world's phases and the agent's controller; print at exit."""
    acc: dict[str, float] = {}
    cnt: dict[str, int] = {}

    def timed(cls: Any, name: str) -> None:
        f = getattr(cls, name)

        def g(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                acc[name] = acc.get(name, 0.0) + time.perf_counter() - t0
                cnt[name] = cnt.get(name, 0) + 1

        setattr(cls, name, g)

    for name in ("_publish_inputs", "_collect", "_publish_state"):
        timed(wn.WorldNode, name)
    timed(wn.WorldModel, "advance")
    timed(wn.WorldModel, "sense")
    timed(an.AgentNode, "_answer")
    import atexit

    def dump() -> None:
        if acc:
            body = {k: [acc[k], cnt[k]] for k in acc}
            print("TIMING " + json.dumps(body), file=sys.stderr, flush=True)

    atexit.register(dump)


def node_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--patch", default="")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    a = p.parse_args(argv)
    rest = a.rest[1:] if a.rest[:1] == ["--"] else a.rest
    patches = {x for x in a.patch.split(",") if x}
    install(patches, rest[0])
    from fleet.cli import main

    return main(rest)


# ---- the harness --------------------------------------------------------------------------

#: variant -> (patches per role, supervisor?, extra environment)
VARIANTS: dict[str, tuple[dict[str, str], bool, dict[str, str]]] = {
    "base": ({}, False, {}),
    "direct": ({"world": "direct", "agent": "direct"}, False, {}),
    "direct-agent": ({"agent": "direct"}, False, {}),
    "direct-world": ({"world": "direct"}, False, {}),
    "once": ({"world": "once", "agent": "once"}, False, {}),
    "direct+once": ({"world": "direct,once", "agent": "direct,once"}, False, {}),
    "express": ({"world": "express", "agent": "express"}, False, {}),
    "nobatch": ({"world": "nobatch", "agent": "nobatch"}, False, {}),
    "lowlat": ({"world": "lowlat", "agent": "lowlat"}, False, {}),
    "switch": ({"world": "switch", "agent": "switch"}, False, {}),
    "nostate": ({"world": "nostate"}, False, {}),
    "rev": ({"world": "rev"}, False, {}),
    "sup-narrow+rev": ({"world": "rev", "supervisor": "narrow"}, True, {}),
    "noctl": ({"agent": "noctl"}, False, {}),
    "puttime": ({"world": "puttime", "agent": "puttime"}, False, {}),
    "sup-puttime": ({"world": "puttime", "agent": "puttime"}, True, {}),
    "sup-narrow-puttime": (
        {"world": "puttime", "agent": "puttime", "supervisor": "narrow"},
        True,
        {},
    ),
    "timing": ({"world": "timing", "agent": "timing"}, False, {}),
    "rt1": ({}, False, {"ZENOH_RUNTIME": "RT1"}),
    "rt1+once": ({"world": "once", "agent": "once"}, False, {"ZENOH_RUNTIME": "RT1"}),
    "sup": ({}, True, {}),
    "sup-rt1": ({}, True, {"ZENOH_RUNTIME": "RT1"}),
    "sup-once": ({"world": "once", "agent": "once"}, True, {}),
    "sup-narrow+once": ({"world": "once", "agent": "once", "supervisor": "narrow"}, True, {}),
    "sup-narrow+once+rt1": (
        {"world": "once", "agent": "once", "supervisor": "narrow"},
        True,
        {"ZENOH_RUNTIME": "RT1"},
    ),
    "sup-narrow": ({"supervisor": "narrow"}, True, {}),
    "sup-direct": ({"world": "direct", "agent": "direct", "supervisor": "direct"}, True, {}),
    "sup-direct+once": (
        {"world": "direct,once", "agent": "direct,once", "supervisor": "direct"},
        True,
        {},
    ),
    "sup-narrow+direct+once": (
        {"world": "direct,once", "agent": "direct,once", "supervisor": "direct,narrow"},
        True,
        {},
    ),
}


def _node(role_patches: str, *fleet_args: str) -> list[str]:
    return [sys.executable, str(HERE), "node", "--patch", role_patches, "--", *fleet_args]


def run_variant(name: str, cfg: Path, tmp: Path) -> dict[str, Any]:
    from fleet.core.config import load_scenario

    patches, with_sup, env_extra = VARIANTS[name]
    ids = load_scenario(cfg).ids
    rid = f"probe-{secrets.token_hex(4)}"
    ep = f"tcp/127.0.0.1:{free_port()}"
    peer = ["--connect", ep, "--listen", "tcp/127.0.0.1:0"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.update({k: RT1 if v == "RT1" else v for k, v in env_extra.items()})
    procs: list[subprocess.Popen[bytes]] = []
    names: dict[int, str] = {}
    world_args = ["world", str(cfg), "--run-id", rid, "--listen", ep]
    if not with_sup:
        world_args.append("--no-supervisor")
    procs.append(
        subprocess.Popen(
            _node(patches.get("world", ""), *world_args),
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
    )
    names[procs[0].pid] = "world"
    if with_sup:
        out = tmp / f"{rid}.mcap"
        procs.append(
            subprocess.Popen(
                _node(
                    patches.get("supervisor", ""),
                    "supervisor",
                    str(cfg),
                    "--out",
                    str(out),
                    "--run-id",
                    rid,
                    "--quiet",
                    *peer,
                ),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        names[procs[-1].pid] = "supervisor"
    agent_err = []
    for i in ids:
        ef = open(tmp / f"{rid}-agent{i}.err", "wb")  # noqa: SIM115 - closed below
        agent_err.append(ef)
        procs.append(
            subprocess.Popen(
                _node(
                    patches.get("agent", ""),
                    "agent",
                    str(cfg),
                    "--id",
                    str(i),
                    "--run-id",
                    rid,
                    *peer,
                    *([] if with_sup else agent_no_sup_flags()),
                ),
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=ef,
            )
        )
        names[procs[-1].pid] = f"agent {i}"
    lines: queue.SimpleQueue[tuple[str, dict[int, float]]] = queue.SimpleQueue()
    world_err: list[str] = []

    def reader() -> None:
        assert procs[0].stderr is not None
        for raw in procs[0].stderr:
            line = raw.decode(errors="replace")
            world_err.append(line)
            if "all ready" in line or "done after" in line:
                cpu = {pid: (r[2] if (r := _read_proc(pid)) else 0.0) for pid in names}
                lines.put((line, cpu))

    th = threading.Thread(target=reader, daemon=True)
    th.start()
    ok = wait_all(procs, RUN_TIMEOUT_S)
    th.join(timeout=5)
    for f in agent_err:
        f.close()
    res: dict[str, Any] = {"ok": ok, "rate": float("nan"), "cpu": {}}
    snaps = []
    while True:
        try:
            snaps.append(lines.get_nowait())
        except queue.Empty:
            break
    text = "".join(world_err)
    m = DONE_RE.search(text)
    if m:
        steps = int(m.group(1)) + 1
        res["rate"] = steps / float(m.group(3))
        if len(snaps) >= 2:
            c0, c1 = snaps[0][1], snaps[-1][1]
            res["cpu"] = {names[p]: 1e6 * (c1[p] - c0[p]) / steps for p in names}
    for line in text.splitlines():
        if line.startswith("PUTTIME "):
            res["put_world"] = [float(x) for x in line.split()[1:4]]
        if line.startswith("STEPTIME "):
            res["p50"], res["p90"] = (float(x) for x in line.split()[1:3])
        if line.startswith("TIMING "):
            res["timing_world"] = json.loads(line[7:])
    timings = []
    for i in ids:
        for line in (tmp / f"{rid}-agent{i}.err").read_text(errors="replace").splitlines():
            if line.startswith("TIMING "):
                timings.append(json.loads(line[7:]))
            if line.startswith("PUTTIME "):
                res.setdefault("put_agents", []).append([float(x) for x in line.split()[1:4]])
    if timings:
        res["timing_agents"] = timings
    if not ok or not m:
        res["error"] = text[-500:]
    return res


def run_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("config", nargs="?", default=str(DEFAULT_CONFIG))
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--variants", default="base,direct,once,direct+once,sup,sup-narrow")
    a = p.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"unknown variant {v!r}; see `up_probe.py list`")
    print(f"machine: {machine()}", flush=True)
    rates: dict[str, list[float]] = {v: [] for v in variants}
    cpus: dict[str, list[dict[str, float]]] = {v: [] for v in variants}
    extra: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory(prefix="up-probe-") as td:
        tmp = Path(td)
        cfg = bench_config(Path(a.config), a.steps, tmp / "bench.toml")
        for rep in range(a.reps):
            order = variants[:]
            random.Random(rep).shuffle(order)  # no variant always runs first or last
            for v in order:
                r = run_variant(v, cfg, tmp)
                rates[v].append(r["rate"])
                cpus[v].append(r["cpu"])
                extra[v].append(r)
                tot = sum(r["cpu"].values()) if r["cpu"] else float("nan")
                err = f"  ERROR {r['error']!r}" if "error" in r else ""
                print(
                    f"  rep {rep + 1} {v:24s} {r['rate']:7.0f} steps/s  "
                    f"step p50 {r.get('p50', float('nan')):5.0f} µs "
                    f"p90 {r.get('p90', float('nan')):5.0f} µs  "
                    f"CPU {tot:6.0f} µs/step{err}",
                    flush=True,
                )
    print(f"(machine after: {machine().rsplit(', ', 1)[-1]})")
    print()
    base = statistics.median(rates[variants[0]])
    base_p50 = statistics.median([r.get("p50", float("nan")) for r in extra[variants[0]]])
    print(f"median of {a.reps}; gain is against {variants[0]!r}; CPU is µs per step, steady state")
    for v in variants:
        med = statistics.median(rates[v])
        roles = sorted({k for c in cpus[v] for k in c})
        per = {k: statistics.median([c.get(k, 0.0) for c in cpus[v]]) for k in roles}
        tot = statistics.median([sum(c.values()) for c in cpus[v] if c] or [float("nan")])
        detail = "  ".join(f"{k.replace('agent ', 'a')}={per[k]:.0f}" for k in roles)
        best = max(rates[v])
        p50 = statistics.median([r.get("p50", float("nan")) for r in extra[v]])
        print(
            f"  {v:24s} {med:6.0f} steps/s {med / base:5.2f}x  best {best:5.0f}  "
            f"p50 step {p50:5.0f} µs ({1e6 / p50:5.0f}/s, {base_p50 / p50:4.2f}x)  "
            f"CPU {tot:5.0f}  ({detail})"
        )
        for r in extra[v][-1:]:
            if "timing_world" in r:
                tw = r["timing_world"]
                print(
                    "      world µs/step: "
                    + ", ".join(f"{k} {1e6 * s / n:.0f}" for k, (s, n) in tw.items())
                )
            if "put_world" in r:
                pw = r["put_world"]
                pa = r.get("put_agents", [])
                print(
                    f"      put() µs p50/p90: world {pw[0]:.0f}/{pw[1]:.0f}; agents "
                    + ", ".join(f"{a[0]:.0f}/{a[1]:.0f}" for a in pa)
                )
            if "timing_agents" in r:
                ans = [t["_answer"] for t in r["timing_agents"] if "_answer" in t]
                print("      agent _answer µs: " + ", ".join(f"{1e6 * s / n:.0f}" for s, n in ans))
    return 0


def main() -> int:
    if len(sys.argv) >= 2 and sys.argv[1] == "node":
        return node_main(sys.argv[2:])
    if len(sys.argv) >= 2 and sys.argv[1] == "list":
        for v, (p, sup, env) in VARIANTS.items():
            print(f"{v:24s} patches {p} supervisor={sup} env={env}")
        return 0
    if len(sys.argv) >= 2 and sys.argv[1] == "run":
        return run_main(sys.argv[2:])
    print(__doc__)
    return 2


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
