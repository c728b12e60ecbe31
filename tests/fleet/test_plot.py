"""``fleet plot``: the figures' artists are the record's data, the PNGs are written, errors are
clear.

The figures are checked through the artists :func:`paths_figure` and :func:`constraints_figure`
draw (found by their ``gid``), against the typed record they were drawn from.
"""

from __future__ import annotations

import dataclasses
import struct
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from simhelp import record_run

from fleet.cli import main as cli_main
from fleet.core.config import AgentConfig, loads_scenario
from fleet.core.errors import BadInputError, RecordError
from fleet.core.wire import Event
from fleet.plot import (
    COMMANDS_PNG,
    CONSTRAINTS_PNG,
    GID_END_DISC,
    GID_GOAL,
    GID_LEAST,
    GID_LEAST_OBSTACLE,
    GID_OBSTACLE,
    GID_PATH,
    GID_REGION,
    GID_START,
    GID_START_DISC,
    GID_VIOLATION_TIME,
    GID_VIOLATION_VALUE,
    GID_VIOLATIONS,
    GID_ZERO,
    LINKS_PNG,
    LYAPUNOV_PNG,
    PATHS_PNG,
    constraints_figure,
    paths_figure,
    plot_record,
)
from fleet.record import open_recorder
from fleet.record.reader import RecordData, read_record

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "paper.toml"
COLLISION = REPO / "configs" / "collision.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ALL_PNGS = [PATHS_PNG, CONSTRAINTS_PNG, LYAPUNOV_PNG, COMMANDS_PNG, LINKS_PNG]
#: agent 3 of the varied scenario has this radius; agent 4 has none, so the config's default
WIDE = 0.35
#: the varied scenario's second obstacle
EXTRA_OBSTACLE = "\n[[obstacles]]\ncenter = [-5.0, 2.0]\nradius = 0.5\n"


def _varied_toml() -> str:
    """configs/paper.toml with a non-default radius, an omitted radius and a second obstacle."""
    text = PAPER.read_text(encoding="utf-8")
    agent3 = "goal = [-6.0, 0.0]\nradius = 0.2\n"
    agent4 = "goal = [-4.0, 3.0]\nradius = 0.2\n"
    assert text.count(agent3) == 1 and text.count(agent4) == 1, "configs/paper.toml changed"
    text = text.replace(agent3, f"goal = [-6.0, 0.0]\nradius = {WIDE}\n")
    text = text.replace(agent4, "goal = [-4.0, 3.0]\n")
    return text + EXTRA_OBSTACLE


def _record(path: Path, toml_text: str) -> Path:
    return record_run(path, toml_text)


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("records")
    return {
        "paper": _record(tmp / "paper.mcap", PAPER.read_text(encoding="utf-8")),
        "varied": _record(tmp / "varied.mcap", _varied_toml()),
        "collision": _record(tmp / "collision.mcap", COLLISION.read_text(encoding="utf-8")),
    }


@pytest.fixture(scope="module", params=["paper", "varied", "collision"])
def rec(request: pytest.FixtureRequest, records: dict[str, Path]) -> RecordData:
    return read_record(records[request.param])


def _violations(rec: RecordData) -> list[Event]:
    return [e for e in rec.events if e.kind == "violation"]


def _lines(ax: Axes, gid: str) -> list[Line2D]:
    return [ln for ln in ax.lines if ln.get_gid() == gid]


def _xy(line: Line2D) -> tuple[list[float], list[float]]:
    return np.asarray(line.get_xdata()).tolist(), np.asarray(line.get_ydata()).tolist()


def _line(ax: Axes, gid: str) -> Line2D:
    found = _lines(ax, gid)
    assert len(found) == 1, f"{len(found)} lines with gid {gid!r}"
    return found[0]


def _circle(ax: Axes, gid: str) -> Circle:
    found: list[Patch] = [p for p in ax.patches if p.get_gid() == gid]
    assert len(found) == 1, f"{len(found)} patches with gid {gid!r}"
    assert isinstance(found[0], Circle), gid
    return found[0]


def _paths_axes(rec: RecordData) -> Axes:
    fig = paths_figure(rec)
    assert isinstance(fig, Figure)
    assert len(fig.axes) == 1
    return fig.axes[0]


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


# ---- Fig. 1: paths.png ------------------------------------------------------------------------


def test_one_path_line_per_agent_with_the_recorded_positions(rec: RecordData) -> None:
    ax = _paths_axes(rec)
    paths = [ln for ln in ax.lines if str(ln.get_gid()).startswith("path:")]
    assert [ln.get_gid() for ln in paths] == [GID_PATH.format(i) for i in rec.scenario.ids]
    assert len(paths) == len(rec.scenario.agents) == len(rec.steps[0].x)
    for n, line in enumerate(paths):
        np.testing.assert_array_equal(line.get_xdata(), [s.x[n] for s in rec.steps])
        np.testing.assert_array_equal(line.get_ydata(), [s.y[n] for s in rec.steps])
    # the leader is named as such in the legend label, the followers are not
    for ag, line in zip(rec.scenario.agents, paths, strict=True):
        assert line.get_label() == f"agent {ag.id}" + (" (leader)" if ag.role == "leader" else "")


def test_starts_and_goals_are_marked_at_the_scenario_points(rec: RecordData) -> None:
    ax = _paths_axes(rec)
    for ag in rec.scenario.agents:
        start, goal = _line(ax, GID_START.format(ag.id)), _line(ax, GID_GOAL.format(ag.id))
        assert _xy(start) == ([ag.start[0]], [ag.start[1]])
        assert _xy(goal) == ([ag.goal[0]], [ag.goal[1]])
        assert start.get_marker() == "o" and goal.get_marker() == "x"


def test_the_disc_o_is_a_circle_of_radius_r0_at_the_centre(rec: RecordData) -> None:
    ax = _paths_axes(rec)
    region = _circle(ax, GID_REGION)
    assert region.get_center() == pytest.approx(rec.scenario.region.center)
    assert region.get_radius() == rec.scenario.region.R0
    assert not region.get_fill()


def test_each_obstacle_is_a_filled_disc_with_its_radius(rec: RecordData) -> None:
    ax = _paths_axes(rec)
    obstacles = [p for p in ax.patches if str(p.get_gid()).startswith("obstacle:")]
    assert len(obstacles) == len(rec.scenario.obstacles)
    for m, ob in enumerate(rec.scenario.obstacles):
        disc = _circle(ax, GID_OBSTACLE.format(m))
        assert disc.get_center() == pytest.approx(ob.center)
        assert disc.get_radius() == ob.radius
        assert disc.get_fill()


def test_the_varied_scenario_really_has_two_obstacles(records: dict[str, Path]) -> None:
    rec = read_record(records["varied"])
    radii = [_circle(_paths_axes(rec), GID_OBSTACLE.format(m)).get_radius() for m in range(2)]
    assert radii == [0.2, 0.5]
    assert not [
        p
        for p in _paths_axes(read_record(records["collision"])).patches
        if str(p.get_gid()).startswith("obstacle:")
    ]


def test_agent_discs_at_start_and_end_have_the_scenario_radii(rec: RecordData) -> None:
    ax = _paths_axes(rec)
    last = rec.steps[-1]
    for n, ag in enumerate(rec.scenario.agents):
        start = _circle(ax, GID_START_DISC.format(ag.id))
        end = _circle(ax, GID_END_DISC.format(ag.id))
        assert start.get_center() == pytest.approx(ag.start)
        assert end.get_center() == pytest.approx((last.x[n], last.y[n]))
        assert start.get_radius() == end.get_radius() == ag.radius
        assert not start.get_fill() and end.get_fill()


def test_a_non_default_radius_and_the_default_radius_are_drawn(records: dict[str, Path]) -> None:
    rec = read_record(records["varied"])
    ax = _paths_axes(rec)
    default = AgentConfig.model_fields["radius"].default
    assert default > 0.0 and default != WIDE
    wide, plain = rec.scenario.agents[2], rec.scenario.agents[3]
    assert wide.radius == WIDE
    # the record's TOML gives agent 4 no radius: it has the config's default
    assert "radius" not in tomllib.loads(rec.config.toml)["agents"][3]
    for ag, expect in ((wide, WIDE), (plain, default)):
        for gid in (GID_START_DISC, GID_END_DISC):
            assert _circle(ax, gid.format(ag.id)).get_radius() == expect


def test_violations_are_marked_where_the_agents_were(records: dict[str, Path]) -> None:
    rec = read_record(records["collision"])
    viol = [e for e in rec.events if e.kind == "violation"]
    assert viol, "configs/collision.toml must produce a violation"
    row = {s.k: s for s in rec.steps}
    ids = list(rec.scenario.ids)
    expect = [
        (row[e.step].x[ids.index(i)], row[e.step].y[ids.index(i)]) for e in viol for i in e.agents
    ]
    marks = _line(_paths_axes(rec), GID_VIOLATIONS)
    assert list(zip(*_xy(marks), strict=True)) == expect
    assert marks.get_marker() == "X"


def test_no_violation_marker_without_a_violation(records: dict[str, Path]) -> None:
    for name in ("paper", "varied"):
        rec = read_record(records[name])
        assert not _violations(rec), name
        assert not _lines(_paths_axes(rec), GID_VIOLATIONS), name


def test_the_titles_name_the_run_its_mode_and_an_unfinished_record(
    records: dict[str, Path],
) -> None:
    rec = read_record(records["collision"])
    assert rec.complete
    for fig in (paths_figure(rec), constraints_figure(rec)):
        assert "collision (sim)" in fig.axes[0].get_title()
    torn = dataclasses.replace(rec, complete=False)
    for fig in (paths_figure(torn), constraints_figure(torn)):
        assert "collision (sim, record unfinished)" in fig.axes[0].get_title()


def test_the_view_shows_all_of_o_unless_it_dwarfs_the_paths(records: dict[str, Path]) -> None:
    for name, whole in (("paper", True), ("collision", False)):
        rec = read_record(records[name])
        ax = _paths_axes(rec)
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        xs = [x for s in rec.steps for x in s.x]
        ys = [y for s in rec.steps for y in s.y]
        assert x0 < min(xs) and max(xs) < x1 and y0 < min(ys) and max(ys) < y1, name
        (cx, cy), r0 = rec.scenario.region.center, rec.scenario.region.R0
        shows_o = bool(x0 <= cx - r0 and cx + r0 <= x1 and y0 <= cy - r0 and cy + r0 <= y1)
        assert shows_o is whole, name
        notes = [t.get_text() for t in ax.texts if "extends beyond this view" in t.get_text()]
        assert len(notes) == (0 if whole else 1), name


# ---- Fig. 2: constraints.png ------------------------------------------------------------------


def test_one_curve_per_agent_and_the_zero_line_on_both_panels(rec: RecordData) -> None:
    """Each agent's least c_ij (solid) and least agent-obstacle c (dashed): the record's
    columns, over every step."""
    fig = constraints_figure(rec)
    assert len(fig.axes) == 2
    top, low = fig.axes
    ids = rec.ids
    gids = [GID_LEAST.format(i) for i in ids]
    gids += [GID_LEAST_OBSTACLE.format(i) for i in ids] if rec.scenario.obstacles else []
    assert len(gids) > 0
    t = rec.steps.t.tolist()
    for ax in (top, low):
        curves = [ln for ln in ax.lines if str(ln.get_gid()).startswith("c-least")]
        assert [ln.get_gid() for ln in curves] == gids
        for a, line in enumerate(curves[: len(ids)]):
            np.testing.assert_array_equal(line.get_xdata(), t)
            np.testing.assert_array_equal(line.get_ydata(), rec.steps.min_c_agents[:, a])
            assert line.get_linestyle() == "-"
        for a, line in enumerate(curves[len(ids) :]):
            np.testing.assert_array_equal(line.get_ydata(), rec.steps.min_c_obstacles[:, a])
            assert line.get_linestyle() == "--"
        zero = _line(ax, GID_ZERO)
        assert _xy(zero)[1] == [0.0, 0.0]
        others = {GID_ZERO, GID_VIOLATION_TIME, GID_VIOLATION_VALUE, *gids}
        assert {ln.get_gid() for ln in ax.lines} <= others
    assert top.get_yscale() == "linear"
    assert low.get_yscale() == "symlog"


def test_violations_are_marked_over_time_with_their_value(records: dict[str, Path]) -> None:
    rec = read_record(records["collision"])
    viol = [e for e in rec.events if e.kind == "violation"]
    assert viol and all(e.value is not None for e in viol)
    for ax in constraints_figure(rec).axes:
        times = _lines(ax, GID_VIOLATION_TIME)
        assert [_xy(ln)[0] for ln in times] == [[e.t, e.t] for e in viol]
        values = _lines(ax, GID_VIOLATION_VALUE)
        assert [_xy(ln) for ln in values] == [([e.t], [e.value]) for e in viol]
    for name in ("paper", "varied"):
        for ax in constraints_figure(read_record(records[name])).axes:
            assert not _lines(ax, GID_VIOLATION_TIME) and not _lines(ax, GID_VIOLATION_VALUE)


# ---- the files and the command ----------------------------------------------------------------


def test_every_png_is_written_into_a_created_folder(
    tmp_path: Path, records: dict[str, Path]
) -> None:
    out = tmp_path / "out" / "nested"
    paths = plot_record(records["paper"], out)
    assert paths == [out / name for name in ALL_PNGS]
    for p in paths:
        assert p.is_file()
        w, h = _png_size(p)
        assert 600 <= w <= 3000 and 500 <= h <= 3000, (p, w, h)
        img = imread(p)
        assert img.shape[:2] == (h, w)
        assert float(img[..., :3].min()) < 0.5  # not a blank canvas


def test_plot_cli_prints_the_paths(
    tmp_path: Path, records: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["plot", str(records["collision"]), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.split()
    assert out == [str(tmp_path / name) for name in ALL_PNGS]
    assert [Path(p).read_bytes()[:8] for p in out] == [PNG_MAGIC] * len(ALL_PNGS)


# ---- errors -----------------------------------------------------------------------------------


def test_a_non_record_raises_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a record\n")
    with pytest.raises(RecordError, match="not an MCAP file"):
        plot_record(bad, tmp_path / "out")
    with pytest.raises(RecordError, match="no such record"):
        plot_record(tmp_path / "missing.mcap", tmp_path / "out")
    assert not (tmp_path / "out").exists()  # nothing created for a bad record
    assert cli_main(["plot", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "error: RUN:" in capsys.readouterr().err


def test_an_unusable_output_folder_raises_bad_input(
    tmp_path: Path, records: dict[str, Path]
) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(BadInputError, match="not a directory"):
        plot_record(records["paper"], blocker)
    with pytest.raises(BadInputError, match="cannot create directory"):
        plot_record(records["paper"], blocker / "sub")
    assert blocker.read_text() == "x"


def test_a_record_without_steps_is_refused(tmp_path: Path) -> None:
    sc = loads_scenario(COLLISION.read_text(encoding="utf-8"))
    path = tmp_path / "nosteps.mcap"
    with open_recorder(path, sc):
        pass
    with pytest.raises(RecordError, match="no step"):
        plot_record(path, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    rec = read_record(path)
    for draw in (paths_figure, constraints_figure):
        with pytest.raises(RecordError, match="no step"):
            draw(rec)


def test_fleet_plot_without_matplotlib_says_which_extra_to_install(tmp_path: Path) -> None:
    """matplotlib is the optional extra 'plot': without it, a clear error and exit 3."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['matplotlib'] = None\n"  # as if it were not installed
        "from fleet.cli import main\n"
        f"sys.exit(main(['plot', {str(tmp_path / 'r.mcap')!r}, '--out', {str(tmp_path)!r}]))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 3, res.stderr
    assert "pip install" in res.stderr and "[plot]" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr, res.stderr


def test_the_paths_show_each_robots_body_at_its_last_pose(tmp_path: Path) -> None:
    """configs/mixed.toml: the GRITSbots' wheels and the car's chassis are drawn where each
    robot ended, turned by its last heading; the unicycle has none."""
    import math

    from matplotlib.patches import Polygon

    from fleet.core.robots import body_boxes
    from fleet.plot import GID_END_BODY
    from fleet.record.reader import read_record

    mixed = Path(__file__).resolve().parents[2] / "configs" / "mixed.toml"
    text = mixed.read_text(encoding="utf-8").replace("horizon = 60.0", "horizon = 2.0")
    rec = read_record(record_run(tmp_path / "mixed.mcap", text))
    sc = rec.scenario
    ax = paths_figure(rec).axes[0]
    last = rec.steps[len(rec.steps) - 1]
    for n, ag in enumerate(sc.agents):
        drawn = [p for p in ax.patches if p.get_gid() == GID_END_BODY.format(ag.id)]
        boxes = body_boxes(sc.robot_of(ag.id), ag.radius)
        assert len(drawn) == len(boxes) == {1: 0, 2: 2, 3: 1, 4: 2}[ag.id]
        for poly, (cx, cy, _, _) in zip(drawn, boxes, strict=True):
            assert isinstance(poly, Polygon)
            x, y, th = last.x[n], last.y[n], last.theta[n]
            centre = poly.get_xy()[:4].mean(axis=0)
            want = (
                x + math.cos(th) * cx - math.sin(th) * cy,
                y + math.sin(th) * cx + math.cos(th) * cy,
            )
            assert tuple(centre) == pytest.approx(want, abs=1e-9)
