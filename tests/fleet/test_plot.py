"""``fleet plot``: two real PNGs that show what the paper's Figs. 1 and 2 show, and clear errors."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.image import imread

from fleet.cli import main as cli_main
from fleet.core.config import loads_scenario
from fleet.core.errors import BadInputError, RecordError
from fleet.core.record import Recorder
from fleet.plot import plot_record
from fleet.sim import run_sim

REPO = Path(__file__).resolve().parents[2]
PAPER = REPO / "configs" / "paper.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
COLLIDE = """
[run]
name = "collide"
[region]
center = [0.0, 0.0]
R0 = 20.0
[[agents]]
id = 1
role = "leader"
start = [-2.0, 0.0]
goal = [2.0, 0.0]
k = 1.0
lambda = 5.0
[[agents]]
id = 2
start = [0.0, -2.0]
goal = [0.0, 2.0]
k = 1.0
lambda = 5.0
"""


def _record(path: Path, toml_text: str) -> Path:
    sc = loads_scenario(toml_text)
    with Recorder(path, sc, toml_text=toml_text) as rec:
        res = run_sim(sc, rec)
        rec.finish({"reason": res.reason})
    return path


@pytest.fixture(scope="module")
def paper_pngs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    tmp = tmp_path_factory.mktemp("plot")
    rec = _record(tmp / "paper.mcap", PAPER.read_text())
    return rec, plot_record(rec, tmp / "out" / "nested")  # the folder is created


@pytest.fixture(scope="module")
def collide(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Path]]:
    tmp = tmp_path_factory.mktemp("collide")
    rec = _record(tmp / "collide.mcap", COLLIDE)
    return rec, plot_record(rec, tmp)


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC, f"{path} is not a PNG"
    assert head[12:16] == b"IHDR"
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _pixels_near(img: Any, rgb: tuple[float, ...], tol: float = 0.02) -> int:
    d = np.abs(img[..., :3] - np.asarray(rgb[:3], dtype=np.float32)).max(axis=-1)
    return int((d <= tol).sum())


def test_both_pngs_are_written_and_sensible(paper_pngs: tuple[Path, list[Path]]) -> None:
    _, paths = paper_pngs
    assert [p.name for p in paths] == ["paths.png", "constraints.png"]
    for p in paths:
        assert p.is_file()
        w, h = _png_size(p)
        assert 600 <= w <= 3000 and 500 <= h <= 3000, (p, w, h)
        assert p.stat().st_size > 30_000  # something is drawn, not a blank canvas
        img = imread(p)
        assert img.shape[:2] == (h, w)
        white = _pixels_near(img, (1.0, 1.0, 1.0))
        assert white < 0.97 * w * h


def test_paths_png_draws_each_agent_obstacle_and_disc(paper_pngs: tuple[Path, list[Path]]) -> None:
    _, (paths, _) = paper_pngs
    img = imread(paths)
    tab10 = colormaps["tab10"]
    for k in range(4):  # one colour per agent: each path has many pixels of its own colour
        assert _pixels_near(img, tab10(k)) > 300, f"agent colour {k} missing"
    assert _pixels_near(img, tab10(4)) < 50  # no fifth agent
    assert _pixels_near(img, (0.45, 0.45, 0.45), tol=0.01) > 200  # the obstacle's filled disc
    assert _pixels_near(img, (0.0, 0.0, 0.0), tol=0.05) > 2000  # disc O, axes, text
    assert _pixels_near(img, (1.0, 0.0, 0.0), tol=0.05) == 0  # no violation marker


def test_violations_are_marked_in_both_figures(
    collide: tuple[Path, list[Path]], paper_pngs: tuple[Path, list[Path]]
) -> None:
    _, (_, paper_constraints) = paper_pngs
    for p in collide[1]:
        assert _pixels_near(imread(p), (1.0, 0.0, 0.0), tol=0.05) > 50, p
    assert _pixels_near(imread(paper_constraints), (1.0, 0.0, 0.0), tol=0.05) == 0


def test_plot_cli_prints_the_two_paths(
    tmp_path: Path, collide: tuple[Path, list[Path]], capsys: pytest.CaptureFixture[str]
) -> None:
    rec, _ = collide
    assert cli_main(["plot", str(rec), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.split()
    assert out == [str(tmp_path / "paths.png"), str(tmp_path / "constraints.png")]
    assert [Path(p).read_bytes()[:8] for p in out] == [PNG_MAGIC, PNG_MAGIC]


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
    tmp_path: Path, paper_pngs: tuple[Path, list[Path]]
) -> None:
    rec, _ = paper_pngs
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(BadInputError, match="not a directory"):
        plot_record(rec, blocker)
    with pytest.raises(BadInputError, match="cannot create directory"):
        plot_record(rec, blocker / "sub")


def test_a_record_without_steps_is_refused(tmp_path: Path) -> None:
    sc = loads_scenario(COLLIDE)
    path = tmp_path / "nosteps.mcap"
    with Recorder(path, sc):
        pass
    with pytest.raises(RecordError, match="no step"):
        plot_record(path, tmp_path)
