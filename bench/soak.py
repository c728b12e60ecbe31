"""Many realtime runs with things going wrong on purpose, beside CPU hogs: does every run end
whole?

    python -m bench.soak [--runs 200] [--horizon 5] [--hogs 2] [--seed 0] [--out DIR] [--keep]

Each run is configs/paper.toml in real time for ``--horizon`` s with faults drawn at random
(from ``--seed`` and the run's number), and is one of two kinds, in turn:

* ``up``: ``fleet up --clock realtime`` with one to three ``[[faults]]`` of any kind: a kill, a
  freeze (from a fifth of the lease to three leases: longer than the lease, the agent's session
  drops and it must rejoin), a blackout, a partition;
* ``hosts`` (when network namespaces can be made: root and ``ip``): the roles on four emulated
  hosts (bench/netns.py), as ``fleet world`` / ``supervisor`` / ``agent`` started by hand, with
  a blackout or a partition, an agent host's link taken down for 0.5 to 4 s then brought back
  up, and sometimes an agent frozen (SIGSTOP, then SIGCONT) that the world was not told of.

A freeze, a cut or a SIGSTOP ends by 70 % of the horizon, so that what comes back has time to.

Beside them, ``--hogs`` busy processes (``yes``), started and ended here by pid. After each run
it checks that:

* the record is complete (``fleet.record.read_record(...).complete``) and holds every step the
  world ran (no gap, no missing step range);
* nothing stalled: the world's log has no hang report (``HangReport``'s thread dump);
* every process ended as it should (``fleet up`` 0 or 1, a role by hand 0), and none is left
  (every process started here and each descendant seen, by pid and start time in /proc).

It prints one line a run and a summary: how many runs, how many clean, each failure with its
cause, and what happened (rejoins, losses, slow puts, how far behind its horizon the world
ended). Its exit code is 0 when every run was clean. Everything a run leaves is kept under
``--out`` (a temporary directory unless given) for a run that failed, or for all with
``--keep``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.common import PAPER, Tracker, end_by_pid, fleet_cli, machine, spawn
from fleet.core.config import dumps_toml

#: a hang report on stderr (faulthandler's dump of every thread)
HANG = re.compile(r"Timeout \(\d+:\d\d:\d\d\)!|^Thread 0x", re.MULTILINE)
#: the world's last line: "done after step K (reason), W s wall"
DONE = re.compile(r"done after step (-?\d+) \(([^)]*)\), ([\d.]+) s wall")
SLOW = re.compile(r"was held [\d.]+ s by Zenoh")
#: the emulated hosts of a ``hosts`` run, and which agents run where
HOSTS = ("world", "supervisor", "agents-a", "agents-b")
AGENT_HOSTS = {"agents-a": (1, 2), "agents-b": (3, 4)}
PORT = 7447
#: how long a run may take, beyond its horizon, before it is a failure (and is ended)
SLACK_S = 120.0


@dataclass
class Plan:
    """One run: its kind, its ``[[faults]]``, and (hosts) the cut and the freeze by hand."""

    n: int
    kind: str  # "up" | "hosts"
    faults: list[dict[str, Any]]
    cut: tuple[str, float, float] | None = None  # (host, at s, down s)
    freeze: tuple[int, float, float] | None = None  # (agent, at s, for s)

    def describe(self) -> str:
        parts = []
        for f in self.faults:
            who = f.get("agent", f.get("groups"))
            dur = f" for {f['duration']:.2f}" if "duration" in f else ""
            parts.append(f"{f['kind']} {who} at {f['at']:.2f}{dur}")
        if self.cut:
            parts.append(f"cut {self.cut[0]} at {self.cut[1]:.2f} for {self.cut[2]:.2f}")
        if self.freeze:
            parts.append(f"SIGSTOP agent {self.freeze[0]} at {self.freeze[1]:.2f} for "
                         f"{self.freeze[2]:.2f}")  # fmt: skip
        return "; ".join(parts) or "no fault"


@dataclass
class Outcome:
    plan: Plan
    dir: Path
    problems: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    behind_s: float = 0.0  # how far past its horizon (wall) the world ended
    rejoined: list[int] = field(default_factory=list)
    lost: list[int] = field(default_factory=list)
    slow_puts: int = 0
    codes: dict[str, int | None] = field(default_factory=dict)
    record: Path | None = None
    world_log: Path | None = None
    #: every process of the run, by pid and start time (all seen gone at its end)
    pids: dict[int, int] = field(default_factory=dict)

    @property
    def clean(self) -> bool:
        return not self.problems


def _within(duration: float, at: float, horizon: float) -> float:
    """A duration cut so that what starts at ``at`` is over by 70 % of the horizon (time to come
    back before the end), never under 0.2 s."""
    return round(max(0.2, min(duration, 0.7 * horizon - at)), 2)


def _fault(
    rng: random.Random, horizon: float, kinds: Sequence[str], lease_s: float
) -> dict[str, Any]:
    kind = rng.choice(kinds)
    at = round(rng.uniform(0.3, horizon * 0.7), 2)
    if kind == "kill":
        return {"kind": "kill", "agent": rng.randint(1, 4), "at": at}
    if kind == "partition":
        ids = [1, 2, 3, 4]
        rng.shuffle(ids)
        cut = rng.randint(1, 3)
        return {
            "kind": "partition",
            "groups": [sorted(ids[:cut]), sorted(ids[cut:])],
            "at": at,
            "duration": round(rng.uniform(0.2, 2.0), 2),
        }
    if kind == "freeze":
        dur = _within(rng.uniform(0.2 * lease_s, 3.0 * lease_s), at, horizon)
        return {"kind": "freeze", "agent": rng.randint(1, 4), "at": at, "duration": dur}
    return {"kind": "blackout", "agent": rng.randint(1, 4), "at": at,
            "duration": round(rng.uniform(0.2, 2.0), 2)}  # fmt: skip


def plan_runs(runs: int, seed: int, horizon: float, hosts: bool, lease_s: float) -> list[Plan]:
    """The runs, drawn from ``seed``: ``up`` and (if ``hosts``) ``hosts`` in turn."""
    out = []
    for n in range(runs):
        rng = random.Random(f"{seed}-{n}")
        kind = "hosts" if hosts and n % 2 == 1 else "up"
        if kind == "up":
            k = rng.randint(1, 3)
            faults = [_fault(rng, horizon, ("kill", "freeze", "blackout", "partition"), lease_s)
                      for _ in range(k)]  # fmt: skip
            # a freeze first, to be sure rejoins are exercised often
            if n % 4 == 0 and not any(f["kind"] == "freeze" for f in faults):
                faults.append(_fault(rng, horizon, ("freeze",), lease_s))
            out.append(Plan(n, kind, faults))
        else:
            faults = [_fault(rng, horizon, ("blackout", "partition"), lease_s)]
            host = rng.choice(list(AGENT_HOSTS))
            at = round(rng.uniform(0.5, horizon * 0.4), 2)
            cut = (host, at, _within(rng.uniform(0.5, 4.0), at, horizon))
            freeze = None
            if rng.random() < 0.5:
                at = round(rng.uniform(0.5, horizon * 0.5), 2)
                freeze = (
                    rng.randint(1, 4),
                    at,
                    _within(rng.uniform(0.3, 3.0 * lease_s), at, horizon),
                )
            out.append(Plan(n, kind, faults, cut, freeze))
    return out


def scenario(plan: Plan, horizon: float, dst: Path) -> Path:
    doc = tomllib.loads(PAPER.read_text(encoding="utf-8"))
    doc["run"].update({"name": f"soak-{plan.n}", "horizon": horizon, "stop_when_done": False})
    doc["network"]["clock"] = "realtime"
    doc["faults"] = plan.faults
    dst.write_text(dumps_toml(doc), encoding="utf-8")
    return dst


def _read_text(p: Path) -> str:
    try:
        return p.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""


def check_record(o: Outcome, horizon: float) -> None:
    """The record whole, every step there; the world's log free of hang reports."""
    from fleet.core.errors import FleetError
    from fleet.record.reader import read_record

    log = _read_text(o.world_log) if o.world_log else ""
    if HANG.search(log):
        o.problems.append(f"stall: a hang report in the world's log {o.world_log}")
    o.slow_puts = len(SLOW.findall(log))
    m = DONE.search(log)
    if m:
        o.behind_s = max(0.0, float(m.group(3)) - horizon)
    if o.record is None or not o.record.is_file():
        o.problems.append("no record")
        return
    try:
        rec = read_record(o.record)
    except FleetError as err:
        o.problems.append(f"record unreadable: {err}")
        return
    if not rec.complete:
        o.problems.append("record incomplete (never finished)")
    sm = rec.summary
    if sm is None or sm.world_k is None:
        o.problems.append(f"no summary or no world step in it: {sm}")
        return
    ks = [s.k for s in rec.steps]
    if ks != list(range(sm.world_k + 1)):
        o.problems.append(f"steps missing: {len(ks)} of {sm.world_k + 1} ({sm.missing_steps})")
    o.rejoined = sorted(e.agents[0] for e in rec.events if e.kind == "agent_rejoined")
    o.lost = sorted(e.agents[0] for e in rec.events if e.kind == "agent_lost")
    killed = {f["agent"] for f in o.plan.faults if f["kind"] == "kill"}
    if set(o.lost) - killed:
        o.problems.append(f"agents lost that were not killed: {sorted(set(o.lost) - killed)}")


def run_up(plan: Plan, horizon: float, d: Path, tracker: Tracker) -> Outcome:
    o = Outcome(plan, d, record=d / "run.mcap", world_log=d / "logs" / "world.log")
    cfg = scenario(plan, horizon, d / "scenario.toml")
    argv = fleet_cli("up", str(cfg), "--out", str(o.record), "--logs", str(d / "logs"), "--quiet")
    with open(d / "up.out", "wb") as out:
        p = tracker.add(spawn(argv, stdout=out, stderr=subprocess.STDOUT, new_session=True))
        try:
            rc = p.wait(timeout=horizon + SLACK_S)
        except subprocess.TimeoutExpired:
            o.problems.append(f"fleet up still running {horizon + SLACK_S:g} s on: ended")
            tracker.end()
            rc = p.wait()
    o.codes = {"fleet up": rc}
    if rc not in (0, 1):
        tail = _read_text(d / "up.out").splitlines()[-3:]
        o.problems.append(f"fleet up exited {rc}: {' / '.join(tail)}")
    return o


def run_hosts(plan: Plan, horizon: float, d: Path, tracker: Tracker) -> Outcome:
    """The roles by hand on four emulated hosts; the cut and the freeze done here."""
    import signal

    from bench import netns

    o = Outcome(plan, d, record=d / "run.mcap", world_log=d / "world.err")
    cfg = scenario(plan, horizon, d / "scenario.toml")
    net = netns.build(HOSTS)
    procs: dict[str, subprocess.Popen[bytes]] = {}
    files = []
    try:
        endpoint = f"tcp/{net['world'].addr}:{PORT}"
        common = ["--run-id", f"soak-{plan.n}", "--clock", "realtime"]
        client = ["--mode", "client", "--connect", endpoint]

        def role(host: str, name: str, *args: str) -> None:
            err = open(d / f"{name.replace(' ', '-')}.err", "wb")  # noqa: SIM115 - closed below
            files.append(err)
            procs[name] = tracker.add(
                spawn(net.argv(host, fleet_cli(*args)), stderr=err, new_session=True)
            )

        role("world", "world", "world", str(cfg), *common, "--mode", "router", "--listen", endpoint)
        role("supervisor", "supervisor", "supervisor", str(cfg), "--out", str(o.record),
             *common, *client)  # fmt: skip
        for host, ids in AGENT_HOSTS.items():
            for i in ids:
                role(host, f"agent {i}", "agent", str(cfg), "--id", str(i), *common, *client)
        # the timeline starts when the world starts stepping (its log says so)
        t0 = _wait_line(o.world_log, "all ready", 90.0, procs)
        events = []
        if plan.cut:
            host, at, down = plan.cut
            events += [(at, "down", host), (at + down, "up", host)]
        if plan.freeze:
            i, at, dur = plan.freeze
            events += [(at, "stop", f"agent {i}"), (at + dur, "cont", f"agent {i}")]
        for at, what, who in sorted(events):
            left = t0 + at - time.monotonic()
            if left > 0:
                time.sleep(left)  # the run's timeline: when to strike, not a readiness wait
            if what == "down":
                net.link_down(who)
            elif what == "up":
                net.link_up(who)
            elif procs[who].poll() is None:
                os_signal = signal.SIGSTOP if what == "stop" else signal.SIGCONT
                procs[who].send_signal(os_signal)
        deadline = time.monotonic() + horizon + SLACK_S
        for name, p in procs.items():
            try:
                o.codes[name] = p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                o.codes[name] = None
        stuck = [n for n, rc in o.codes.items() if rc is None]
        if stuck:
            o.problems.append(f"still running {horizon + SLACK_S:g} s on: {stuck}")
        bad = {n: rc for n, rc in o.codes.items() if rc not in (0, None)}
        if bad:
            o.problems.append(f"exit codes: {bad}")
    finally:
        for p in procs.values():  # a frozen one would sleep through anything else
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signal.SIGCONT)
        tracker.end()
        for f in files:
            f.close()
        failed = net.delete()
        if failed:
            o.problems.append(f"namespaces not deleted: {failed}")
    return o


def _wait_line(path: Path | None, text: str, timeout: float,
               procs: dict[str, subprocess.Popen[bytes]]) -> float:  # fmt: skip
    """When ``text`` appeared in the file (polled, with a deadline; fails if a role exits)."""
    deadline = time.monotonic() + timeout
    while path is None or text not in _read_text(path):
        gone = {n: p.poll() for n, p in procs.items() if p.poll() is not None}
        if gone:
            raise RuntimeError(f"exited before {text!r}: {gone}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"no {text!r} in {path} within {timeout:g} s")
        time.sleep(0.05)  # polling a log for a line, with a deadline
    return time.monotonic()


@dataclass
class Report:
    outcomes: list[Outcome]

    @property
    def clean(self) -> int:
        return sum(o.clean for o in self.outcomes)


def soak(a: argparse.Namespace, out: Path) -> Report:
    from bench import netns

    hosts = netns.unavailable_reason() is None and not a.no_hosts
    lease_s = tomllib.loads(PAPER.read_text(encoding="utf-8"))["network"]["lease_ms"] / 1000
    plans = plan_runs(a.runs, a.seed, a.horizon, hosts, lease_s)
    if not hosts:
        print(f"soak: no host runs: {netns.unavailable_reason() or '--no-hosts'}", flush=True)
    hogs = [spawn(["yes"]) for _ in range(a.hogs)]
    print(f"soak: {len(plans)} runs, horizon {a.horizon:g} s, {len(hogs)} CPU hogs "
          f"(pids {[h.pid for h in hogs]}), records under {out}", flush=True)  # fmt: skip
    outcomes: list[Outcome] = []
    try:
        for plan in plans:
            d = out / f"run-{plan.n:03d}"
            d.mkdir(parents=True, exist_ok=True)
            t0 = time.monotonic()
            with Tracker() as tracker:
                try:
                    run = run_hosts if plan.kind == "hosts" else run_up
                    o = run(plan, a.horizon, d, tracker)
                except Exception as err:  # a run that could not be run is a failure, said
                    o = Outcome(plan, d, problems=[f"{type(err).__name__}: {err}"])
                    tracker.end()
                left = tracker.left()
                if left:
                    o.problems.append(f"processes left: {left}")
                    tracker.end()
                o.pids = dict(tracker.seen)
            o.wall_s = time.monotonic() - t0
            check_record(o, a.horizon)
            outcomes.append(o)
            state = "clean" if o.clean else "FAILED: " + "; ".join(o.problems)
            print(
                f"run {plan.n + 1:>3}/{len(plans)} {plan.kind:5} {o.wall_s:5.1f} s  "
                f"{plan.describe()}  -> rejoined {o.rejoined or '-'}, lost {o.lost or '-'}, "
                f"{o.slow_puts} slow puts, {o.behind_s:.2f} s behind: {state}",
                flush=True,
            )
            if o.clean and not a.keep:
                shutil.rmtree(d, ignore_errors=True)
    finally:
        end_by_pid([h.pid for h in hogs])
        for h in hogs:
            h.wait()
    return Report(outcomes)


def summary(rep: Report) -> str:
    os_ = rep.outcomes
    lines = [f"soak: {len(os_)} runs, {rep.clean} clean, {len(os_) - rep.clean} failed"]
    for kind in ("up", "hosts"):
        mine = [o for o in os_ if o.plan.kind == kind]
        if mine:
            walls = sorted(o.wall_s for o in mine)
            rejoins = sum(len(o.rejoined) for o in mine)
            losses = sum(len(o.lost) for o in mine)
            slow = sum(o.slow_puts for o in mine)
            behind = max(o.behind_s for o in mine)
            lines.append(
                f"  {kind:5}: {len(mine)} runs, {sum(o.clean for o in mine)} clean; rejoins "
                f"{rejoins}, losses {losses}, slow puts {slow}; wall median "
                f"{walls[len(walls) // 2]:.1f} s, longest {walls[-1]:.1f} s; the world at most "
                f"{behind:.2f} s behind its horizon"
            )
    for o in os_:
        if not o.clean:
            lines.append(f"  run {o.plan.n + 1} ({o.plan.kind}: {o.plan.describe()}): "
                         + "; ".join(o.problems) + f" [kept in {o.dir}]")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=200, help="runs (default 200)")
    p.add_argument("--horizon", type=float, default=5.0, help="s of each run (default 5)")
    p.add_argument("--hogs", type=int, default=2, help="CPU hogs beside them (default 2)")
    p.add_argument("--seed", type=int, default=0, help="draws the faults (default 0)")
    p.add_argument("--out", metavar="DIR", help="where the runs go (default: a temporary one)")
    p.add_argument("--keep", action="store_true", help="keep every run, not only the failed")
    p.add_argument("--no-hosts", action="store_true", help="no runs on emulated hosts")
    p.add_argument("--json", metavar="FILE", help="also write the outcomes as JSON")
    a = p.parse_args(argv)
    for name in ("runs", "hogs"):
        if getattr(a, name) < 0:
            p.error(f"--{name}: expected a number >= 0, got {getattr(a, name)}")
    if not a.horizon > 1.0:
        p.error(f"--horizon: expected more than 1 s, got {a.horizon:g}")
    print(machine(), flush=True)
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="fleet-soak-"))
    out.mkdir(parents=True, exist_ok=True)
    rep = soak(a, out)
    print(summary(rep), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps([
            {"run": o.plan.n, "kind": o.plan.kind, "plan": o.plan.describe(), "clean": o.clean,
             "problems": o.problems, "wall_s": o.wall_s, "behind_s": o.behind_s,
             "rejoined": o.rejoined, "lost": o.lost, "slow_puts": o.slow_puts,
             "codes": o.codes, "dir": str(o.dir), "pids": o.pids,
             "record": str(o.record) if o.record else None,
             "world_log": str(o.world_log) if o.world_log else None}
            for o in rep.outcomes
        ], indent=1))  # fmt: skip
    if not a.out and rep.clean == len(rep.outcomes) and not a.keep:
        shutil.rmtree(out, ignore_errors=True)
    return 0 if rep.clean == len(rep.outcomes) else 1


if __name__ == "__main__":
    sys.exit(main())
