"""The README's two commands are the ones CI and users run; keep them honest."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("## Two commands", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```\n(.*?)\n```", section, flags=re.S)][:2]


def test_ci_runs_the_readme_test_command() -> None:
    _main_cmd, test_cmd = _readme_commands()
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    ci_lines = [ln for ln in ci.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert test_cmd in ci_lines, "the README's test command must be .ci/run's, verbatim"
    assert "pytest" in test_cmd and "ruff check" in test_cmd and "mypy" in test_cmd
    assert "lint-imports" in test_cmd, "the import contract (the layers) runs in CI"
    assert "-m bench.under_load" in ci, "the system tests run a second time under load"


def test_main_command_runs_the_paper_through_fleet_up() -> None:
    main_cmd, _ = _readme_commands()
    assert main_cmd.endswith("fleet up configs/paper.toml")
    assert "pip install" in main_cmd and "venv" in main_cmd
    assert (ROOT / "configs" / "paper.toml").is_file()
