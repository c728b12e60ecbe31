"""``fleet plot``'s plots over time: V_i, u and omega, and the links' timeline with the ages of
the positions used. Each is checked through its artists (found by ``gid``) against the record
it was drawn from, and as a PNG that is not blank."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.image import imread
from matplotlib.lines import Line2D
from simhelp import record_run

from fleet.core.config import loads_scenario
from fleet.core.errors import RecordError
from fleet.plot import (
    COMMANDS_PNG,
    GID_AGE,
    GID_LINK_HEARD,
    GID_LINK_UNHEARD,
    GID_OMEGA,
    GID_U,
    GID_V,
    LINK_HEARD,
    LINK_OUT,
    LINK_UNHEARD,
    LINKS_PNG,
    LYAPUNOV_PNG,
    commands_figure,
    link_states,
    links_figure,
    lyapunov_figure,
    plot_record,
)
from fleet.record import open_recorder
from fleet.record.reader import RecordData, read_record

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _record(path: Path, config: Path) -> Path:
    return record_run(path, config.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("series")
    names = ("paper", "lossy_collision", "out_of_range")
    return {n: _record(tmp / f"{n}.mcap", CONFIGS / f"{n}.toml") for n in names}


def _line(fig: Figure, gid: str) -> Line2D:
    found = [ln for ax in fig.axes for ln in ax.lines if ln.get_gid() == gid]
    assert len(found) == 1, f"{len(found)} lines with gid {gid!r}"
    return found[0]


def _ydata(line: Line2D) -> list[float]:
    return np.asarray(line.get_ydata(), dtype=float).tolist()


def _bars(ax: Axes, gid: str) -> list[tuple[float, float]]:
    """The (start, length) spans of a broken_barh, from its rectangles."""
    found = [c for c in ax.collections if c.get_gid() == gid]
    if not found:
        return []
    assert len(found) == 1 and isinstance(found[0], PolyCollection)
    spans = []
    for path in found[0].get_paths():
        xs = path.vertices[:, 0]
        spans.append((float(xs.min()), float(xs.max() - xs.min())))
    return sorted(spans)


@pytest.mark.parametrize("name", ["paper", "lossy_collision"])
def test_v_u_and_omega_are_the_records_commands(records: dict[str, Path], name: str) -> None:
    rec = read_record(records[name])
    t = [s.t for s in rec.steps]
    lyap = lyapunov_figure(rec)
    cmds = commands_figure(rec)
    for n, i in enumerate(rec.ids):
        for fig, gid, col in ((lyap, GID_V, 2), (cmds, GID_U, 0), (cmds, GID_OMEGA, 1)):
            line = _line(fig, gid.format(i))
            assert np.asarray(line.get_xdata()).tolist() == t
            assert _ydata(line) == [s.cmd[n][col] for s in rec.steps], (gid, i)
    # the paper's agents slow down to their goals: V and u fall to about 0
    if name == "paper":
        for i in rec.ids:
            assert _ydata(_line(lyap, GID_V.format(i)))[-1] < 0.01
            assert _ydata(_line(cmds, GID_U.format(i)))[0] > 0.4


def _expected_states(rec: RecordData) -> list[list[int]]:
    """Per link, per step: out of range, in range but unheard, or heard (computed plainly)."""
    out = []
    column = {i: n for n, i in enumerate(rec.ids)}
    for n, (i, j) in enumerate(rec.layout.links):
        row = []
        for s in rec.steps:
            if not s.links[n]:
                row.append(LINK_OUT)
            elif j in s.heard[column[i]]:
                row.append(LINK_HEARD)
            else:
                row.append(LINK_UNHEARD)
        out.append(row)
    return out


@pytest.mark.parametrize("name", ["paper", "lossy_collision", "out_of_range"])
def test_link_states_and_ages_are_the_records(records: dict[str, Path], name: str) -> None:
    rec = read_record(records[name])
    ls = link_states(rec)
    assert ls.stride == 1
    want = _expected_states(rec)
    assert ls.state.T.tolist() == want
    column = {i: n for n, i in enumerate(rec.ids)}
    dt = rec.scenario.run.dt
    for n, (i, j) in enumerate(rec.layout.links):
        for row, s in enumerate(rec.steps):
            heard = s.heard[column[i]]
            if j in heard:
                assert ls.age[row, n] == s.age_steps[column[i]][heard.index(j)] * dt
            else:
                assert np.isnan(ls.age[row, n])
    if name == "lossy_collision":  # lost messages: the link is in range but unheard a while
        assert (ls.state == LINK_UNHEARD).any() and np.nanmax(ls.age) > 0.1
    if name == "out_of_range":  # a link leaves the range
        assert (ls.state == LINK_OUT).any()


@pytest.mark.parametrize("name", ["lossy_collision", "out_of_range"])
def test_the_links_timeline_draws_each_state_where_it_was(
    records: dict[str, Path], name: str
) -> None:
    rec = read_record(records[name])
    fig = links_figure(rec)
    top = fig.axes[0]
    dt = rec.scenario.run.dt
    t = [s.t for s in rec.steps]
    for (i, j), states in zip(rec.layout.links, _expected_states(rec), strict=True):
        for state, gid in ((LINK_HEARD, GID_LINK_HEARD), (LINK_UNHEARD, GID_LINK_UNHEARD)):
            drawn = _bars(top, gid.format(i, j))
            covered = sum(length for _, length in drawn)
            assert covered == pytest.approx(states.count(state) * dt, abs=1e-9), (i, j, state)
            for start, length in drawn:  # each span is of steps in that state
                first = t.index(pytest.approx(start, abs=1e-12))
                steps = round(length / dt)
                assert states[first : first + steps] == [state] * steps
        age = _line(fig, GID_AGE.format(i, j))
        assert len(age.get_xdata()) == len(rec.steps)
    labels = [tick.get_text() for tick in top.get_yticklabels()]
    if name == "lossy_collision":  # the radio's loss rate on that link, from the summary
        assert rec.summary is not None and rec.summary.link_stats is not None
        (st,) = rec.summary.link_stats
        rate = st.lost / (st.lost + st.delivered)
        assert 0.1 < rate < 0.9
        assert labels == [f"2 ← 1 (loss {100 * rate:.0f}%)"]


def test_a_fleet_of_one_has_no_links_and_says_so(tmp_path: Path) -> None:
    text = (
        '[run]\nname = "solo"\nhorizon = 1.0\n[region]\ncenter = [0.0, 0.0]\nR0 = 5.0\n'
        '[[agents]]\nid = 1\nrole = "leader"\nstart = [0.0, 0.0]\ngoal = [1.0, 0.0]\n'
        "k = 0.5\nlambda = 5.0\n"
    )
    path = _record(tmp_path / "solo.mcap", _write(tmp_path, text))
    fig = links_figure(read_record(path))
    words = " ".join(t.get_text() for ax in fig.axes for t in ax.texts)
    assert "no links" in words


def _write(tmp: Path, text: str) -> Path:
    p = tmp / "s.toml"
    p.write_text(text, encoding="utf-8")
    return p


def test_the_new_pngs_are_written_and_not_blank(tmp_path: Path, records: dict[str, Path]) -> None:
    written = plot_record(records["lossy_collision"], tmp_path)
    for name in (LYAPUNOV_PNG, COMMANDS_PNG, LINKS_PNG):
        p = tmp_path / name
        assert p in written and p.stat().st_size > 10_000
        img = imread(p)
        h, w = img.shape[:2]
        assert w >= 600 and h >= 400
        assert float(img[..., :3].min()) < 0.5  # something dark is drawn
        assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 50  # not flat


def test_a_record_without_steps_is_refused(tmp_path: Path) -> None:
    sc = loads_scenario((CONFIGS / "paper.toml").read_text(encoding="utf-8"))
    path = tmp_path / "nosteps.mcap"
    with open_recorder(path, sc):
        pass
    rec = read_record(path)
    for draw in (lyapunov_figure, commands_figure, links_figure):
        with pytest.raises(RecordError, match="no step"):
            draw(rec)
