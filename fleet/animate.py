"""``fleet animate``: a record as a moving picture, a GIF (Pillow) or an MP4 (where ffmpeg is on
the PATH), made with matplotlib's animation from the very drawing of ``paths.png``
(:func:`fleet.plot.paths_figure`): the disc O, the obstacles, starts and goals, each agent's
whole path faintly; over it, frame by frame, each agent's trail so far, its disc (to scale) and
heading, the links up (from the link events, as ``fleet html`` draws them), the violations so
far and a clock.

The frames are the record's steps decimated as ``fleet html`` does
(:func:`fleet.html.frame_rows`): at most ``frames`` of them, evenly spaced, with the last
always; the last is held for a second before the GIF loops. Like ``fleet plot`` it needs the
extra ``fleet[plot]``, and draws on matplotlib's Agg canvas, never through pyplot.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from matplotlib import animation
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from fleet.core.errors import BadInputError, MissingExtraError, RecordError
from fleet.core.robots import body_boxes, box_corners
from fleet.html import few_links, frame_rows, link_states, read_sampled
from fleet.plot import (
    GID_END_DISC,
    GID_PATH,
    GID_VIOLATIONS,
    VIOLATION,
    _colours,
    _title,
    paths_figure,
)
from fleet.record.reader import RecordData

#: the formats ``--out`` may name, by suffix
FORMATS = (".gif", ".mp4")
DEFAULT_FPS = 15
DEFAULT_FRAMES = 150
DEFAULT_DPI = 60
#: the paths figure's legend entry of the final discs, and what it says in the animation
FINAL_DISC = "final position"
FINAL_DISC_MOVING = "agent now (its disc, heading)"
#: the gid of the animated artists
GID_TRAIL = "trail:{}"
GID_ROBOT = "robot:{}"
GID_HEADING = "heading:{}"
GID_LINKS = "links"
GID_BODIES = "bodies"
GID_CLOCK = "clock"
GID_VIOLATIONS_SO_FAR = "violations-so-far"


def _check_out(out: Path) -> str:
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise BadInputError(
            f"--out: {str(out)!r} must end in .gif or .mp4 (the format is chosen by it)"
        )
    if out.is_dir():
        raise BadInputError(f"--out: {str(out)!r} is a directory, not a file")
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise MissingExtraError(
            f"--out: {str(out)!r}: an MP4 needs ffmpeg on the PATH (apt-get install ffmpeg); "
            "a .gif needs nothing more"
        )
    return suffix


class _Scene:
    """The animated artists over the paths figure, and how to move them to a step."""

    def __init__(self, rec: RecordData, rows: Sequence[int]) -> None:
        self.rec = rec
        self.rows = rows
        self.fig = paths_figure(rec)
        ax: Axes = self.fig.axes[0]
        self.ax = ax
        sc = rec.scenario
        ids = rec.ids
        for line in ax.lines:
            gid = str(line.get_gid() or "")
            if gid.startswith(GID_PATH.format("")):
                line.set_alpha(0.25)  # the whole path, faintly: the trail goes over it
            elif gid == GID_VIOLATIONS:
                line.set_visible(False)  # drawn as they happen instead
        for patch in ax.patches:
            if str(patch.get_gid() or "").startswith(GID_END_DISC.format("")):
                patch.set_visible(False)  # the agent's disc moves instead
        ax.set_title(f"{_title(rec)}: the run", fontsize=11)
        self._relabel()
        colours = _colours(len(ids))
        self.links = LineCollection([], colors="0.45", linewidths=0.9, zorder=3, gid=GID_LINKS)
        ax.add_collection(self.links)
        self.trails: list[Line2D] = []
        self.robots: list[Circle] = []
        self.headings: list[Line2D] = []
        span = max(abs(ax.get_xlim()[1] - ax.get_xlim()[0]), 1e-9)
        for n, ag in enumerate(sc.agents):
            (trail,) = ax.plot([], [], color=colours[n], linewidth=2.2, zorder=5)
            trail.set_gid(GID_TRAIL.format(ag.id))
            robot = Circle(
                (ag.start[0], ag.start[1]),
                ag.radius,
                facecolor=colours[n],
                edgecolor=colours[n],
                alpha=0.6,
                zorder=6,
                gid=GID_ROBOT.format(ag.id),
            )
            ax.add_patch(robot)
            (heading,) = ax.plot([], [], color="black", linewidth=1.8, zorder=7)
            heading.set_gid(GID_HEADING.format(ag.id))
            self.trails.append(trail)
            self.robots.append(robot)
            self.headings.append(heading)
        #: each robot's body (fleet.core.robots.body_boxes): (its column, a box) for each box
        self.boxes = [
            (n, box)
            for n, ag in enumerate(sc.agents)
            for box in body_boxes(sc.robot_of(ag.id), ag.radius)
        ]
        self.bodies = PolyCollection([], facecolors="0.15", zorder=8, gid=GID_BODIES)
        ax.add_collection(self.bodies)
        #: the heading stroke: a little longer than the disc, and visible on a wide arena
        self.stroke = [max(1.6 * ag.radius, 0.03 * span) for ag in sc.agents]
        (self.viol,) = ax.plot(
            [],
            [],
            linestyle="",
            marker="X",
            markersize=11,
            color="red",
            markeredgecolor="black",
            zorder=8,
        )
        self.viol.set_gid(GID_VIOLATIONS_SO_FAR)
        self.clock = ax.text(
            0.02,
            0.97,
            "",
            transform=ax.transAxes,
            ha="left",
            va="top",
            fontsize=12,
            fontweight="bold",
            bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.85},
            zorder=9,
            gid=GID_CLOCK,
        )
        self.column = {i: n for n, i in enumerate(ids)}
        self.ks = rec.steps.k.tolist()
        self.violations = [e for e in rec.events if e.kind == VIOLATION]
        self.xs = rec.steps.x.T.tolist()
        self.ys = rec.steps.y.T.tolist()
        self.link_pairs = list(rec.scenario.hearing_pairs()) if few_links(rec.scenario) else []
        self.link_up = link_states(self.link_pairs, rec.events, [self.ks[r] for r in rows])
        self.frame_of = {r: f for f, r in enumerate(rows)}

    def _relabel(self) -> None:
        """The paths figure's legend, its final discs (hidden here) named as the moving disc."""
        if not self.fig.legends:
            return
        old = self.fig.legends[0]
        handles = list(old.legend_handles)
        labels = [t.get_text() for t in old.get_texts()]
        labels = [FINAL_DISC_MOVING if lb.startswith(FINAL_DISC) else lb for lb in labels]
        old.remove()
        handles.append(Line2D([], [], color="0.45", linewidth=0.9))
        labels.append("link up")
        self.fig.legend(
            handles=handles, labels=labels, loc="outside right upper", fontsize=8, frameon=False
        )

    def artists(self) -> list[Artist]:
        return [
            self.links,
            *self.trails,
            *self.robots,
            *self.headings,
            self.bodies,
            self.viol,
            self.clock,
        ]

    def show(self, frame: int) -> list[Artist]:
        """Move everything to the frame's step."""
        row = self.rows[min(frame, len(self.rows) - 1)]
        s = self.rec.steps[row]
        for n in range(len(self.robots)):
            x, y, th = s.x[n], s.y[n], s.theta[n]
            self.trails[n].set_data(self.xs[n][: row + 1], self.ys[n][: row + 1])
            self.robots[n].center = (x, y)
            self.robots[n].set_visible(math.isfinite(x) and math.isfinite(y))
            r = self.stroke[n]
            self.headings[n].set_data([x, x + r * math.cos(th)], [y, y + r * math.sin(th)])
        self.bodies.set_verts(
            [box_corners(s.x[n], s.y[n], s.theta[n], box) for n, box in self.boxes]
        )
        segments = []
        ups = self.link_up[self.frame_of[row]] if self.link_pairs else []
        for (i, j), up in zip(self.link_pairs, ups, strict=True):
            if up:
                a, b = self.column[i], self.column[j]
                segments.append([(s.x[a], s.y[a]), (s.x[b], s.y[b])])
        self.links.set_segments(segments)
        vx: list[float] = []
        vy: list[float] = []
        for e in self.violations:
            if e.step > s.k:
                continue
            at = max(0, bisect.bisect_right(self.ks, e.step) - 1)  # the row at or before it
            for i in e.agents:
                col = self.column.get(i)
                if col is not None:
                    vx.append(self.xs[col][at])
                    vy.append(self.ys[col][at])
        self.viol.set_data(vx, vy)
        seen = sum(1 for e in self.violations if e.step <= s.k)
        words = f"t = {s.t:6.2f} s"
        if seen:
            words += f"   {seen} violation{'s' if seen > 1 else ''}"
        self.clock.set_text(words)
        return self.artists()


def animate(
    rec: RecordData,
    out: str | Path,
    *,
    fps: int = DEFAULT_FPS,
    frames: int = DEFAULT_FRAMES,
    dpi: int = DEFAULT_DPI,
) -> int:
    """Write the animation of ``rec`` to ``out`` (.gif or .mp4); returns the frames drawn.

    Raises :class:`RecordError` when the record holds no step, :class:`BadInputError` for an
    ``out`` that is not a .gif or .mp4 file or cannot be written, and
    :class:`MissingExtraError` for an MP4 without ffmpeg.
    """
    target = Path(out)
    suffix = _check_out(target)
    if not rec.steps:
        where = repr(rec.path) if rec.path else "the record"
        raise RecordError(f"RUN: {where} holds no step to animate")
    rows = frame_rows(len(rec.steps), max(2, frames))
    scene = _Scene(rec, rows)
    scene.fig.set_dpi(dpi)
    scene.fig.canvas.draw()  # lay the figure out once; then keep it still while it moves
    scene.fig.set_layout_engine("none")
    hold = fps  # the last frame, held a second
    anim = animation.FuncAnimation(
        scene.fig,
        scene.show,
        frames=len(rows) + hold,
        interval=1000 / fps,
        blit=False,
        repeat=False,
    )
    writer: Any = (
        animation.PillowWriter(fps=fps)
        if suffix == ".gif"
        else animation.FFMpegWriter(fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"])
    )
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        anim.save(str(target), writer=writer, dpi=dpi)
    except OSError as err:
        raise BadInputError(f"--out: cannot write {str(target)!r}: {err.strerror or err}") from None
    return len(rows)


def animate_record(
    record_path: str | Path,
    out: str | Path | None = None,
    *,
    fps: int = DEFAULT_FPS,
    frames: int = DEFAULT_FRAMES,
    dpi: int = DEFAULT_DPI,
) -> tuple[Path, int]:
    """Read a record and write its animation to ``out`` (default: the record's path with the
    suffix ``.gif``). Returns the path and the number of frames drawn."""
    target = Path(out) if out is not None else Path(record_path).with_suffix(".gif")
    _check_out(target)  # before the record is read: a wrong --out fails at once
    if target.exists() and target.resolve() == Path(record_path).resolve():
        raise BadInputError(f"--out: {str(target)!r} is the record itself")
    rec = read_sampled(record_path)
    return target, animate(rec, target, fps=fps, frames=frames, dpi=dpi)
