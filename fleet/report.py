"""``fleet report``: a summary computed from the record's own data (not from its summary
message), so that it works on a record that was never finished too."""

from __future__ import annotations

import math
from typing import Any

from fleet.record import RecordData


def _min(values: list[float]) -> float | None:
    return min(values) if values else None


def summarize(rec: RecordData) -> dict[str, Any]:
    """The report as one JSON-able dict (the ``--json`` output)."""
    sc = rec.config["scenario"]
    ids = rec.ids
    tol = float(sc["run"]["goal_tolerance"])
    goals = [a["goal"] for a in sc["agents"]]
    last = rec.steps[-1] if rec.steps else None
    agents = []
    for n, i in enumerate(ids):
        if last is None:
            err = math.hypot(sc["agents"][n]["start"][0] - goals[n][0], sc["agents"][n]["start"][1] - goals[n][1])
        else:
            err = math.hypot(last["x"][n] - goals[n][0], last["y"][n] - goals[n][1])
        agents.append({"id": i, "final_error": err, "reached": err <= tol})
    min_a: list[float] = []
    min_o: list[float] = []
    min_r: list[float] = []
    for s in rec.steps:
        if s["c_agents"]:
            min_a.append(min(s["c_agents"]))
        if s["c_obstacles"]:
            min_o.append(min(s["c_obstacles"]))
        if s["c_region"]:
            min_r.append(min(s["c_region"]))
    kinds: dict[str, int] = {}
    for e in rec.events:
        kinds[e["kind"]] = kinds.get(e["kind"], 0) + 1
    out: dict[str, Any] = {
        "agents": agents,
        "min_c_agents": _min(min_a),
        "min_c_obstacles": _min(min_o),
        "min_c_region": _min(min_r),
        "violations": kinds.get("violation", 0),
        "link_drops": kinds.get("link_drop", 0),
        "steps": len(rec.steps),
        "t_end": last["t"] if last else 0.0,
        "events": kinds,
        "mode": rec.config.get("mode", ""),
        "clock": rec.config.get("clock", "") or "",
        "complete": rec.complete,
        "reason": (rec.summary or {}).get("reason", "unfinished" if not rec.complete else ""),
        "ok": all(a["reached"] for a in agents) and kinds.get("violation", 0) == 0,
    }
    if rec.summary:
        for key in ("malformed", "rtf", "late", "wall_s"):
            if key in rec.summary:
                out[key] = rec.summary[key]
    if rec.raw_counts:
        out["raw_messages"] = sum(rec.raw_counts.values())
    return out


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def render(rep: dict[str, Any], events: list[dict[str, Any]] | None = None) -> str:
    """A readable summary of :func:`summarize`'s output."""
    lines = []
    state = "complete" if rep["complete"] else "UNFINISHED (recovered)"
    lines.append(
        f"run: {rep['mode'] or '?'}{'/' + rep['clock'] if rep['clock'] else ''}, {rep['steps']} steps, "
        f"t_end = {rep['t_end']:.3f} s, record {state}, {rep['reason'] or 'no reason recorded'}"
    )
    lines.append("agent  final_error  reached")
    for a in rep["agents"]:
        lines.append(f"{a['id']:>5}  {a['final_error']:>11.4g}  {'yes' if a['reached'] else 'NO'}")
    lines.append(
        f"min c: agents {_fmt(rep['min_c_agents'])}, obstacles {_fmt(rep['min_c_obstacles'])}, "
        f"region {_fmt(rep['min_c_region'])}"
    )
    lines.append(f"violations: {rep['violations']}   link drops: {rep['link_drops']}")
    other = {k: v for k, v in rep["events"].items() if k not in ("violation", "link_drop")}
    if other:
        lines.append("other events: " + ", ".join(f"{k} {v}" for k, v in sorted(other.items())))
    for key in ("rtf", "late", "malformed", "raw_messages"):
        if key in rep:
            lines.append(f"{key}: {rep[key]}")
    if events:
        shown = [e for e in events if e["kind"] in ("violation", "link_drop", "agent_lost", "command_missing")]
        for e in shown[:20]:
            who = "-".join(str(a) for a in e["agents"])
            lines.append(f"  step {e['step']:>6} t={e['t']:.3f}s {e['kind']} {who}: {e['detail']}")
        if len(shown) > 20:
            lines.append(f"  ... {len(shown) - 20} more")
    lines.append("result: " + ("OK" if rep["ok"] else "FAILED (a goal missed or a violation)"))
    return "\n".join(lines)
