"""``fleet plot``: the paper's two figures, drawn from a record.

* ``paths.png`` (Fig. 1): each agent's path, its start and goal, its disc at the start and at
  the end, every obstacle as a filled disc and the connectivity disc O as a black circle, all to
  scale (equal aspect). Violations are marked where they happened.
* ``constraints.png`` (Fig. 2): every collision constraint over time, agent pairs c_ij (eq. 2)
  and agent-obstacle pairs (Remark 2), with the zero line; a second panel shows the same curves
  on a symmetric-log axis, so that the margin near zero stays visible. Violations are marked.

Everything drawn comes from the typed record (:class:`~fleet.record.reader.RecordData`): the
geometry (disc O, obstacles, starts, goals, radii, roles) from its validated scenario, the
trajectories and constraint values from its steps, the violations from its events. Nothing
here supplies a default of its own.

:func:`paths_figure` and :func:`constraints_figure` return the matplotlib ``Figure`` (so that
its artists can be inspected); :func:`plot_record` reads a record and saves both. The main
artists carry a ``gid`` naming what they show (see the ``GID_*`` constants).

Figures are drawn on matplotlib's Agg canvas directly (``Figure`` + ``FigureCanvasAgg``), never
through ``pyplot``: no display, no global backend switch, nothing left open. Only ``fleet plot``
imports this module; the simulation core never does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch, Polygon

from fleet.core.config import AgentConfig, Scenario
from fleet.core.errors import BadInputError, RecordError
from fleet.core.robots import Box, body_boxes, box_corners
from fleet.core.wire import Event
from fleet.html import read_sampled
from fleet.record.reader import RecordData
from fleet.report import link_stats

PATHS_PNG = "paths.png"
CONSTRAINTS_PNG = "constraints.png"
LYAPUNOV_PNG = "lyapunov.png"
COMMANDS_PNG = "commands.png"
LINKS_PNG = "links.png"
DPI = 120
#: above this many curves the constraints legend names only the closest calls
LEGEND_MAX = 16
#: the event kind that is marked in both figures
VIOLATION = "violation"

# ``gid`` of the artists a figure is made of; ``{}`` is an agent id, an obstacle index or a pair
GID_REGION = "region"  # the disc O
GID_OBSTACLE = "obstacle:{}"  # obstacle m
GID_PATH = "path:{}"  # agent i's path
GID_START = "start:{}"  # agent i's start marker
GID_GOAL = "goal:{}"  # agent i's goal marker
GID_START_DISC = "start-disc:{}"  # agent i's disc at its start
GID_END_DISC = "end-disc:{}"  # agent i's disc at its last recorded position
GID_END_BODY = "end-body:{}"  # agent i's body there (fleet.core.robots.body_boxes)
GID_VIOLATIONS = "violations"  # where the agents of each violation were, at its step
GID_LEAST = "c-least:{}"  # agent i's least c_ij over the other agents
GID_LEAST_OBSTACLE = "c-least-obs:{}"  # agent i's least c over the obstacles
GID_ZERO = "zero"  # the line c = 0
GID_VIOLATION_TIME = "violation-time"  # a violation's time
GID_VIOLATION_VALUE = "violation-value"  # a violation's constraint value

Floats = npt.NDArray[np.float64]


#: constraints.png draws at most this many agents' curves (those whose least c is lowest)
SERIES_MAX = 40


@dataclass(frozen=True)
class _Arrays:
    """The record's steps as arrays: one row a step, one column an agent."""

    t: Floats
    x: Floats
    y: Floats
    theta: Floats
    c_agents: Floats  # each agent's least c_ij over the other agents
    c_obstacles: Floats  # each agent's least c over the obstacles


def _arrays(rec: RecordData) -> _Arrays:
    steps = rec.steps
    if not len(steps):
        where = f"{rec.path!r}" if rec.path else "the record"
        raise RecordError(f"RUN: {where} holds no step to plot")
    return _Arrays(
        t=steps.t,
        x=steps.x,
        y=steps.y,
        theta=steps.theta,
        c_agents=steps.min_c_agents,
        c_obstacles=steps.min_c_obstacles,
    )


def _row_at(rec: RecordData, k: int) -> int | None:
    """The row of step k, or of the last step read before it (a record read at every s-th
    step), None before the first."""
    row = int(np.searchsorted(rec.steps.k, k, side="right")) - 1
    return row if row >= 0 else None


def _colours(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["tab20"] if n <= 20 else colormaps["turbo"]
    if n <= 20:
        return [cmap(k) for k in range(n)]
    return [cmap(k / max(1, n - 1)) for k in range(n)]


def _violations(rec: RecordData) -> list[Event]:
    return [e for e in rec.events if e.kind == VIOLATION]


def _title(rec: RecordData) -> str:
    state = "" if rec.complete else ", record unfinished"
    return f"{rec.scenario.run.name} ({rec.config.mode}{state})"


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)  # the Agg canvas, attached to this figure only
    return fig


def _draw_region_and_obstacles(ax: Axes, sc: Scenario, handles: list[Any]) -> None:
    """The disc O and the obstacles, labelled, with their legend entries."""
    cx, cy = sc.region.center
    r0 = sc.region.R0
    ax.add_patch(
        Circle((cx, cy), r0, fill=False, edgecolor="black", linewidth=1.6, zorder=1, gid=GID_REGION)
    )
    handles.append(Line2D([], [], color="black", linewidth=1.6, label=f"disc O (R0 = {r0:g})"))
    for m, ob in enumerate(sc.obstacles):
        ox, oy = ob.center
        ax.add_patch(
            Circle(
                (ox, oy),
                ob.radius,
                facecolor="0.45",
                edgecolor="black",
                linewidth=0.8,
                zorder=2,
                gid=GID_OBSTACLE.format(m),
            )
        )
        ax.annotate(
            f"obs {m}",
            (ox, oy - ob.radius),
            xytext=(0, -3),
            textcoords="offset points",
            ha="center",
            va="top",
            fontsize=8,
            color="0.25",
        )
    if sc.obstacles:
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


def _draw_agent(
    ax: Axes, ag: AgentConfig, xs: Any, ys: Any, col: Any, end: tuple[float, list[Box]] = (0, [])
) -> Any:
    """One agent: its path, its disc at the start (dashed) and at the end (with its body, at
    its last heading: ``end``), its start, its goal and its id; returns the path's line (for
    the legend)."""
    i, rad = ag.id, ag.radius
    role = " (leader)" if ag.role == "leader" else ""
    (line,) = ax.plot(
        xs, ys, color=col, linewidth=1.6, label=f"agent {i}{role}", zorder=4, gid=GID_PATH.format(i)
    )
    sx, sy = ag.start
    gx, gy = ag.goal
    ax.add_patch(
        Circle(
            (sx, sy),
            rad,
            fill=False,
            edgecolor=col,
            linestyle="--",
            linewidth=1.0,
            zorder=3,
            gid=GID_START_DISC.format(i),
        )
    )
    ax.add_patch(
        Circle(
            (float(xs[-1]), float(ys[-1])),
            rad,
            facecolor=col,
            edgecolor=col,
            alpha=0.35,
            zorder=3,
            gid=GID_END_DISC.format(i),
        )
    )
    theta, boxes = end
    x, y = float(xs[-1]), float(ys[-1])
    for box in boxes if math.isfinite(x + y + theta) else []:
        corners = box_corners(x, y, theta, box)
        ax.add_patch(Polygon(corners, facecolor="0.15", zorder=4, gid=GID_END_BODY.format(i)))
    ax.plot([sx], [sy], marker="o", markersize=4, color=col, zorder=5, gid=GID_START.format(i))
    ax.plot(
        [gx],
        [gy],
        marker="x",
        markersize=9,
        markeredgewidth=2.0,
        color=col,
        zorder=5,
        gid=GID_GOAL.format(i),
    )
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
    return line


def _marker_handles() -> list[Any]:
    """The legend's entries for the start, the goal and the final position."""
    return [
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            color="0.3",
            markersize=4,
            label="start (dashed: agent's disc)",
        ),
        Line2D(
            [],
            [],
            marker="x",
            linestyle="",
            color="0.3",
            markersize=8,
            markeredgewidth=2.0,
            label="goal",
        ),
        Line2D(
            [],
            [],
            marker="o",
            linestyle="",
            color="0.3",
            alpha=0.35,
            markersize=9,
            label="final position (agent's disc)",
        ),
    ]


def paths_figure(rec: RecordData) -> Figure:
    """Fig. 1 of a record: paths, starts, goals, agents' discs, obstacles, disc O, violations.

    Raises :class:`RecordError` when the record holds no step.
    """
    a = _arrays(rec)
    sc = rec.scenario
    fig = _new_figure(8.5, 7.0)
    ax: Axes = fig.add_subplot(1, 1, 1)
    handles: list[Any] = []
    _draw_region_and_obstacles(ax, sc, handles)
    colours = _colours(len(sc.agents))
    for n, ag in enumerate(sc.agents):
        body = body_boxes(sc.robot_of(ag.id), ag.radius)
        end = (float(a.theta[-1, n]), body)
        handles.append(_draw_agent(ax, ag, a.x[:, n], a.y[:, n], colours[n], end))
    handles += _marker_handles()
    _mark_violations(ax, rec, a, handles)
    _limits(ax, sc, a)
    ax.set_aspect("equal", adjustable="box")
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"Agent paths (Fig. 1): {_title(rec)}")
    fig.legend(handles=handles, loc="outside right upper", fontsize=8, frameon=False)
    return fig


def _mark_violations(ax: Axes, rec: RecordData, a: _Arrays, handles: list[Any]) -> None:
    """A cross at each agent of each violation, where it was at the violation's step."""
    viol = _violations(rec)
    column = {i: n for n, i in enumerate(rec.scenario.ids)}
    vx: list[float] = []
    vy: list[float] = []
    for e in viol:
        row = _row_at(rec, e.step)
        if row is None:
            continue  # its step is not in the record (a damaged chunk)
        for i in e.agents:
            n = column.get(i)
            if n is not None:
                vx.append(float(a.x[row, n]))
                vy.append(float(a.y[row, n]))
    if not vx:
        return
    ax.plot(
        vx,
        vy,
        linestyle="",
        marker="X",
        markersize=11,
        color="red",
        markeredgecolor="black",
        zorder=7,
        gid=GID_VIOLATIONS,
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
            label=f"violation ({len(viol)})",
        )
    )


def _limits(ax: Axes, sc: Scenario, a: _Arrays) -> None:
    """The whole disc O, as in Fig. 1, unless it dwarfs everything in it: then the view frames
    the paths, starts, goals and obstacles, and says that O extends beyond it."""
    cx, cy = sc.region.center
    r0 = sc.region.R0
    xs = [a.x.ravel()]
    ys = [a.y.ravel()]
    for ag in sc.agents:
        rad = ag.radius
        for px, py in (ag.start, ag.goal):
            xs.append(np.array([px - rad, px + rad]))
            ys.append(np.array([py - rad, py + rad]))
    for ob in sc.obstacles:
        (ox, oy), rad = ob.center, ob.radius
        xs.append(np.array([ox - rad, ox + rad]))
        ys.append(np.array([oy - rad, oy + rad]))
    x_all = np.concatenate(xs)
    y_all = np.concatenate(ys)
    x_all = x_all[np.isfinite(x_all)]
    y_all = y_all[np.isfinite(y_all)]
    span = max(float(np.ptp(x_all)), float(np.ptp(y_all)), 1e-9)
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
        x_all = np.concatenate([x_all, [cx - r0, cx + r0]])
        y_all = np.concatenate([y_all, [cy - r0, cy + r0]])
        pad = 0.04 * max(float(np.ptp(x_all)), float(np.ptp(y_all)))
    ax.set_xlim(float(x_all.min()) - pad, float(x_all.max()) + pad)
    ax.set_ylim(float(y_all.min()) - pad, float(y_all.max()) + pad)


@dataclass(frozen=True)
class _Series:
    label: str
    gid: str
    kind: str  # "agents" | "obstacle"
    values: Floats


def _series(rec: RecordData, a: _Arrays) -> list[_Series]:
    """Each agent's least c over the other agents, and over the obstacles when there are
    any: the :data:`SERIES_MAX` agents whose least is lowest, in config order."""
    ids = rec.scenario.ids
    lows = [_finite_min(a.c_agents[:, n]) for n in range(len(ids))]
    if rec.scenario.obstacles:
        lows = [min(lo, _finite_min(a.c_obstacles[:, n])) for n, lo in enumerate(lows)]
    shown = sorted(sorted(range(len(ids)), key=lambda n: (lows[n], n))[:SERIES_MAX])
    out: list[_Series] = []
    for n in shown:
        if len(ids) > 1:
            label = f"$\\min_j c_{{{ids[n]},j}}$"
            out.append(_Series(label, GID_LEAST.format(ids[n]), "agents", a.c_agents[:, n]))
    for n in shown if rec.scenario.obstacles else []:
        label = f"$\\min_m c_{{{ids[n]},\\mathrm{{obs}}\\,m}}$"
        gid = GID_LEAST_OBSTACLE.format(ids[n])
        out.append(_Series(label, gid, "obstacle", a.c_obstacles[:, n]))
    return out


def _finite_min(v: Floats) -> float:
    f = v[np.isfinite(v)]
    return float(f.min()) if f.size else math.inf


def _mark_violation_times(top: Axes, low: Axes, viol: list[Event]) -> None:
    """Each violation's time (a dotted line) and value (a cross, at most 200), on both axes."""
    for n, e in enumerate(viol):
        for ax in (top, low):
            ax.axvline(
                e.t,
                color="red",
                linestyle=":",
                linewidth=1.2,
                zorder=2,
                label="_nolegend_",
                gid=GID_VIOLATION_TIME,
            )
        if e.value is not None and n < 200:
            for ax in (top, low):
                ax.plot(
                    [e.t],
                    [e.value],
                    marker="X",
                    markersize=9,
                    color="red",
                    markeredgecolor="black",
                    linestyle="",
                    zorder=6,
                    gid=GID_VIOLATION_VALUE,
                )


def _symlog_axis(low: Axes, series: list[_Series], mins: list[float]) -> None:
    """Near zero: linear within about a decade of the closest call, logarithmic above."""
    finite = [m for m in mins if math.isfinite(m)]
    closest = min(finite) if finite else 1.0
    mag = abs(closest) if closest != 0.0 else 1e-3
    linthresh = min(1.0, max(1e-6, 10.0 ** math.floor(math.log10(mag))))
    low.set_yscale("symlog", linthresh=linthresh)
    if finite:
        hi = max(
            float(np.max(s.values[np.isfinite(s.values)]))
            for s in series
            if np.isfinite(s.values).any()
        )
        lo = -linthresh if closest >= 0.0 else 2.0 * closest
        low.set_ylim(lo, 1.5 * max(hi, linthresh))
    low.set_xlabel("t [s]")
    low.set_title(f"symmetric-log axis (linear below |c| = {linthresh:g})", fontsize=9)


def _closest_calls(top: Axes, t: Any, series: list[_Series], mins: list[float]) -> None:
    """The smallest c of the agent pairs and of the obstacles, when and whose, in a corner."""
    notes = []
    for kind, word in (("agents", "agent pairs"), ("obstacle", "agent-obstacle")):
        ks = [k for k, s in enumerate(series) if s.kind == kind and math.isfinite(mins[k])]
        if ks:
            kmin = min(ks, key=lambda k: mins[k])
            tmin = float(t[int(np.nanargmin(series[kmin].values))])
            notes.append(
                f"min over {word}: {mins[kmin]:.4g} ({series[kmin].label}, t = {tmin:.2f} s)"
            )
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


def constraints_figure(rec: RecordData) -> Figure:
    """Fig. 2 of a record: each agent's least c_ij and least agent-obstacle c over time,
    linear and symlog (the record holds those, O(N) a step, and not every pair's).

    Raises :class:`RecordError` when the record holds no step.
    """
    a = _arrays(rec)
    t = a.t
    series = _series(rec, a)
    fig = _new_figure(10.0, 8.0)
    top: Axes = fig.add_subplot(2, 1, 1)
    low: Axes = fig.add_subplot(2, 1, 2, sharex=top)
    colours = _colours(len(series))
    mins = [_finite_min(s.values) for s in series]
    if len(series) <= LEGEND_MAX:
        named = set(range(len(series)))
    else:
        named = set(sorted(range(len(series)), key=lambda k: mins[k])[:8])
    handles: list[Any] = []
    for k, s in enumerate(series):
        style = "-" if s.kind == "agents" else "--"
        for ax in (top, low):
            (ln,) = ax.plot(
                t,
                s.values,
                linestyle=style,
                linewidth=1.3,
                color=colours[k],
                label=s.label if k in named else "_nolegend_",
                gid=s.gid,
            )
        if k in named:
            handles.append(ln)
    for ax in (top, low):
        ax.axhline(0.0, color="black", linewidth=1.0, zorder=1, gid=GID_ZERO)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        ax.set_ylabel("c")
    viol = _violations(rec)
    _mark_violation_times(top, low, viol)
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
    _symlog_axis(low, series, mins)
    _closest_calls(top, t, series, mins)
    top.set_title(
        f"Collision constraints over time (Fig. 2): {_title(rec)}\n"
        "solid: each agent's least $c_{ij}$ over the others (eq. 2); "
        "dashed: its least agent-obstacle c (Remark 2)",
        fontsize=10,
    )
    top.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
    )
    return fig


# ---- more plots: V_i, u and omega, the links ---------------------------------------------------

#: the column of each command field in a step's ``cmd`` entries ([u, omega, V, phi, status])
_U, _OMEGA, _V = 0, 1, 2
#: the links figure shows at most this many links (those down or unheard longest first)
LINKS_MAX = 40
#: the links figure reads at most this many (step, link) cells; a longer record is read at
#: every s-th step
LINK_CELLS_MAX = 2_000_000
#: a link's state at a step in the links figure
LINK_OUT, LINK_UNHEARD, LINK_HEARD = 0, 1, 2
#: in range but unheard for the medium: the line of sight blocked (cause "los"); the air
#: (causes "collided", "corrupted", "queued_drop": docs/radio-and-faults.md#the-air)
LINK_BLOCKED, LINK_CONGESTED = 3, 4
_AIR_CAUSES = ("collided", "corrupted", "queued_drop")
#: the colour of each state drawn (out of range is not drawn)
LINK_COLOURS = {
    LINK_HEARD: "#2a9d2a",
    LINK_UNHEARD: "#e08000",
    LINK_BLOCKED: "#7b3fa0",
    LINK_CONGESTED: "#d62728",
}

GID_V = "V:{}"  # agent i's V over time
GID_U = "u:{}"  # agent i's u over time
GID_OMEGA = "omega:{}"  # agent i's omega over time
GID_LINK_HEARD = "link-heard:{},{}"  # the spans in which i heard j (in range, position used)
GID_LINK_UNHEARD = "link-unheard:{},{}"  # in range, but i used no position of j
GID_LINK_BLOCKED = "link-blocked:{},{}"  # ... as an obstacle blocked the line of sight
GID_LINK_CONGESTED = "link-congested:{},{}"  # ... as its messages collided on the air (or so)
GID_AGE = "age:{}"  # the age (s) of the oldest position agent i used, over time


def _commands(rec: RecordData, column: int) -> Floats:
    """One command field of every agent at every step (rows: steps, columns: agents)."""
    tb = rec.steps
    out: Floats = (tb.u, tb.omega, tb.V)[column]
    return out


def _per_agent_axes(
    ax: Axes, rec: RecordData, t: Floats, values: Floats, gid: str, label: bool
) -> None:
    colours = _colours(len(rec.scenario.agents))
    many = len(rec.scenario.agents) > LEGEND_MAX
    for n, ag in enumerate(rec.scenario.agents):
        role = " (leader)" if ag.role == "leader" else ""
        ax.plot(
            t,
            values[:, n],
            color=colours[n],
            linewidth=1.3,
            label=f"agent {ag.id}{role}" if label and not many else "_nolegend_",
            gid=gid.format(ag.id),
        )
    for e in _violations(rec):
        ax.axvline(e.t, color="red", linestyle=":", linewidth=1.0, gid=GID_VIOLATION_TIME)
    ax.grid(True, linewidth=0.4, alpha=0.5)


def _stopped_note(rec: RecordData) -> str:
    stopped = int(rec.steps.stopped.any(axis=1).sum())
    return f"; stopped agents read 0 ({stopped} steps with one)" if stopped else ""


def lyapunov_figure(rec: RecordData) -> Figure:
    """Each agent's V_i (eq. 8, the LBF combination its law reported) over time.

    Raises :class:`RecordError` when the record holds no step.
    """
    a = _arrays(rec)
    fig = _new_figure(10.0, 5.0)
    ax: Axes = fig.add_subplot(1, 1, 1)
    _per_agent_axes(ax, rec, a.t, _commands(rec, _V), GID_V, True)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("$V_i$")
    ax.set_title(
        f"Each agent's Lyapunov-like barrier function $V_i$ (eq. 8): {_title(rec)}"
        f"{_stopped_note(rec)}",
        fontsize=10,
    )
    if len(rec.scenario.agents) <= LEGEND_MAX:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


def commands_figure(rec: RecordData) -> Figure:
    """Each agent's commands over time: the speed u (top) and the turn rate omega (bottom).

    Raises :class:`RecordError` when the record holds no step.
    """
    a = _arrays(rec)
    fig = _new_figure(10.0, 7.0)
    top: Axes = fig.add_subplot(2, 1, 1)
    low: Axes = fig.add_subplot(2, 1, 2, sharex=top)
    _per_agent_axes(top, rec, a.t, _commands(rec, _U), GID_U, True)
    _per_agent_axes(low, rec, a.t, _commands(rec, _OMEGA), GID_OMEGA, False)
    top.set_ylabel("u [m/s]")
    low.set_ylabel("$\\omega$ [rad/s]")
    low.set_xlabel("t [s]")
    top.set_title(
        f"Commands over time: speed u (eq. 10a/11a), turn rate $\\omega$ (10b/11b): "
        f"{_title(rec)}{_stopped_note(rec)}",
        fontsize=10,
    )
    if len(rec.scenario.agents) <= LEGEND_MAX:
        top.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


@dataclass(frozen=True)
class LinkStates:
    """The state of links at the steps read: ``state[row, n]`` of ``links[n]`` is
    :data:`LINK_OUT`, :data:`LINK_UNHEARD` or :data:`LINK_HEARD`."""

    t: Floats
    stride: int
    links: list[tuple[int, int]]
    state: npt.NDArray[np.int8]


def link_states(rec: RecordData) -> LinkStates:
    """The state of each link at each step read, from the link events (a link is heard until
    it drops: out of range, cause "range"; in range but unheard, any other cause; heard again
    when restored). The links: every allowed one when they are few
    (:func:`fleet.html.few_links`), else those with an event."""
    from fleet.html import few_links

    sc = rec.scenario
    events = [
        e for e in rec.events if e.kind in ("link_drop", "link_restored") and len(e.agents) == 2
    ]
    if few_links(sc):
        links = list(sc.hearing_pairs())
    else:
        links = sorted({(e.agents[0], e.agents[1]) for e in events})
    index = {pair: n for n, pair in enumerate(links)}
    ks = rec.steps.k
    state = np.full((ks.shape[0], len(links)), LINK_HEARD, dtype=np.int8)
    for e in sorted(events, key=lambda e: e.step):
        n = index.get((e.agents[0], e.agents[1]))
        if n is None:
            continue
        if e.kind == "link_restored":
            value = LINK_HEARD
        else:
            value = (
                LINK_OUT
                if e.cause == "range"
                else LINK_BLOCKED
                if e.cause == "los"
                else LINK_CONGESTED
                if e.cause in _AIR_CAUSES
                else LINK_UNHEARD
            )
        state[int(np.searchsorted(ks, e.step)) :, n] = value
    stride = int(ks[1] - ks[0]) if ks.shape[0] > 1 else 1
    return LinkStates(rec.steps.t, stride, links, state)


def _spans(t: Floats, flags: npt.NDArray[np.bool_], width: float) -> list[tuple[float, float]]:
    """The (start, length) of each run of True in ``flags``, each step ``width`` long."""
    out: list[tuple[float, float]] = []
    start: int | None = None
    for row, on in enumerate(flags.tolist()):
        if on and start is None:
            start = row
        elif not on and start is not None:
            out.append((float(t[start]), float(t[row - 1] - t[start]) + width))
            start = None
    if start is not None:
        out.append((float(t[start]), float(t[-1] - t[start]) + width))
    return out


#: the states a link row draws, their gids and their legend's words
_LINK_GIDS = (
    (LINK_HEARD, GID_LINK_HEARD),
    (LINK_UNHEARD, GID_LINK_UNHEARD),
    (LINK_BLOCKED, GID_LINK_BLOCKED),
    (LINK_CONGESTED, GID_LINK_CONGESTED),
)
_LINK_WORDS = (
    (LINK_HEARD, "in range, positions used"),
    (LINK_UNHEARD, "in range, none used (lost)"),
    (LINK_BLOCKED, "line of sight blocked"),
    (LINK_CONGESTED, "lost on the air"),
)


def _link_rows(
    top: Axes, rec: RecordData, ls: LinkStates, shown: list[int], width: float
) -> list[str]:
    """Draw each shown link's row of spans (by state) on ``top``; return the rows' labels."""
    stats = {tuple(st["link"]): st for st in link_stats(rec)}
    labels = []
    for row, n in enumerate(shown):
        i, j = ls.links[n]
        y = len(shown) - 1 - row
        for st, gid in _LINK_GIDS:
            spans = _spans(ls.t, ls.state[:, n] == st, width)
            if spans:
                top.broken_barh(
                    spans, (y - 0.35, 0.7), facecolors=LINK_COLOURS[st], gid=gid.format(i, j)
                )
        st_ij = stats.get((i, j))
        labels.append(f"{i} ← {j}" + _quality(st_ij, None if st_ij is None else st_ij["loss_rate"]))
    return labels


def _quality(st: dict[str, Any] | None, rate: float | None) -> str:
    """A link row's label after its ids: its loss rate, and with the medium the share of its
    messages the air and the line of sight took, and its mean SNR."""
    parts = [f"loss {100 * rate:.0f}%"] if rate else []
    if st is not None and st.get("sent"):
        air = (st.get("collided") or 0) + (st.get("corrupted") or 0)
        if air:
            parts.append(f"air {100 * air / st['sent']:.0f}%")
        if st.get("blocked_los"):
            parts.append(f"los {100 * st['blocked_los'] / st['sent']:.0f}%")
        if st.get("mean_snr_db") is not None:
            parts.append(f"SNR {st['mean_snr_db']:.0f} dB")
    return f" ({', '.join(parts)})" if parts else ""


def links_figure(rec: RecordData) -> Figure:
    """Which links were up over time, and how old the positions that travelled on them were.

    Top: one row a link (i hears j), green while up (in range, and i used positions of j),
    orange while in range but i used none for ``neighbour_timeout`` (its messages lost),
    purple while that was for an obstacle in the line of sight, red while for the air
    (collisions, bit errors, a full queue), nothing while out of range, as the link events
    tell; each row's label gives the radio's loss rate on it, and with the medium the share the
    air and the line of sight took and the mean SNR. Bottom: the age of the oldest position
    each agent of those links used, in s. At most :data:`LINKS_MAX` links are shown: those
    that were least often heard.

    Raises :class:`RecordError` when the record holds no step.
    """
    _arrays(rec)  # no step: the same error as the other figures
    ls = link_states(rec)
    links = ls.links
    width = rec.scenario.run.dt * ls.stride
    heard_time = (ls.state == LINK_HEARD).sum(axis=0)
    order = sorted(range(len(links)), key=lambda n: (int(heard_time[n]), n))
    shown = sorted(order[:LINKS_MAX])
    rows_h = max(3.0, 0.2 * len(shown))  # inches for the timeline: a row stays readable
    fig = _new_figure(10.0, rows_h + 4.0)
    grid = fig.add_gridspec(2, 1, height_ratios=[rows_h, 3.5])
    top: Axes = fig.add_subplot(grid[0])
    low: Axes = fig.add_subplot(grid[1], sharex=top)
    title = f"Links over time (i hears j): {_title(rec)}"
    if ls.stride > 1:
        title += f"; read every {ls.stride} steps"
    if not links:
        for ax in (top, low):
            ax.text(
                0.5,
                0.5,
                "no links: no agent hears another",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
        top.set_title(title, fontsize=10)
        return fig
    labels = _link_rows(top, rec, ls, shown, width)
    hearers = sorted({links[n][0] for n in shown})
    column = {i: n for n, i in enumerate(rec.scenario.ids)}
    dt = rec.scenario.run.dt
    age = np.where(rec.steps.oldest >= 0, rec.steps.oldest * dt, np.nan)
    for i in hearers:
        low.plot(
            ls.t,
            age[:, column[i]],
            linewidth=1.1,
            gid=GID_AGE.format(i),
            label=f"agent {i}" if len(hearers) <= LEGEND_MAX else "_nolegend_",
        )
    top.set_yticks(range(len(shown)), list(reversed(labels)), fontsize=8)
    top.set_ylim(-0.6, len(shown) - 0.4)
    for e in _violations(rec):
        for ax in (top, low):
            ax.axvline(e.t, color="red", linestyle=":", linewidth=1.0, gid=GID_VIOLATION_TIME)
    handles: list[Any] = [
        Patch(facecolor=LINK_COLOURS[st], label=words)
        for st, words in _LINK_WORDS
        if st in (LINK_HEARD, LINK_UNHEARD) or (ls.state == st).any()
    ]
    handles.append(Patch(facecolor="white", edgecolor="0.6", label="out of range"))
    if len(shown) < len(links):
        handles.append(Line2D([], [], linestyle="", label=f"(+{len(links) - len(shown)} more)"))
    top.legend(
        handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False
    )
    top.grid(True, axis="x", linewidth=0.4, alpha=0.5)
    top.set_title(title, fontsize=10)
    low.set_ylabel("age of the oldest position used [s]")
    low.set_xlabel("t [s]")
    low.grid(True, linewidth=0.4, alpha=0.5)
    finite = age[:, [column[i] for i in hearers]]
    finite = finite[np.isfinite(finite)]
    if finite.size and float(finite.max()) == 0.0:
        low.text(
            0.99,
            0.95,
            "every position used was of the step it was used in",
            transform=low.transAxes,
            ha="right",
            va="top",
            fontsize=8,
        )
    if len(hearers) <= LEGEND_MAX:
        low.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    return fig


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
    try:
        fig.savefig(path, dpi=DPI, format="png", bbox_inches="tight", pad_inches=0.15)
    except OSError as err:
        raise BadInputError(f"--out: cannot write {str(path)!r}: {err.strerror or err}") from None
    return path


def plot_record(record_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Draw ``paths.png``, ``constraints.png``, ``lyapunov.png``, ``commands.png`` and
    ``links.png`` for a record into ``out_dir`` (created if needed). Returns their paths, in
    that order.

    Raises :class:`RecordError` when the record is missing, not a fleet record or holds no step,
    and :class:`BadInputError` when ``out_dir`` cannot be created or written.
    """
    rec = read_sampled(record_path)
    if not len(rec.steps):
        raise RecordError(f"RUN: {str(record_path)!r} holds no step to plot")
    out = _out_dir(Path(out_dir))
    figures = (
        (paths_figure, PATHS_PNG),
        (constraints_figure, CONSTRAINTS_PNG),
        (lyapunov_figure, LYAPUNOV_PNG),
        (commands_figure, COMMANDS_PNG),
        (links_figure, LINKS_PNG),
    )
    return [_save(draw(rec), out / name) for draw, name in figures]


@dataclass(frozen=True)
class RatePoint:
    """One axis value of a sweep: its safe and reached rates with their 95% intervals."""

    value: Any
    runs: int
    safe: float | None
    safe_ci: tuple[float, float]
    reached: float | None
    reached_ci: tuple[float, float]


GID_SAFE = "safe"
GID_REACHED = "reached"


def sweep_figure(axis: str, points: list[RatePoint]) -> Figure:
    """The safe and reached rates of a sweep against one axis, with Wilson 95% error bars.
    A numeric axis is drawn to scale; any other, one tick per value."""
    fig = Figure(figsize=(6.4, 4.0))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    shown = [p for p in points if p.runs]
    numeric = all(isinstance(p.value, int | float) and not isinstance(p.value, bool) for p in shown)
    xs = [float(p.value) if numeric else float(n) for n, p in enumerate(shown)]
    for key, gid, marker in (("safe", GID_SAFE, "o"), ("reached", GID_REACHED, "s")):
        ys = [getattr(p, key) or 0.0 for p in shown]
        lo = [y - getattr(p, key + "_ci")[0] for y, p in zip(ys, shown, strict=True)]
        hi = [getattr(p, key + "_ci")[1] - y for y, p in zip(ys, shown, strict=True)]
        bars = ax.errorbar(xs, ys, yerr=[lo, hi], marker=marker, capsize=4, label=key)
        bars.lines[0].set_gid(gid)
    if not numeric:
        ax.set_xticks(xs, [str(p.value) for p in shown])
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(axis)
    ax.set_ylabel("rate (95% Wilson interval)")
    runs = sorted({p.runs for p in shown})
    per = f"{runs[0]}" if len(runs) == 1 else f"{runs[0]}-{runs[-1]}" if runs else "0"
    ax.set_title(f"safe and reached against {axis} ({per} runs a value)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return fig


def plot_sweep(axes: dict[str, list[RatePoint]], out_dir: str | Path) -> list[Path]:
    """One ``sweep-<axis>.png`` per axis into ``out_dir``."""
    out = _out_dir(Path(out_dir))
    written = []
    for axis, pts in axes.items():
        name = "sweep-" + "".join(ch if ch.isalnum() or ch in "._-" else "_" for ch in axis)
        written.append(_save(sweep_figure(axis, pts), out / f"{name}.png"))
    return written
