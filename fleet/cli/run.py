"""``fleet check`` and ``fleet sim``: a scenario validated, and run in this one process."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from fleet.cli.args import Subparsers, add_live_arguments, positive_int
from fleet.cli.common import live_server, print_report, stop_on_signals, warn
from fleet.core.errors import BadInputError

if TYPE_CHECKING:
    from fleet.core.config import Scenario


def add_parsers(sub: Subparsers) -> None:
    p = sub.add_parser("check", help="validate a scenario and print what it holds")
    p.add_argument("config", metavar="CONFIG")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("sim", help="run a scenario in one process and record it")
    p.add_argument("config", metavar="CONFIG")
    p.add_argument("--out", metavar="RUN.mcap", help="record path (default runs/<name>.mcap)")
    p.add_argument("--quiet", action="store_true", help="no live status")
    p.add_argument(
        "--engine",
        choices=["auto", "scalar", "fast"],
        default="auto",
        help="scalar: one controller object per agent (the reference); fast: across agents "
        "(numba; numpy where numba cannot be imported, which fleet sim then says), the same "
        "floats; auto (default): fast from 8 agents or 50,000 agent-steps on with numba, "
        "from 24 agents without",
    )
    p.add_argument(
        "--no-record", action="store_true", help="write no record; print the outcome only"
    )
    add_live_arguments(p, paced=True)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser(
        "compile", help="compile the fast engine's loops into numba's cache (once, after install)"
    )
    p.add_argument(
        "--threads",
        action="store_true",
        help="also the loops that compute the commands across threads (FLEET_FAST_PARALLEL_AGENTS)",
    )
    p.add_argument(
        "--jobs",
        type=positive_int,
        default=min(2, os.cpu_count() or 1),
        help="processes that compile side by side (default: 2, or 1 on one CPU)",
    )
    p.set_defaults(func=cmd_compile)


def cmd_check(args: argparse.Namespace) -> int:
    from fleet.core.config import load_scenario, scenario_warnings

    sc = load_scenario(args.config)
    from agent.params import check_laws

    check_laws(sc)  # every law loads and builds, or this is bad input
    print(f"{args.config}: valid and feasible scenario {sc.run.name!r}")
    print(
        f"  {len(sc.agents)} agents, {len(sc.obstacles)} obstacles, disc O centre "
        f"{sc.region.center} R0 = {sc.region.R0:g} (wireless range {2 * sc.region.R0:g})"
    )
    print(
        f"  dt = {sc.run.dt:g} s, horizon = {sc.run.horizon:g} s ({sc.steps} steps), "
        f"goal tolerance {sc.run.goal_tolerance:g}, seed {sc.run.seed}"
    )
    print(
        f"  controller: delta = {sc.controller.delta:g}, barrier {sc.controller.barrier}, "
        f"phi_dot {sc.controller.phi_dot}"
    )
    for a in sc.agents:
        hears = sc.hears(a.id)
        print(
            f"  agent {a.id} ({a.role}): start {a.start} -> goal {a.goal}, r = {a.radius:g}, "
            f"k = {a.k:g}, lambda = {a.lam:g}, proximity {'on' if a.proximity else 'off'}, "
            f"hears {list(hears) if hears else 'nobody'}" + _robot_words(sc, a.id)
        )
    from agent.params import law_name

    laws = sorted({law_name(sc, i)[0] for i in sc.ids})
    print(f"  control law: {', '.join(laws)}")
    lk = sc.links
    if lk.active:
        print(
            f"  radio: latency {lk.latency:g} s, jitter {lk.jitter:g} s (exponential mean), "
            f"loss {lk.loss:g}, bursts {lk.burst_loss:g} (mean length {lk.burst_length:g}), "
            f"edge loss {lk.edge_loss:g} from {lk.edge_start:g} of 2 R0"
            + (f", {len(lk.overrides)} link override(s)" if lk.overrides else "")
        )
    else:
        print("  radio: perfect within range (no [links] model)")
    if sc.skewed:
        skews = [
            f"agent {a.id} {a.clock_offset:+g} s, {a.clock_drift_ppm:+g} ppm"
            for a in sc.agents
            if a.clock_offset or a.clock_drift_ppm
        ]
        print(f"  clocks: {'; '.join(skews)} (the others keep sim time)")
    if lk.trace:
        traced = sorted({tuple(r.link) for r in lk.trace})
        ts = [r.t for r in lk.trace]
        print(
            f"  trace: {len(lk.trace)} row(s) on {len(traced)} link(s), "
            f"from t = {min(ts):g} to {max(ts):g} s (each row holds until the link's next)"
        )
    if lk.medium:
        from world.medium import snr_range

        parts = []
        if lk.duplicate > 0.0:
            parts.append(f"duplicates {lk.duplicate:g}")
        if lk.line_of_sight != "off":
            how = "blocks" if lk.line_of_sight == "block" else f"costs {lk.obstacle_loss_db:g} dB"
            parts.append(f"line of sight: each of {len(sc.obstacles)} obstacle(s) {how}")
        if lk.pathloss != "none":
            parts.append(
                f"log-distance path loss: {lk.tx_power_dbm:g} dBm out, exponent "
                f"{lk.exponent:g}, {lk.ref_loss_db:g} dB at {lk.ref_distance:g} m, noise "
                f"{lk.noise_floor_dbm:g} dBm, SNR >= {lk.snr_min_db:g} dB (reach "
                f"{snr_range(lk):.4g} m without shadowing, 2 R0 = {2 * sc.region.R0:g}), "
                f"shadowing {lk.shadowing_db:g} dB over {lk.shadowing_distance:g} m"
            )
        if lk.air:
            from world.air import broadcast_bits

            bits = broadcast_bits(lk, max(sc.ids))
            load = len(sc.agents) * bits / (lk.bitrate * sc.run.dt)
            parts.append(
                f"air: {lk.bitrate:g} bit/s per radio, mac {lk.mac}, a broadcast "
                f"{bits // 8} bytes ({lk.header_bytes} of header) takes "
                f"{bits / lk.bitrate * 1e3:.3g} ms; every radio at once offers "
                f"{load:.3g} x the air of a step; queue {lk.queue}"
            )
        if lk.ber > 0.0:
            from world.air import broadcast_bits, packet_error_rate

            per = packet_error_rate(lk.ber, broadcast_bits(lk, max(sc.ids)))
            parts.append(f"bit errors {lk.ber:g} (a broadcast lost with PER {per:.3g})")
        print(f"  medium: {'; '.join(parts)}")
    from fleet.core.faults import FaultSchedule

    for f in FaultSchedule.for_scenario(sc).faults:
        until = "" if f.kind == "kill" else f" to step {f.end}"
        print(f"  faults[{f.index}]: {f.describe()} at step {f.start}{until}")
    warns = scenario_warnings(sc)
    warn(warns)
    print(f"  {len(warns)} warning(s)")
    return 0


def cmd_sim(args: argparse.Namespace) -> int:
    from fleet.core.config import load_scenario, scenario_warnings
    from fleet.core.wire import Summary
    from fleet.progress import SimProgress
    from fleet.record import viewer_sinks
    from fleet.record.keeping import KeepingRecorder
    from fleet.record.writer import default_record_path, make_parent
    from fleet.report import render, summarize
    from fleet.sim import choose_engine, engine_label, scalar_because, simulate

    stop_on_signals()
    sc = load_scenario(args.config)
    warn(scenario_warnings(sc))
    engine = choose_engine(sc, args.engine)  # --engine fast on what it cannot run: exit 2
    label = engine_label(engine)  # "fast (numba)", or the numpy fallback and why
    if engine == "fast" and not label.endswith("(numba)"):
        warn([f"engine {label}; the compiled kernels need it (pip install numba)"])
    if engine == "scalar" and args.engine == "auto" and (why := scalar_because(sc)):
        warn([f"engine scalar: the fast engine does not run {why}"])
    from agent.params import check_laws

    check_laws(sc)  # a law that cannot be loaded: exit 2, before a record is opened
    progress = SimProgress(args.quiet, sc)
    if args.live is None and (args.speed != 1.0 or args.no_wait):
        raise BadInputError("--speed and --no-wait pace a live run: add --live [PORT]")
    if args.live is not None and args.no_record:
        raise BadInputError("--live serves what the record holds: drop --no-record")
    if args.no_record:
        with progress.status:  # the live display taken down, however the run ends
            res = simulate(sc, None, progress, engine)
        progress.done(res)
        tol = sc.run.goal_tolerance
        reached = sum(e <= tol for e in res.final_errors)
        print(
            f"{sc.run.name}: {res.steps} steps ({res.reason}), {reached}/{len(sc.agents)} "
            f"agents at their goals, {res.monitor.counts['violation']} violation(s), "
            f"engine {label}; no record"
        )
        return 0 if res.ok else 1
    out = Path(args.out) if args.out else default_record_path(sc.run.name)
    make_parent(out)
    toml_text = Path(args.config).read_text(encoding="utf-8")
    with contextlib.ExitStack() as stack:
        stack.enter_context(progress.status)  # the live display taken down, however it ends
        live = None
        if args.live is not None:
            live = stack.enter_context(live_server(sc, args))
        rec = KeepingRecorder(
            out,
            sc,
            mode="sim",
            toml_text=toml_text,
            sinks=viewer_sinks(sc, live=live is not None),
            tap=live,
        )
        with rec:
            res = simulate(sc, rec, progress, engine)
            summary = Summary(
                steps=rec.steps,
                reason=res.reason,
                link_stats=res.link_stats,
                agents_lost=res.monitor.lost or None,
            )
            rec.finish(summary)
    progress.done(res)
    print(f"record: {out}")
    data = rec.record_data()  # what was written, kept: the report without reading it back
    if data is None:
        rep = print_report(out)
    else:
        rep = summarize(data)
        print(render(rep, data.events))
    return 0 if rep["ok"] else 1


def _robot_words(sc: Scenario, agent_id: int) -> str:
    """ ", a diff_drive robot (...)" for an agent that is not the paper's unicycle; and for
    a real robot in the loop, where its pose comes from and when it can run."""
    words = _model_words(sc, agent_id)
    if sc.agent(agent_id).external:
        words += (
            f"; EXTERNAL: a real robot, its pose from agent/{agent_id}/pose (within "
            f"network.pose_timeout = {sc.network.pose_timeout:g} s), its commands on "
            f"agent/{agent_id}/cmd; real time only (fleet up --clock realtime)"
        )
    return words


def _model_words(sc: Scenario, agent_id: int) -> str:
    r = sc.robot_of(agent_id)
    if r.model == "unicycle":
        return ""
    if r.model == "bicycle":
        return (
            f", a bicycle robot (wheelbase {r.wheelbase:g} m, steering at most {r.steer_max:g} "
            f"rad, at most {r.speed_max:g} m/s)"
        )
    if r.model == "double_integrator":
        return (
            f", a double_integrator robot (a point mass commanded by its acceleration: at most "
            f"{r.accel_max:g} m/s^2 and {r.speed_max:g} m/s)"
        )
    ramp = (
        f", wheel speeds change at most {r.wheel_accel_max:g} rad/s^2" if r.wheel_accel_max else ""
    )
    return (
        f", a {r.model} robot (wheels r = {r.wheel_radius:g} m, {r.axle_length:g} m apart, "
        f"at most {r.wheel_speed_max:g} rad/s: {r.top_speed:.3g} m/s"
        f"{ramp})"
    )


def cmd_compile(args: argparse.Namespace) -> int:
    """Each compiled loop of the fast engine run once, so that numba compiles and caches it
    now rather than in a user's first ``fleet sim``; says which it compiled and which it
    loaded. Without numba there is nothing to compile: it says why, exit 3."""
    from fleet.core.errors import MissingExtraError
    from fleet.sim import numba_problem

    if (why := numba_problem()) is not None:
        raise MissingExtraError(f"nothing to compile: numba cannot be imported: {why}")
    stop_on_signals()
    from fleet.fast.warm import compile_loops, compile_parallel, groups, wanted

    loops = wanted(args.threads)
    tty = sys.stdout.isatty()
    one = len(groups(loops, args.jobs)) == 1
    back = "\r\033[K" if tty and one else ""  # the start of the line, cleared

    def started(name: str) -> None:
        if back:  # the line the result overwrites
            print(f"{name}: compiling, or loading from the cache ...", end="", flush=True)

    built_all = compile_loops(loops, started) if one else compile_parallel(loops, args.jobs)
    for built in built_all:
        how = "compiled" if built.compiled else "in the cache"
        print(f"{back}{built.name}: {how} ({built.seconds:.1f} s)", flush=True)
    return 0
