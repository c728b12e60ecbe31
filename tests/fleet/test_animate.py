"""``fleet animate``: a GIF of many frames that differ, drawn from the record (the moving
artists are where the record says at each frame's step), and clear errors."""

from __future__ import annotations

import hashlib
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from simhelp import record_run

from fleet.animate import GID_CLOCK, _Scene, animate, animate_record
from fleet.cli import main as cli_main
from fleet.html import frame_rows
from fleet.record.reader import read_record

CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def _record(path: Path, config: Path) -> Path:
    return record_run(path, config.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("animate")
    return {
        n: _record(tmp / f"{n}.mcap", CONFIGS / f"{n}.toml") for n in ("paper", "lossy_collision")
    }


def _frames(path: Path) -> list[Image.Image]:
    with Image.open(path) as img:
        assert img.format == "GIF"
        out = []
        for n in range(img.n_frames):
            img.seek(n)
            out.append(img.convert("RGB"))
        return out


def test_the_gif_has_many_frames_that_differ(tmp_path: Path, records: dict[str, Path]) -> None:
    out = tmp_path / "run.gif"
    drawn = animate(read_record(records["lossy_collision"]), out, frames=24, dpi=40, fps=10)
    assert drawn == 24
    frames = _frames(out)
    # every drawn frame moved something (the held last frame merges into one)
    assert len(frames) >= 20, len(frames)
    distinct = {hashlib.sha256(f.tobytes()).hexdigest() for f in frames}
    assert len(distinct) >= 20
    assert frames[0].size == frames[-1].size and frames[0].size[0] >= 250
    first, last = np.asarray(frames[0], dtype=int), np.asarray(frames[-1], dtype=int)
    assert (np.abs(first - last).sum(axis=2) > 60).sum() > 200  # the agents moved
    assert len(np.unique(first.reshape(-1, 3), axis=0)) > 8  # a drawing, not a flat frame


def test_each_frame_shows_its_steps_poses_links_and_clock(records: dict[str, Path]) -> None:
    rec = read_record(records["paper"])
    rows = frame_rows(len(rec.steps), 30)
    scene = _Scene(rec, rows)
    for f in (0, 7, len(rows) - 1):
        scene.show(f)
        s = rec.steps[rows[f]]
        for n, robot in enumerate(scene.robots):
            assert robot.center == (s.x[n], s.y[n])
            assert robot.get_radius() == rec.scenario.agents[n].radius
            xs, ys = scene.trails[n].get_data()
            assert len(xs) == rows[f] + 1 and (xs[-1], ys[-1]) == (s.x[n], s.y[n])
            hx, hy = scene.headings[n].get_data()
            angle = np.arctan2(hy[1] - hy[0], hx[1] - hx[0])
            assert np.cos(angle - s.theta[n]) == pytest.approx(1.0)
        # every link up (over the paper's perfect radio: in range, distance < 2 R0)
        r2 = (2.0 * rec.scenario.region.R0) ** 2
        up = [
            (i, j)
            for i, j in rec.scenario.hearing_pairs()
            if (s.x[rec.ids.index(i)] - s.x[rec.ids.index(j)]) ** 2
            + (s.y[rec.ids.index(i)] - s.y[rec.ids.index(j)]) ** 2
            < r2
        ]
        assert len(scene.links.get_segments()) == len(up) == 6
        assert scene.clock.get_gid() == GID_CLOCK
        assert f"t = {s.t:6.2f} s" in scene.clock.get_text()


def test_violations_appear_when_they_happen(records: dict[str, Path]) -> None:
    rec = read_record(records["lossy_collision"])
    viol = next(e for e in rec.events if e.kind == "violation")
    rows = list(range(len(rec.steps)))
    scene = _Scene(rec, rows)
    before = next(r for r, s in enumerate(rec.steps) if s.k == viol.step) - 1
    scene.show(before)
    assert len(scene.viol.get_xdata()) == 0 and "violation" not in scene.clock.get_text()
    scene.show(before + 1)
    assert len(scene.viol.get_xdata()) == len(viol.agents)
    assert "1 violation" in scene.clock.get_text()


def test_fleet_animate_prints_the_file_and_its_frames(
    tmp_path: Path, records: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    rec = tmp_path / "copy.mcap"
    shutil.copy(records["lossy_collision"], rec)
    args = ["animate", str(rec), "--frames", "12", "--dpi", "30", "--fps", "5"]
    assert cli_main(args) == 0
    out = tmp_path / "copy.gif"  # the default: the record's name
    assert capsys.readouterr().out.strip() == f"{out} (12 frames)"
    assert len(_frames(out)) >= 10


@pytest.mark.parametrize(
    ("args", "code", "words"),
    [
        (["--out", "{tmp}/run.png"], 2, "--out: "),
        (["--out", "{tmp}"], 2, "must end in .gif or .mp4"),
        (["--fps", "0"], 2, "argument --fps: expected 1 to 60, got 0"),
        (["--frames", "many"], 2, "argument --frames: expected a whole number"),
    ],
)
def test_bad_options_exit_2_naming_them(
    tmp_path: Path, records: dict[str, Path], args: list[str], code: int, words: str
) -> None:
    argv = ["animate", str(records["paper"]), *(a.format(tmp=tmp_path) for a in args)]
    res = subprocess.run(
        [sys.executable, "-m", "fleet.cli", *argv],
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert res.returncode == code, res.stderr
    assert words in res.stderr and "Traceback" not in res.stderr, res.stderr


@pytest.mark.parametrize("what", ["missing", "not a record"])
def test_a_bad_record_exits_2_naming_the_file(
    tmp_path: Path, what: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "run.mcap"
    if what == "not a record":
        path.write_text("hello\n")
    assert cli_main(["animate", str(path), "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert "fleet animate: error: RUN:" in err and str(path) in err
    assert not (tmp_path / "x.gif").exists()


def test_an_mp4_without_ffmpeg_exits_3_saying_what_to_install(
    tmp_path: Path,
    records: dict[str, Path],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from matplotlib import animation

    monkeypatch.setattr(animation.writers, "is_available", lambda name: False)  # no ffmpeg
    assert cli_main(["animate", str(records["paper"]), "--out", str(tmp_path / "r.mp4")]) == 3
    err = capsys.readouterr().err
    assert "ffmpeg" in err and "r.mp4" in err and ".gif" in err
    assert not (tmp_path / "r.mp4").exists()


@pytest.mark.skipif(shutil.which("ffmpeg") is None, reason="no ffmpeg (apt-get install ffmpeg)")
def test_an_mp4_with_ffmpeg(tmp_path: Path, records: dict[str, Path]) -> None:
    out, frames = animate_record(records["lossy_collision"], tmp_path / "r.mp4", frames=12, dpi=40)
    assert frames == 12 and out.stat().st_size > 1000
    assert out.read_bytes()[4:8] == b"ftyp"  # an MP4 container


def test_fleet_animate_without_matplotlib_says_which_extra_to_install(tmp_path: Path) -> None:
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"
        "from fleet.cli import main\n"
        f"sys.exit(main(['animate', {str(tmp_path / 'r.mcap')!r}]))"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert res.returncode == 3, res.stderr
    assert "pip install" in res.stderr and "[plot]" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr, res.stderr


def test_each_robot_is_drawn_with_its_body_turned_by_its_heading(tmp_path: Path) -> None:
    """configs/mixed.toml with agent 2 a point mass (under cbf_qp): every box of every body
    (fleet.core.robots.body_boxes) is drawn, to scale, in the robot's frame at each step."""
    from fleet.core.robots import body_boxes

    text = (CONFIGS / "mixed.toml").read_text(encoding="utf-8")
    text = text.replace("horizon = 60.0", "horizon = 3.0").replace(
        'phi_dot = "finite_difference"', 'phi_dot = "finite_difference"\nlaw = "cbf_qp"'
    )
    text = text.replace(
        'hears = [1]\nmodel = "diff_drive"', 'hears = [1]\nmodel = "double_integrator"'
    )
    rec = read_record(record_run(tmp_path / "mixed.mcap", text))
    sc = rec.scenario
    boxes = [
        (n, b) for n, a in enumerate(sc.agents) for b in body_boxes(sc.robot_of(a.id), a.radius)
    ]
    models = [sc.robot_of(a.id).model for a in sc.agents]
    assert models == ["unicycle", "double_integrator", "bicycle", "diff_drive"]
    assert len(boxes) == 0 + 4 + 1 + 2
    rows = frame_rows(len(rec.steps), 10)
    scene = _Scene(rec, rows)
    for f in (0, len(rows) - 1):
        scene.show(f)
        s = rec.steps[rows[f]]
        polys = scene.bodies.get_paths()
        assert len(polys) == len(boxes)
        for path, (n, (cx, cy, length, width)) in zip(polys, boxes, strict=True):
            corners = path.vertices[:4]
            x, y, th = s.x[n], s.y[n], s.theta[n]
            centre = corners.mean(axis=0)
            want = (
                x + math.cos(th) * cx - math.sin(th) * cy,
                y + math.sin(th) * cx + math.cos(th) * cy,
            )
            assert centre == pytest.approx(want, abs=1e-9)
            sides = np.linalg.norm(np.diff(np.vstack([corners, corners[:1]]), axis=0), axis=1)
            assert sorted(sides) == pytest.approx(sorted([length, width] * 2), abs=1e-9)
