"""The README's two commands are the ones CI and users run; keep them honest. And the README
stays a page a newcomer reads: short, with the picture, a tour, the docs and the layout (what
its blocks and links say is checked in tests/test_docs.py)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
#: the README's sections, in order
SECTIONS = ["Two commands", "See the run", "A tour of the commands", "Documentation", "Layout"]


def _readme_commands() -> list[str]:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Two commands", 1)[1].split("\n## ", 1)[0]
    return [b.strip() for b in re.findall(r"```sh\n(.*?)\n```", section, flags=re.S)]


def test_ci_runs_the_readme_test_command() -> None:
    _main_cmd, test_cmd = _readme_commands()  # two commands, no more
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


def test_the_readme_is_short_and_in_its_order() -> None:
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 250, "the README is for a newcomer: move detail to docs/"
    assert re.findall(r"^## (.+)$", text, re.M) == SECTIONS


def test_the_readme_shows_the_picture() -> None:
    text = README.read_text(encoding="utf-8")
    section = text.split("## See the run", 1)[1].split("\n## ", 1)[0]
    (picture,) = re.findall(r"!\[[^\]]+\]\(([^)]+)\)", section)
    assert picture == "docs/paper.gif"
    assert (ROOT / picture).stat().st_size > 100_000, "the paper run's animation"


def _layout() -> str:
    text = README.read_text(encoding="utf-8")
    section = text.split("## Layout", 1)[1]
    (block,) = re.findall(r"```text\n(.*?)\n```", section, flags=re.S)
    return str(block)


def test_the_layout_names_every_package() -> None:
    layout = _layout()
    named = {ln.split()[0] for ln in layout.splitlines() if ln and not ln.startswith(" ")}
    assert {n.split("/")[0] for n in named} <= {p.name for p in ROOT.iterdir() if p.is_dir()}
    packages = [
        p.parent.relative_to(ROOT).as_posix()
        for top in ("fleet", "agent", "world")
        for p in (ROOT / top).rglob("__init__.py")
    ]
    missing = [p for p in packages if p.rsplit("/", 1)[-1] + "/" not in layout]
    assert not missing, f"the README's layout does not name {missing}"
