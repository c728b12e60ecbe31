"""``fleet report``: a summary of a record, from its summary message and its events (which is
what a record of 10,000 agents can be reported from in little memory), or, for a record that
was never finished (no summary), from its steps: the same numbers either way."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from fleet.core.wire import Event
from fleet.record.reader import RecordData

#: event kinds the readable report lists one by one
LISTED_EVENTS = (
    "violation",
    "link_drop",
    "agent_lost",
    "command_missing",
    "agent_rejoined",
    "steps_missed",
)


def _opt(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _numbers(rec: RecordData) -> tuple[int, float, list[tuple[float, float]], list[Any], int]:
    """steps, t_end, the last positions, the least c (agents, obstacles, region; None: none)
    and the NaN count: from the summary when it has them, else from the steps."""
    sc = rec.scenario
    starts = [(a.start[0], a.start[1]) for a in sc.agents]
    summary = rec.summary
    if summary is not None and (summary.t_end is not None or summary.steps == 0):
        pos = starts
        if summary.final_x is not None and summary.final_y is not None:
            pos = [
                (math.nan if x is None else x, math.nan if y is None else y)
                for x, y in zip(summary.final_x, summary.final_y, strict=True)
            ]
        mins = [summary.min_c_agents, summary.min_c_obstacles, summary.min_c_region]
        return summary.steps, summary.t_end or 0.0, pos, mins, summary.nonfinite_c or 0
    steps = rec.steps
    if not len(steps):
        return 0, 0.0, starts, [None, None, None], 0
    last = steps[-1]
    pos = list(zip(last.x, last.y, strict=True))
    lows = steps.lows
    mins = [
        _opt(float(arr.min())) if arr.shape[0] else None
        for arr in (lows.agents, lows.obstacles, lows.region)
    ]
    return int(lows.k.shape[0]), last.t, pos, mins, int(lows.nonfinite.sum())


def summarize(rec: RecordData) -> dict[str, Any]:
    """The report as one JSON-able dict (the ``--json`` output).

    Keys: ``agents`` (``id``, ``final_error``, ``reached``), ``min_c_agents``,
    ``min_c_obstacles``, ``min_c_region`` (over the agents with ``proximity = true``; None
    when there is no such constraint),
    ``violations``, ``link_drops``, ``steps``, ``t_end``, ``events`` (count per kind), ``mode``,
    ``clock``, ``complete``, ``reason``, ``ok``; and, when they apply, ``malformed``, ``rtf``,
    ``late``, ``wall_s``, ``world_k``, ``missing_steps`` (inclusive ranges of the steps a
    networked record never received; from the summary message), ``raw_messages``,
    ``skipped``, ``nonfinite_c`` (per-agent least values that were NaN);
    ``violations_by_data`` (violations between agents by what they were seen with:
    ``fresh``, ``stale``, ``missing`` or ``unheard`` data; ``static`` for an obstacle or the
    disc O) and ``link_stats`` (:func:`link_stats`). Every value is finite or None, so the
    JSON is strict.
    """
    sc = rec.scenario
    tol = sc.run.goal_tolerance
    steps, t_end, pos, mins, nonfinite = _numbers(rec)
    agents: list[dict[str, Any]] = []
    for a, (x, y) in zip(sc.agents, pos, strict=True):
        err = math.hypot(x - a.goal[0], y - a.goal[1])
        if math.isfinite(err):
            agents.append({"id": a.id, "final_error": err, "reached": err <= tol})
        else:  # a broken position: JSON cannot hold NaN, and it reached nothing
            agents.append({"id": a.id, "final_error": None, "reached": False})
    kinds: dict[str, int] = {}
    by_data: dict[str, int] = {}
    for e in rec.events:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
        if e.kind == "violation":
            what = e.data or ("static" if len(e.agents) == 1 else "fresh")
            by_data[what] = by_data.get(what, 0) + 1
    summary = rec.summary
    out: dict[str, Any] = {
        "agents": agents,
        "min_c_agents": mins[0],
        "min_c_obstacles": mins[1],
        "min_c_region": mins[2],
        "violations": kinds.get("violation", 0),
        "link_drops": kinds.get("link_drop", 0),
        "steps": steps,
        "t_end": t_end,
        "events": kinds,
        "mode": rec.config.mode,
        "clock": rec.config.clock,
        "complete": rec.complete,
        "reason": summary.reason if summary else ("unfinished" if not rec.complete else ""),
        "ok": all(a["reached"] for a in agents) and kinds.get("violation", 0) == 0,
    }
    out["violations_by_data"] = by_data
    out["link_stats"] = link_stats(rec)
    if summary is not None:
        for key in ("malformed", "rtf", "late", "wall_s", "world_k", "missing_steps"):
            value = getattr(summary, key)
            if value is not None:
                out[key] = value
    if rec.raw_counts:
        out["raw_messages"] = sum(rec.raw_counts.values())
    if rec.skipped:
        out["skipped"] = rec.skipped
    if nonfinite:
        out["nonfinite_c"] = nonfinite
    return out


def link_stats(rec: RecordData) -> list[dict[str, Any]]:
    """Per link: the radio's counts (from the summary) and the ages of the positions used.

    ``[{"link": [i, j], "sent", "delivered", "lost", "blocked", "loss_rate", "mean_age",
    "max_age", "blocked_los", "duplicated", "mean_snr_db", "collided", "corrupted",
    "queued_drop", "mean_delay"}]`` (the last seven: the medium and the air,
    docs/radio-and-faults.md#the-medium), for the links that were allowed and in range at
    some step; none in a record that was never finished (the summary holds them, the steps
    hold no per-link data)."""
    summary = rec.summary
    if summary is not None and summary.link_stats is not None:
        out = []
        for st in summary.link_stats:
            tried = st.delivered + st.lost
            out.append(
                {
                    "link": list(st.link),
                    "sent": st.sent,
                    "delivered": st.delivered,
                    "lost": st.lost,
                    "blocked": st.blocked,
                    "loss_rate": st.lost / tried if tried else None,
                    "mean_age": st.mean_age,
                    "max_age": st.max_age,
                    "blocked_los": st.blocked_los,
                    "duplicated": st.duplicated,
                    "mean_snr_db": st.mean_snr_db,
                    "collided": st.collided,
                    "corrupted": st.corrupted,
                    "queued_drop": st.queued_drop,
                    "mean_delay": st.mean_delay,
                }
            )
        return out
    return []  # a record never finished: the steps hold no per-link data


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def render(rep: dict[str, Any], events: Sequence[Event] = ()) -> str:
    """A readable summary of :func:`summarize`'s output."""
    lines = []
    state = "complete" if rep["complete"] else "UNFINISHED (recovered)"
    clock = "/" + rep["clock"] if rep["clock"] else ""
    lines.append(
        f"run: {rep['mode'] or '?'}{clock}, {rep['steps']} steps, "
        f"t_end = {rep['t_end']:.3f} s, record {state}, {rep['reason'] or 'no reason recorded'}"
    )
    lines.append("agent  final_error  reached")
    for a in rep["agents"]:
        reached = "yes" if a["reached"] else "NO"
        lines.append(f"{a['id']:>5}  {_fmt(a['final_error']):>11}  {reached}")
    lines.append(
        f"min c: agents {_fmt(rep['min_c_agents'])}, obstacles {_fmt(rep['min_c_obstacles'])}, "
        f"region {_fmt(rep['min_c_region'])}"
    )
    lines.append(f"violations: {rep['violations']}   link drops: {rep['link_drops']}")
    if rep.get("violations_by_data"):
        lines.append(
            "violations by data: "
            + ", ".join(f"{k} {v}" for k, v in sorted(rep["violations_by_data"].items()))
        )
    every = rep.get("link_stats", [])
    medium = any(
        st.get("blocked_los") or st.get("duplicated") or st.get("mean_snr_db") is not None
        for st in every
    )
    air = any(st.get("mean_delay") is not None for st in every)
    stats = [
        st
        for st in every
        if st["lost"]
        or st["blocked"]
        or st["max_age"]
        or st.get("blocked_los")
        or st.get("duplicated")
        or st.get("collided")
        or st.get("corrupted")
        or st.get("queued_drop")
    ]
    if stats:
        head = "link     sent  delivered   lost  blocked  mean_age  max_age"
        head += "  los_blocked  duplicated  mean_snr_dB" if medium else ""
        head += "  collided  corrupted  queue_drop  mean_delay" if air else ""
        lines.append(head)
        for st in stats[:12]:
            row = (
                f"{st['link'][0]:>3}<-{st['link'][1]:<3}{st['sent'] or 0:>6}"
                f" {st['delivered'] or 0:>10} {st['lost'] or 0:>6} {st['blocked'] or 0:>8}"
                f"  {_fmt(st['mean_age']):>8}"
                f"  {_fmt(st['max_age']):>7}"
            )
            if medium:
                row += (
                    f"  {st.get('blocked_los') or 0:>11}  {st.get('duplicated') or 0:>10}"
                    f"  {_fmt(st.get('mean_snr_db')):>11}"
                )
            if air:
                row += (
                    f"  {st.get('collided') or 0:>8}  {st.get('corrupted') or 0:>9}"
                    f"  {st.get('queued_drop') or 0:>10}  {_fmt(st.get('mean_delay')):>10}"
                )
            lines.append(row)
        if len(stats) > 12:
            lines.append(f"  ... {len(stats) - 12} more links")
    other = {k: v for k, v in rep["events"].items() if k not in ("violation", "link_drop")}
    if other:
        lines.append("other events: " + ", ".join(f"{k} {v}" for k, v in sorted(other.items())))
    if "rtf" in rep and isinstance(rep["rtf"], int | float):
        lines.append(f"real-time factor: {rep['rtf']:.3g}   late commands: {rep.get('late', 0)}")
    bad = rep.get("malformed")
    if isinstance(bad, int):
        lines.append(f"malformed messages dropped: {bad}")
    elif isinstance(bad, dict):
        agents = bad.get("agents") or {}
        per_agent = ", ".join(f"{i}: {n}" for i, n in agents.items()) or "none reported"
        lines.append(
            f"malformed messages dropped: supervisor {bad.get('supervisor')}, "
            f"world {bad.get('world')}, agents {{{per_agent}}}"
        )
    if rep.get("missing_steps"):
        gaps = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in rep["missing_steps"])
        lines.append(f"missing steps: {gaps} (the supervisor was out of touch with the world)")
    for key in ("raw_messages", "skipped", "nonfinite_c"):
        if key in rep:
            lines.append(f"{key.replace('_', ' ')}: {rep[key]}")
    if events:
        shown = [e for e in events if e.kind in LISTED_EVENTS]
        for e in shown[:20]:
            who = "-".join(str(a) for a in e.agents)
            lines.append(f"  step {e.step:>6} t={e.t:.3f}s {e.kind} {who}: {e.detail}")
        if len(shown) > 20:
            lines.append(f"  ... {len(shown) - 20} more")
    lines.append("result: " + ("OK" if rep["ok"] else "FAILED (a goal missed or a violation)"))
    if not rep["complete"]:
        lines.append("note: the record was never finished; it holds the steps up to its last flush")
    return "\n".join(lines)
