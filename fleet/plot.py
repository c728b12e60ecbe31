"""``fleet plot``: the paper's two figures, drawn from a record.

* ``paths.png`` (Fig. 1): each agent's path, its start and goal, its disc at the start and at
  the end, every obstacle as a filled disc and the connectivity disc O as a black circle, all to
  scale (equal aspect). Violations are marked where they happened.
* ``constraints.png`` (Fig. 2): every collision constraint over time, agent pairs c_ij (eq. 2)
  and agent-obstacle pairs (Remark 2), with the zero line; a second panel shows the same curves
  on a symmetric-log axis, so that the margin near zero stays visible. Violations are marked.

Figures are drawn on matplotlib's Agg canvas directly (``Figure`` + ``FigureCanvasAgg``), never
through ``pyplot``: no display, no global backend switch, nothing left open. Only ``fleet plot``
imports this module; the simulation core never does.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from fleet.core.errors import BadInputError, RecordError
from fleet.core.record import RecordData, read_record

PATHS_PNG = "paths.png"
CONSTRAINTS_PNG = "constraints.png"
DPI = 120
#: above this many curves the constraints legend names only the closest calls
LEGEND_MAX = 16


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["tab20"] if n <= 20 else colormaps["turbo"]
    if n <= 20:
        return [cmap(k) for k in range(n)]
    return [cmap(k / max(1, n - 1)) for k in range(n)]


def _arrays(rec: RecordData) -> dict[str, np.ndarray[Any, Any]]:
    steps = rec.steps
    return {
        "t": np.array([s["t"] for s in steps], dtype=float),
        "x": np.array([s["x"] for s in steps], dtype=float).reshape(len(steps), -1),
        "y": np.array([s["y"] for s in steps], dtype=float).reshape(len(steps), -1),
        "c_agents": np.array([s["c_agents"] for s in steps], dtype=float).reshape(len(steps), -1),
        "c_obstacles": np.array([s["c_obstacles"] for s in steps], dtype=float).reshape(
            len(steps), -1
        ),
    }


def _violations(rec: RecordData) -> list[dict[str, Any]]:
    return [e for e in rec.events if e.get("kind") == "violation"]


def _title(rec: RecordData) -> str:
    name = rec.config["scenario"]["run"].get("name", "")
    state = "" if rec.complete else ", record unfinished"
    return f"{name} ({rec.config.get('mode', '?')}{state})"


def _draw_paths(rec: RecordData, a: dict[str, np.ndarray[Any, Any]], fig: Figure) -> None:
    sc = rec.config["scenario"]
    ids = rec.ids
    ax: Axes = fig.add_subplot(1, 1, 1)
    cx, cy = sc["region"]["center"]
    r0 = float(sc["region"]["R0"])
    ax.add_patch(Circle((cx, cy), r0, fill=False, edgecolor="black", linewidth=1.6, zorder=1))
    handles: list[Any] = [
        Line2D([], [], color="black", linewidth=1.6, label=f"disc O (R0 = {r0:g})")
    ]
    for m, ob in enumerate(sc.get("obstacles", [])):
        ox, oy = ob["center"]
        ax.add_patch(
            Circle(
                (ox, oy), ob["radius"], facecolor="0.45", edgecolor="black", linewidth=0.8, zorder=2
            )
        )
        ax.annotate(
            f"obs {m}",
            (ox, oy - ob["radius"]),
            xytext=(0, -3),
            textcoords="offset points",
            ha="center",
            va="top",
            fontsize=8,
            color="0.25",
        )
    if sc.get("obstacles"):
        handles.append(
            Line2D(
                [],
                [],
                marker="o",
                linestyle="",
                markersize=9,
                markerfacecolor="0.45",
                markeredgecolor="black",
                label="obstacle",
            )
        )
    colours = _colours(len(ids))
    for n, i in enumerate(ids):
        ag = sc["agents"][n]
        col = colours[n]
        rad = float(ag.get("radius", 0.0))
        xs, ys = a["x"][:, n], a["y"][:, n]
        role = " (leader)" if ag.get("role") == "leader" else ""
        (line,) = ax.plot(xs, ys, color=col, linewidth=1.6, label=f"agent {i}{role}", zorder=4)
        handles.append(line)
        sx, sy = ag["start"]
        gx, gy = ag["goal"]
        ax.add_patch(
            Circle(
                (sx, sy), rad, fill=False, edgecolor=col, linestyle="--", linewidth=1.0, zorder=3
            )
        )
        ax.add_patch(
            Circle((xs[-1], ys[-1]), rad, facecolor=col, edgecolor=col, alpha=0.35, zorder=3)
        )
        ax.plot([sx], [sy], marker="o", markersize=4, color=col, zorder=5)
        ax.plot([gx], [gy], marker="x", markersize=9, markeredgewidth=2.0, color=col, zorder=5)
        # the id beside the start, pushed away from the goal so it does not sit on the path
        ux, uy = sx - gx, sy - gy
        norm = math.hypot(ux, uy) or 1.0
        ax.annotate(
            str(i),
            (sx, sy),
            xytext=(13 * ux / norm, 13 * uy / norm),
            textcoords="offset points",
            ha="center",
            va="center",
            fontsize=10,
            fontweight="bold",
            color=col,
            zorder=6,
        )
    handles.append(
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            color="0.3",
            markersize=4,
            label="start (dashed: agent's disc)",
        )
    )
    handles.append(
        Line2D(
            [],
            [],
            marker="x",
            linestyle="",
            color="0.3",
            markersize=8,
            markeredgewidth=2.0,
            label="goal",
        )
    )
    handles.append(
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            color="0.3",
            alpha=0.35,
            markersize=9,
            label="final position (agent's disc)",
        )
    )
    index = {int(s["step"]): k for k, s in enumerate(rec.steps)}
    vx: list[float] = []
    vy: list[float] = []
    for e in _violations(rec):
        k = index.get(int(e["step"]))
        if k is None:
            continue
        for i in e.get("agents", []):
            if i in ids:
                n = ids.index(i)
                vx.append(float(a["x"][k, n]))
                vy.append(float(a["y"][k, n]))
    if vx:
        ax.plot(
            vx,
            vy,
            linestyle="",
            marker="X",
            markersize=11,
            color="red",
            markeredgecolor="black",
            zorder=7,
        )
        handles.append(
            Line2D(
                [],
                [],
                linestyle="",
                marker="X",
                markersize=10,
                color="red",
                markeredgecolor="black",
                label=f"violation ({len(_violations(rec))})",
            )
        )
    _limits(ax, sc, a)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"Agent paths (Fig. 1): {_title(rec)}")
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)


def _limits(ax: Axes, sc: dict[str, Any], a: dict[str, np.ndarray[Any, Any]]) -> None:
    """The whole disc O, as in Fig. 1, unless it dwarfs everything in it: then the view frames
    the paths, starts, goals and obstacles, and says that O extends beyond it."""
    cx, cy = sc["region"]["center"]
    r0 = float(sc["region"]["R0"])
    xs = [a["x"].ravel()]
    ys = [a["y"].ravel()]
    for ag in sc["agents"]:
        rad = float(ag.get("radius", 0.0))
        for px, py in (ag["start"], ag["goal"]):
            xs.append(np.array([px - rad, px + rad]))
            ys.append(np.array([py - rad, py + rad]))
    for ob in sc.get("obstacles", []):
        (ox, oy), rad = ob["center"], float(ob["radius"])
        xs.append(np.array([ox - rad, ox + rad]))
        ys.append(np.array([oy - rad, oy + rad]))
    cx_all = np.concatenate(xs)
    cy_all = np.concatenate(ys)
    cx_all = cx_all[np.isfinite(cx_all)]
    cy_all = cy_all[np.isfinite(cy_all)]
    span = max(float(np.ptp(cx_all)), float(np.ptp(cy_all)), 1e-9)
    if 2.0 * r0 > 3.0 * span:
        pad = 0.15 * span
        note = f"disc O (R0 = {r0:g}, centre ({cx:g}, {cy:g})) extends beyond this view"
        ax.text(
            0.01,
            0.01,
            note,
            transform=ax.transAxes,
            fontsize=8,
            color="0.3",
            ha="left",
            va="bottom",
        )
    else:
        cx_all = np.concatenate([cx_all, [cx - r0, cx + r0]])
        cy_all = np.concatenate([cy_all, [cy - r0, cy + r0]])
        pad = 0.04 * max(float(np.ptp(cx_all)), float(np.ptp(cy_all)))
    ax.set_xlim(float(cx_all.min()) - pad, float(cx_all.max()) + pad)
    ax.set_ylim(float(cy_all.min()) - pad, float(cy_all.max()) + pad)


def _series(rec: RecordData, a: dict[str, np.ndarray[Any, Any]]) -> list[tuple[str, str, Any]]:
    """(label, kind, values) for every collision constraint, in layout order."""
    lay = rec.layout
    out: list[tuple[str, str, Any]] = []
    for k, (i, j) in enumerate(lay["agent_pairs"]):
        out.append((f"$c_{{{i},{j}}}$", "agents", a["c_agents"][:, k]))
    for k, (i, m) in enumerate(lay["obstacle_pairs"]):
        out.append((f"$c_{{{i},\\mathrm{{obs}}\\,{m}}}$", "obstacle", a["c_obstacles"][:, k]))
    return out


def _finite_min(v: Any) -> float:
    f = v[np.isfinite(v)]
    return float(f.min()) if f.size else math.inf


def _draw_constraints(rec: RecordData, a: dict[str, np.ndarray[Any, Any]], fig: Figure) -> None:
    t = a["t"]
    series = _series(rec, a)
    top: Axes = fig.add_subplot(2, 1, 1)
    low: Axes = fig.add_subplot(2, 1, 2, sharex=top)
    colours = _colours(len(series))
    mins = [_finite_min(v) for _, _, v in series]
    if len(series) <= LEGEND_MAX:
        named = set(range(len(series)))
    else:
        named = set(sorted(range(len(series)), key=lambda k: mins[k])[:8])
    lines: list[Any] = []
    for k, (label, kind, v) in enumerate(series):
        style = "-" if kind == "agents" else "--"
        for ax in (top, low):
            (ln,) = ax.plot(
                t,
                v,
                linestyle=style,
                linewidth=1.3,
                color=colours[k],
                label=label if k in named else "_nolegend_",
            )
        if k in named:
            lines.append(ln)
    for ax in (top, low):
        ax.axhline(0.0, color="black", linewidth=1.0, zorder=1)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.set_ylabel("c")
    viol = _violations(rec)
    for n, e in enumerate(viol):
        for ax in (top, low):
            ax.axvline(
                float(e["t"]),
                color="red",
                linestyle=":",
                linewidth=1.2,
                zorder=2,
                label="_nolegend_",
            )
        if e.get("value") is not None and n < 200:
            for ax in (top, low):
                ax.plot(
                    [float(e["t"])],
                    [float(e["value"])],
                    marker="X",
                    markersize=9,
                    color="red",
                    markeredgecolor="black",
                    linestyle="",
                    zorder=6,
                )
    handles: list[Any] = list(lines)
    if viol:
        handles.append(
            Line2D(
                [],
                [],
                color="red",
                linestyle=":",
                marker="X",
                markeredgecolor="black",
                label=f"violation ({len(viol)})",
            )
        )
    handles.append(Line2D([], [], color="black", linewidth=1.0, label="c = 0"))
    if len(series) > LEGEND_MAX:
        handles.append(Line2D([], [], linestyle="", label=f"(+{len(series) - 8} more curves)"))
    # near zero: linear within about a decade of the closest call, logarithmic above
    finite = [m for m in mins if math.isfinite(m)]
    closest = min(finite) if finite else 1.0
    mag = abs(closest) if closest != 0.0 else 1e-3
    linthresh = min(1.0, max(1e-6, 10.0 ** math.floor(math.log10(mag))))
    low.set_yscale("symlog", linthresh=linthresh)
    if finite:
        hi = max(float(np.nanmax(v[np.isfinite(v)])) for _, _, v in series if np.isfinite(v).any())
        lo = -linthresh if closest >= 0.0 else 2.0 * closest
        low.set_ylim(lo, 1.5 * max(hi, linthresh))
    low.set_xlabel("t [s]")
    low.set_title(f"symmetric-log axis (linear below |c| = {linthresh:g})", fontsize=9)
    notes = []
    for kind, word in (("agents", "agent pairs"), ("obstacle", "agent-obstacle")):
        ks = [k for k, s in enumerate(series) if s[1] == kind and math.isfinite(mins[k])]
        if ks:
            kmin = min(ks, key=lambda k: mins[k])
            tmin = float(t[int(np.nanargmin(series[kmin][2]))])
            notes.append(f"min over {word}: {mins[kmin]:.4g} ({series[kmin][0]}, t = {tmin:.2f} s)")
    if not series:
        notes.append("no collision constraints (one agent, no obstacle)")
    top.text(
        0.99,
        0.97,
        "\n".join(notes),
        transform=top.transAxes,
        ha="right",
        va="top",
        fontsize=8,
        bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.85},
    )
    top.set_title(
        f"Collision constraints over time (Fig. 2): {_title(rec)}\n"
        "solid: agent pairs $c_{ij}$ (eq. 2); dashed: agent-obstacle (Remark 2)",
        fontsize=10,
    )
    top.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
    )


def _out_dir(out_dir: Path) -> Path:
    if out_dir.exists() and not out_dir.is_dir():
        raise BadInputError(f"--out: {str(out_dir)!r} exists and is not a directory")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise BadInputError(
            f"--out: cannot create directory {str(out_dir)!r}: {err.strerror or err}"
        ) from None
    return out_dir


def _save(fig: Figure, path: Path) -> Path:
    FigureCanvasAgg(fig)
    try:
        fig.savefig(path, dpi=DPI, format="png", bbox_inches="tight", pad_inches=0.15)
    except OSError as err:
        raise BadInputError(f"--out: cannot write {str(path)!r}: {err.strerror or err}") from None
    return path


def plot_record(record_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Draw ``paths.png`` and ``constraints.png`` for a record into ``out_dir`` (created if
    needed). Returns the two paths.

    Raises :class:`RecordError` when the record is missing, not a fleet record or holds no step,
    and :class:`BadInputError` when ``out_dir`` cannot be created or written.
    """
    rec = read_record(record_path)
    if not rec.steps:
        raise RecordError(f"RUN: {str(record_path)!r} holds no step to plot")
    out = _out_dir(Path(out_dir))
    a = _arrays(rec)
    fig = Figure(figsize=(8.5, 7.0), layout="constrained")
    _draw_paths(rec, a, fig)
    paths = _save(fig, out / PATHS_PNG)
    fig = Figure(figsize=(10.0, 8.0), layout="constrained")
    _draw_constraints(rec, a, fig)
    cons = _save(fig, out / CONSTRAINTS_PNG)
    return [paths, cons]
