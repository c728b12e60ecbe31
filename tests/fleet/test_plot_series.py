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


def _in_range(rec: RecordData) -> list[list[bool]]:
    """Per allowed link, per step: is it in range (distance < 2 R0), from the positions."""
    r2 = (2.0 * rec.scenario.region.R0) ** 2
    column = {i: n for n, i in enumerate(rec.ids)}
    out = []
    for i, j in rec.scenario.hearing_pairs():
        a, b = column[i], column[j]
        dx = rec.steps.x[:, a] - rec.steps.x[:, b]
        dy = rec.steps.y[:, a] - rec.steps.y[:, b]
        out.append((dx * dx + dy * dy < r2).tolist())
    return out


def _expected_states(rec: RecordData) -> list[list[int]]:
    """Per link, per step, from its events alone (computed plainly): heard until it drops,
    out of range (cause "range") or unheard (any other cause) until it is restored."""
    out = []
    for i, j in rec.scenario.hearing_pairs():
        flips = {
            e.step: (
                LINK_HEARD
                if e.kind == "link_restored"
                else LINK_OUT
                if e.cause == "range"
                else LINK_UNHEARD
            )
            for e in rec.events
            if e.kind in ("link_drop", "link_restored") and e.agents == [i, j]
        }
        state, row = LINK_HEARD, []
        for s in rec.steps:
            state = flips.get(s.k, state)
            row.append(state)
        out.append(row)
    return out


@pytest.mark.parametrize("name", ["paper", "lossy_collision", "out_of_range"])
def test_link_states_are_the_link_events(records: dict[str, Path], name: str) -> None:
    rec = read_record(records[name])
    ls = link_states(rec)
    assert ls.stride == 1 and ls.links == list(rec.scenario.hearing_pairs())
    want = _expected_states(rec)
    assert ls.state.T.tolist() == want
    # and they are what the positions say: out of range exactly while the distance is 2 R0 or
    # more; over the perfect radio heard exactly while in range
    for states, in_range in zip(want, _in_range(rec), strict=True):
        assert all((st == LINK_OUT) == (not r) for st, r in zip(states, in_range, strict=True))
    if name == "lossy_collision":  # lost messages: the link is in range but unheard a while
        assert (ls.state == LINK_UNHEARD).any()
        assert int(rec.steps.oldest.max()) * rec.scenario.run.dt > 0.1  # an old position used
    else:
        assert not (ls.state == LINK_UNHEARD).any()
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
    column = {i: n for n, i in enumerate(rec.ids)}
    for (i, j), states in zip(rec.scenario.hearing_pairs(), _expected_states(rec), strict=True):
        for state, gid in ((LINK_HEARD, GID_LINK_HEARD), (LINK_UNHEARD, GID_LINK_UNHEARD)):
            drawn = _bars(top, gid.format(i, j))
            covered = sum(length for _, length in drawn)
            assert covered == pytest.approx(states.count(state) * dt, abs=1e-9), (i, j, state)
            for start, length in drawn:  # each span is of steps in that state
                first = t.index(pytest.approx(start, abs=1e-12))
                steps = round(length / dt)
                assert states[first : first + steps] == [state] * steps
        age = _line(fig, GID_AGE.format(i))  # the oldest position the hearer used, in s
        oldest = rec.steps.oldest[:, column[i]]
        want = np.where(oldest >= 0, oldest * dt, np.nan)
        np.testing.assert_array_equal(np.asarray(age.get_ydata(), dtype=float), want)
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


def test_the_links_timeline_shows_what_the_medium_did(tmp_path: Path) -> None:
    """configs/warehouse.toml, 3 s: links silent for a shelf in the line of sight are purple
    (cause "los"), links silent for collisions on the air red; each drawn where its events
    say, and the row labels give the air's and the line of sight's shares and the SNR."""
    from fleet.plot import GID_LINK_BLOCKED, LINK_BLOCKED, LINK_CONGESTED

    text = (CONFIGS / "warehouse.toml").read_text(encoding="utf-8")
    text = text.replace("horizon = 90.0", "horizon = 3.0")
    rec = read_record(record_run(tmp_path / "warehouse.mcap", text))
    ls = link_states(rec)
    assert (ls.state == LINK_BLOCKED).any() and (ls.state == LINK_CONGESTED).any()
    last = ls.state[-1]
    for n, pair in enumerate(ls.links):
        drops = [e for e in rec.events if e.kind == "link_drop" and tuple(e.agents) == pair]
        restores = [e for e in rec.events if e.kind == "link_restored" and tuple(e.agents) == pair]
        if drops and (not restores or drops[-1].step > restores[-1].step):
            want = {"los": LINK_BLOCKED, "range": LINK_OUT}.get(drops[-1].cause, LINK_CONGESTED)
            if drops[-1].cause in ("los", "collided", "corrupted", "queued_drop", "range"):
                assert last[n] == want, (pair, drops[-1].cause)
    fig = links_figure(rec)
    top = fig.axes[0]
    drawn = {c.get_gid().split(":")[0] for c in top.collections if c.get_gid()}
    assert GID_LINK_BLOCKED.split(":")[0] in drawn  # the least heard links are shown: shelves'
    legend = [t.get_text() for t in top.get_legend().get_texts()]
    assert "line of sight blocked" in legend and "lost on the air" in legend
    labels = [t.get_text() for t in top.get_yticklabels()]
    assert any("los 100%" in x for x in labels), labels  # the least heard: behind shelves
    from fleet.plot import _quality

    st = {"sent": 200, "collided": 50, "corrupted": 10, "blocked_los": 20, "mean_snr_db": 41.2}
    assert _quality(st, 0.05) == " (loss 5%, air 30%, los 10%, SNR 41 dB)"
    assert _quality({"sent": 0}, None) == ""
