"""``fleet html``: the page embeds the record's data (checked against the record), decimates
long records as documented, is self-contained, and renders in a real headless browser.

The browser tests need Debian's ``chromium-headless-shell`` (or ``chromium``); without one
they skip, saying so (``.ci/run`` installs it, best effort)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image, ImageChops
from simhelp import record_run

from fleet.cli import main as cli_main
from fleet.core.config import loads_scenario
from fleet.core.errors import RecordError
from fleet.core.wire import Event
from fleet.html import (
    MAX_EVENTS,
    MAX_FRAMES,
    extract_data,
    frame_budget,
    frame_rows,
    page_data,
    render_page,
    write_html,
)
from fleet.record import open_recorder
from fleet.record.reader import RecordData, read_record

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
#: a deadline for one browser call (it takes well under a second on an idle machine)
BROWSER_DEADLINE_S = 120.0


def _record(path: Path, config: Path) -> Path:
    return record_run(path, config.read_text(encoding="utf-8"))


@pytest.fixture(scope="module")
def records(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("html-records")
    names = ("paper", "lossy_collision", "out_of_range")
    return {n: _record(tmp / f"{n}.mcap", CONFIGS / f"{n}.toml") for n in names}


def _collision_min(rec: RecordData, rows: range | list[int]) -> float | None:
    vals = [
        v
        for r in rows
        for v in (*rec.steps[r].min_c_agents, *rec.steps[r].min_c_obstacles)
        if math.isfinite(v)
    ]
    return min(vals) if vals else None


# ---- decimation -------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 5, 1999, 2000])
def test_a_short_record_keeps_every_step(n: int) -> None:
    assert frame_rows(n, 2000) == list(range(n))


@pytest.mark.parametrize(
    ("n", "cap"), [(2001, 2000), (6001, 2000), (10**6, 2000), (7, 2), (100, 3)]
)
def test_a_long_record_is_every_sth_step_and_its_last(n: int, cap: int) -> None:
    rows = frame_rows(n, cap)
    stride = math.ceil((n - 1) / (cap - 1))
    assert len(rows) <= cap
    assert rows[0] == 0 and rows[-1] == n - 1
    assert rows[:-1] == list(range(0, n, stride))[: len(rows) - 1]
    gaps = {b - a for a, b in itertools.pairwise(rows)}
    assert max(gaps) == stride and all(0 < g <= stride for g in gaps)


def test_the_frame_budget_shrinks_with_the_fleet() -> None:
    assert frame_budget(4) == MAX_FRAMES
    assert frame_budget(1000) == 500  # 1.5 M pose numbers: 3 a pose
    assert frame_budget(10**7) == 2
    with pytest.raises(ValueError, match="at least 2"):
        frame_rows(10, 1)


def test_min_c_keeps_the_least_value_of_the_steps_each_frame_stands_for(
    records: dict[str, Path],
) -> None:
    """Decimated to 40 frames, the lossy collision's min-c curve still holds its violation:
    each frame's value is the least over the steps since the previous frame."""
    rec = read_record(records["lossy_collision"])
    data = page_data(rec, max_frames=40)
    rows = frame_rows(len(rec.steps), 40)
    assert len(data["frames"]["k"]) == len(rows) <= 40
    assert data["frames"]["k"] == [rec.steps[r].k for r in rows]
    prev = -1
    for f, r in enumerate(rows):
        want = _collision_min(rec, range(prev + 1, r + 1))
        assert want is not None
        assert data["min_c"][f] == pytest.approx(want, rel=1e-5), f
        prev = r
    least = _collision_min(rec, range(len(rec.steps)))
    assert least is not None and least < 0  # the violation
    assert min(v for v in data["min_c"] if v is not None) == pytest.approx(least, rel=1e-5)
    # every event still points at a frame, the first at or after its step
    for e in data["events"]:
        f = e["frame"]
        assert data["frames"]["k"][f] >= e["step"]
        assert f == 0 or data["frames"]["k"][f - 1] < e["step"]


def test_a_long_record_is_cut_to_the_frame_budget(tmp_path: Path) -> None:
    """5,000 steps give at most MAX_FRAMES frames, evenly, whether the page decimates the
    steps read or the file is read decimated (as fleet html does): the same page."""
    text = (CONFIGS / "paper.toml").read_text(encoding="utf-8")
    text = text.replace("horizon = 60.0", "horizon = 49.99")
    text = text.replace("stop_when_done = true", "stop_when_done = false")
    path = record_run(tmp_path / "long.mcap", text)
    data = page_data(read_record(path))
    k = data["frames"]["k"]
    assert len(k) <= MAX_FRAMES
    assert data["stride"] == math.ceil(4999 / (MAX_FRAMES - 1)) == 3
    assert k[0] == 0 and k[-1] == 4999 and k[1] - k[0] == 3
    assert data["steps"] == 5000
    page = extract_data(write_html(path, tmp_path / "long.html").read_text(encoding="utf-8"))
    assert page == data


# ---- the embedded data ------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "lossy_collision", "out_of_range"])
def test_the_page_embeds_the_records_data(
    tmp_path: Path, records: dict[str, Path], name: str
) -> None:
    out = write_html(records[name], tmp_path / "page.html")
    data = extract_data(out.read_text(encoding="utf-8"))
    rec = read_record(records[name])
    sc = rec.scenario
    assert data["name"] == sc.run.name and data["mode"] == "sim" and data["complete"] is True
    assert data["steps"] == len(rec.steps) and data["stride"] == 1  # all fit
    assert data["region"] == {"center": list(sc.region.center), "R0": sc.region.R0}
    assert data["obstacles"] == [
        {"center": list(o.center), "radius": o.radius} for o in sc.obstacles
    ]
    assert [(a["id"], a["role"], a["radius"], a["start"], a["goal"]) for a in data["agents"]] == [
        (a.id, a.role, a.radius, list(a.start), list(a.goal)) for a in sc.agents
    ]
    fr = data["frames"]
    assert fr["k"] == [s.k for s in rec.steps]
    assert fr["t"] == pytest.approx([s.t for s in rec.steps], abs=1e-6)
    for n in range(len(sc.agents)):
        assert fr["x"][n] == pytest.approx([s.x[n] for s in rec.steps], abs=5e-5)
        assert fr["y"][n] == pytest.approx([s.y[n] for s in rec.steps], abs=5e-5)
        assert fr["theta"][n] == pytest.approx([s.theta[n] for s in rec.steps], abs=5e-4)
    # the links' states, rebuilt from their first state and flips: up in range, over the
    # perfect radio exactly while in range (distance < 2 R0); over the lossy one, up only
    # in range (and down while its messages are lost)
    assert data["links"] == [list(p) for p in sc.hearing_pairs()]
    r2 = (2.0 * sc.region.R0) ** 2
    for n, (first, flips) in enumerate(data["link_changes"]):
        state, flags = bool(first), []
        for f in range(len(rec.steps)):
            if f in flips:
                state = not state
            flags.append(state)
        i, j = (rec.ids.index(v) for v in data["links"][n])
        in_range = [(s.x[i] - s.x[j]) ** 2 + (s.y[i] - s.y[j]) ** 2 < r2 for s in rec.steps]
        if name == "lossy_collision":
            assert all(r for f, r in zip(flags, in_range, strict=True) if f)
        else:
            assert flags == in_range, data["links"][n]
    assert data["min_c"] == pytest.approx(
        [_collision_min(rec, [r]) for r in range(len(rec.steps))], rel=1e-5
    )
    assert [(e["kind"], e["step"], e["agents"]) for e in data["events"]] == [
        (e.kind, e.step, list(e.agents)) for e in rec.events
    ]
    assert data["events_total"] == len(rec.events)


def test_links_that_drop_show_as_flips(records: dict[str, Path]) -> None:
    """The out-of-range scenario drops a link: the page has that link flip to down."""
    rec = read_record(records["out_of_range"])
    data = page_data(rec)
    drops = [e for e in rec.events if e.kind == "link_drop"]
    assert drops
    flipped = [data["links"][n] for n, (_, flips) in enumerate(data["link_changes"]) if flips]
    assert drops[0].agents in flipped


def test_the_page_is_self_contained(tmp_path: Path, records: dict[str, Path]) -> None:
    text = write_html(records["paper"], tmp_path / "p.html").read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    for remote in ("src=", "href=", "<link", "@import", "url(", "http://", "https://"):
        assert remote not in text, remote
    assert text.count("<script") == 2 and text.count("</script>") == 2


def test_text_that_looks_like_markup_stays_data(records: dict[str, Path]) -> None:
    rec = read_record(records["paper"])
    nasty = "</script><script>alert(1)</script> & <b>"
    ev = Event(step=3, t=0.03, kind="violation", agents=[1, 2], detail=nasty)
    page = render_page(page_data(dataclasses.replace(rec, events=[ev])))
    assert page.count("</script>") == 2
    assert extract_data(page)["events"][0]["detail"] == nasty


def test_events_beyond_the_cap_keep_the_violations(records: dict[str, Path]) -> None:
    rec = read_record(records["paper"])
    drops = [
        Event(step=n % 1000, t=0.01 * (n % 1000), kind="link_drop", agents=[2, 1])
        for n in range(MAX_EVENTS)
    ]
    viol = [Event(step=900, t=9.0, kind="violation", agents=[1, 2], detail="c < 0")]
    data = page_data(dataclasses.replace(rec, events=drops + viol))
    kinds = [e["kind"] for e in data["events"]]
    assert len(kinds) == MAX_EVENTS and kinds.count("violation") == 1
    assert data["events_total"] == MAX_EVENTS + 1


# ---- the command and its errors ---------------------------------------------------------------


def test_fleet_html_writes_the_page_and_prints_its_path(
    tmp_path: Path, records: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sub" / "run.html"
    assert cli_main(["html", str(records["paper"]), "--out", str(out)]) == 0
    assert capsys.readouterr().out.split() == [str(out)]
    assert extract_data(out.read_text(encoding="utf-8"))["name"] == "paper"


def test_fleet_html_defaults_to_the_records_name(tmp_path: Path, records: dict[str, Path]) -> None:
    rec = tmp_path / "copy.mcap"
    shutil.copy(records["paper"], rec)
    assert cli_main(["html", str(rec)]) == 0
    assert (tmp_path / "copy.html").is_file()


@pytest.mark.parametrize("what", ["missing", "not a record", "empty"])
def test_a_bad_record_exits_2_naming_the_file(tmp_path: Path, what: str) -> None:
    path = tmp_path / "run.mcap"
    if what == "not a record":
        path.write_text("hello\n")
    elif what == "empty":
        path.write_bytes(b"")
    res = subprocess.run(
        [sys.executable, "-m", "fleet.cli", "html", str(path), "--out", str(tmp_path / "x.html")],
        capture_output=True,
        text=True,
        check=False,
        cwd=tmp_path,
    )
    assert res.returncode == 2, res.stderr
    assert str(path) in res.stderr and "fleet html: error: RUN:" in res.stderr, res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "x.html").exists()


def test_an_unwritable_out_exits_2_naming_it(
    tmp_path: Path, records: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["html", str(records["paper"]), "--out", str(tmp_path)]) == 2
    assert f"--out: {str(tmp_path)!r} is a directory" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli_main(["html", str(records["paper"]), "--out", str(blocker / "p.html")]) == 2
    assert "--out: cannot write" in capsys.readouterr().err
    copy = tmp_path / "copy.mcap"
    shutil.copy(records["paper"], copy)
    assert cli_main(["html", str(copy), "--out", str(copy)]) == 2
    assert "is the record itself" in capsys.readouterr().err
    assert read_record(copy).steps  # untouched


def test_a_record_without_steps_is_refused(tmp_path: Path) -> None:
    sc = loads_scenario((CONFIGS / "paper.toml").read_text(encoding="utf-8"))
    path = tmp_path / "nosteps.mcap"
    with open_recorder(path, sc):
        pass
    with pytest.raises(RecordError, match="no step"):
        write_html(path, tmp_path / "p.html")


# ---- in a real browser ------------------------------------------------------------------------


def _browser() -> str:
    for name in ("chromium-headless-shell", "chromium"):
        found = shutil.which(name)
        if found:
            return found
    pytest.skip("no headless Chromium (apt-get install chromium-headless-shell; .ci/run does it)")


def _chromium(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [
        _browser(),
        "--headless",
        "--no-sandbox",  # CI runs as root
        "--disable-gpu",
        "--use-angle=swiftshader",
        "--hide-scrollbars",
        f"--user-data-dir={tmp_path / 'profile'}",
        "--virtual-time-budget=10000",
        *args,
    ]
    res = subprocess.run(
        cmd, capture_output=True, text=True, check=False, timeout=BROWSER_DEADLINE_S
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return res


def _screenshot(tmp_path: Path, url: str, name: str) -> Image.Image:
    shot = tmp_path / name
    _chromium(tmp_path, "--window-size=1280,1000", f"--screenshot={shot}", url)
    assert shot.is_file(), "no screenshot written"
    with Image.open(shot) as img:
        return img.convert("RGB")


def _near(img: Image.Image, rgb: tuple[int, int, int], tol: int = 40) -> int:
    """Pixels within ``tol`` of ``rgb`` on every channel."""
    return sum(
        1
        for p in img.get_flattened_data()
        if abs(p[0] - rgb[0]) <= tol and abs(p[1] - rgb[1]) <= tol and abs(p[2] - rgb[2]) <= tol
    )


def test_the_page_renders_in_headless_chromium(tmp_path: Path, records: dict[str, Path]) -> None:
    page = write_html(records["lossy_collision"], tmp_path / "run.html")
    frames = len(extract_data(page.read_text(encoding="utf-8"))["frames"]["k"])
    dom = _chromium(tmp_path, "--dump-dom", page.as_uri()).stdout
    body = re.search(r"<body[^>]*>", dom)
    assert body is not None, dom[:2000]
    assert 'data-ready="1"' in body.group(0), body.group(0)
    assert "data-error" not in body.group(0), body.group(0)
    assert f'data-frames="{frames}"' in body.group(0)
    # the legend and the event list were built from the data
    assert "agent 1 (leader)" in dom and "violation" in dom

    start = _screenshot(tmp_path, page.as_uri(), "start.png")
    assert start.size == (1280, 1000)
    assert len(start.getcolors(1 << 20) or []) > 50, "a flat screenshot"
    # the agents are drawn in their colours (tab10: blue, orange) and the disc O in black
    assert _near(start, (0x1F, 0x77, 0xB4)) > 100
    assert _near(start, (0xFF, 0x7F, 0x0E)) > 100
    ink = sum(1 for p in start.get_flattened_data() if min(p) < 235)
    assert ink > 0.03 * start.width * start.height, f"next to nothing drawn ({ink} pixels)"
    # another time is another picture: the agents moved, the clock and the cursor too
    end = _screenshot(tmp_path, page.as_uri() + "#t=1e9", "end.png")
    diff = ImageChops.difference(start, end).getbbox()
    assert diff is not None, "the page looks the same at the start and at the end"
    # the violation's red mark is there at the end (after the violation), not at the start
    assert _near(end, (0xD0, 0, 0), tol=30) > _near(start, (0xD0, 0, 0), tol=30)


def test_the_page_holds_each_robots_body(tmp_path: Path) -> None:
    """Each agent's body boxes (fleet.core.robots.body_boxes) are in the page's data, in the
    robot's own frame, for the page to turn by its heading: none for a unicycle."""
    from fleet.core.robots import body_boxes

    text = (
        (CONFIGS / "mixed.toml")
        .read_text(encoding="utf-8")
        .replace("horizon = 60.0", "horizon = 1.0")
    )
    path = record_run(tmp_path / "mixed.mcap", text)
    page = write_html(path, tmp_path / "page.html")
    data = extract_data(page.read_text(encoding="utf-8"))
    sc = read_record(path).scenario
    want = [
        [round(v, 4) for b in body_boxes(sc.robot_of(a.id), a.radius) for v in b] for a in sc.agents
    ]
    assert [[v for b in a["body"] for v in b] for a in data["agents"]] == want
    assert [len(a["body"]) for a in data["agents"]] == [0, 2, 1, 2]
    # and the page draws them: it renders with no error
    dom = _chromium(tmp_path, "--dump-dom", page.as_uri()).stdout
    body = re.search(r"<body[^>]*>", dom)
    assert body is not None and 'data-ready="1"' in body.group(0), dom[:2000]
    assert "data-error" not in body.group(0), body.group(0)
