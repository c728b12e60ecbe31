"""bench/law_evidence.py on a real, tiny sweep: the table it prints follows the sweep's rows."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SWEEP = """
[sweep]
base = "{base}"

[axes]
"controller.law" = ["paper", "safe"]
"""


def test_the_evidence_table_of_a_real_sweep(tmp_path: Path) -> None:
    sweep = tmp_path / "laws.toml"
    sweep.write_text(SWEEP.format(base=(ROOT / "configs" / "crowd.toml").as_posix()))
    table = tmp_path / "laws.csv"
    run = [sys.executable, "-m", "fleet.cli", "sweep", str(sweep), "--out", str(table)]
    subprocess.run([*run, "--jobs", "1", "--quiet"], check=True, capture_output=True, cwd=ROOT)
    rows = {r["controller.law"]: r for r in csv.DictReader(table.open())}
    png = tmp_path / "laws.png"
    out = subprocess.run(
        [sys.executable, "-m", "bench.law_evidence", str(table), "--plot", str(png)],
        check=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
    ).stdout
    # one row per law for the hearing set "-" (a base scenario, not generated), then "all sets"
    lines = {ln.split()[0]: ln.split() for ln in out.splitlines() if ln.split()[1:2] == ["-"]}
    # the crowd: the paper's law has one-way violations, the safe law none; same time
    assert int(rows["paper"]["violations_one_way"]) > 0 == int(rows["safe"]["violations_one_way"])
    paper, safe = lines["paper"], lines["safe"]
    assert paper[2:4] == ["1", "0"] and safe[2:4] == ["1", "0"]  # runs, failed
    assert paper[4] == "0.0%" and safe[4] == "100.0%"  # safe (heard)
    ratio = float(rows["safe"]["t_converge"]) / float(rows["paper"]["t_converge"])
    assert safe[-1] == f"{ratio:.3f}x"
    assert "[met] no covered violation" in out and "[NOT met] reached" not in out
    assert png.stat().st_size > 10_000


ROBOTS = """
[sweep.generate]
agents = 3
seed = 0
count = 1

[axes]
"generate.models" = ["unicycle", "bicycle"]
"controller.law" = ["safe", "cbf_qp"]
"""


def test_the_evidence_by_robot_model_counts_a_refused_law_as_failed(tmp_path: Path) -> None:
    sweep = tmp_path / "robots.toml"
    sweep.write_text(ROBOTS)
    table = tmp_path / "robots.csv"
    run = [sys.executable, "-m", "fleet.cli", "sweep", str(sweep), "--out", str(table)]
    subprocess.run([*run, "--jobs", "1", "--quiet"], check=False, capture_output=True, cwd=ROOT)
    rows = list(csv.DictReader(table.open()))
    refused = [r for r in rows if r["error"]]
    assert [(r["controller.law"], r["generate.models"]) for r in refused] == [("safe", "bicycle")]
    assert "agents[0].model" in refused[0]["error"]
    out = subprocess.run(
        [sys.executable, "-m", "bench.law_evidence", str(table), "--by", "generate.models"],
        check=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
    ).stdout
    lines = {tuple(ln.split()[:2]): ln.split() for ln in out.splitlines()}
    assert lines[("safe", "bicycle")][2:4] == ["0", "1"]  # no run, one refused
    assert lines[("cbf_qp", "bicycle")][2:4] == ["1", "0"]
    assert lines[("safe", "unicycle")][2:4] == ["1", "0"]
    assert "models" in out.splitlines()[0] and "goals of law" not in out
