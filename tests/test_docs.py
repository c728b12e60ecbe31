"""The docs cannot go stale: what README.md and docs/*.md show is checked against the code.

How a page marks its blocks (an HTML comment on the line before a fenced block; GitHub does not
show it):

* Every fenced block names its language. ``toml`` blocks load: as a sweep (a ``[sweep]`` or
  ``[axes]`` table; written as a file in a copy of ``configs/``, so that ``base`` is relative to
  it) or as a scenario (``fleet.core.config.loads_scenario``). ``<!-- fragment: NAME -->`` makes
  a block a change to ``configs/NAME.toml``: each table of the block is laid over that file's (a
  key replaces the file's; an array of tables replaces the file's), and the result loads.
  ``<!-- reference -->`` is the configuration page's block of every key: it names every field of
  every section, and the sections with no required field hold exactly their defaults.
* In ``sh`` blocks (also ``console``, ``bash``), each line that starts with ``fleet `` or
  ``$ fleet `` runs, through ``fleet.cli.main``, in a fresh directory holding a copy of the
  repository's ``bench/``, ``configs/``, ``docs/`` and ``examples/`` and ``runs/paper.mcap`` (as
  the README's main command leaves it; made here by ``fleet sim``). A block's lines run in order
  in one directory. A command exits 0 unless its comment says ``(exit N)``. ``<!-- slow -->``
  marks a block whose commands take long or wait for someone: each of them only parses
  (``fleet.cli.build_parser().parse_args``). A ``python -m bench.X`` line names a module that
  exists.
* ``<!-- output: COMMAND [(exit N)] -->`` before a ``text`` block: the block is the command's
  output, verbatim (run as above; a ``python`` command runs as a subprocess).
* ``<!-- synopsis -->`` before a ``text`` block: each ``fleet COMMAND`` entry names a command of
  the parser, and its ``--options`` are exactly that command's (``ZENOH`` standing for the
  connection flags); the command line's synopsis names every command.
* ``python`` blocks parse, and each ``from M import a, b`` resolves.
* Every relative link (and ``#anchor``) resolves, and every path of the repository named in
  backquotes exists.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import importlib
import io
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from fleet.cli import build_parser, main
from fleet.core.config import Scenario, dumps_toml, loads_scenario
from fleet.core.errors import EXIT_CODES
from fleet.sweep import load_sweep

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# ---- reading the pages ----------------------------------------------------------------------

FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```[ \t]*$", re.M | re.S)
MARK = re.compile(r"<!--\s*(.*?)\s*-->\s*\Z", re.S)
SHELL = ("sh", "console", "bash")


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    lang: str
    body: str
    mark: str  # the HTML comment on the line before the fence, or ""

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def _blocks(page: Path) -> list[Block]:
    text = page.read_text(encoding="utf-8")
    out = []
    for m in FENCE.finditer(text):
        before = text[: m.start()].rstrip("\n").rsplit("\n", 1)[-1]
        mark = MARK.search(before)
        line = text.count("\n", 0, m.start()) + 1
        out.append(Block(page, line, m.group(1).strip(), m.group(2), mark.group(1) if mark else ""))
    return out


BLOCKS = [b for p in PAGES for b in _blocks(p)]


def _of(lang: str, *, mark: str | None = None) -> list[Block]:
    return [b for b in BLOCKS if b.lang == lang and (mark is None or b.mark.startswith(mark))]


def _ids(blocks: list[Block]) -> list[str]:
    return [b.where for b in blocks]


def _prose(page: Path) -> str:
    """The page without its fenced blocks (links and names in code blocks are not prose)."""
    return FENCE.sub("", page.read_text(encoding="utf-8"))


# ---- TOML -----------------------------------------------------------------------------------


def _over(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top``'s tables laid over ``base``'s: a key replaces, a table merges key by key."""
    out = dict(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _over(out[k], v)
        else:
            out[k] = v
    return out


def _is_sweep(data: dict[str, Any]) -> bool:
    return "sweep" in data or "axes" in data


TOML_BLOCKS = _of("toml")


def test_the_pages_have_toml_blocks_of_each_kind() -> None:
    data = [tomllib.loads(b.body) for b in TOML_BLOCKS]
    assert any(_is_sweep(d) for d in data) and any(not _is_sweep(d) for d in data)
    assert _of("toml", mark="fragment:") and len(_of("toml", mark="reference")) == 1


@pytest.mark.parametrize("block", TOML_BLOCKS, ids=_ids(TOML_BLOCKS))
def test_a_toml_block_loads(block: Block, tmp_path: Path) -> None:
    data = tomllib.loads(block.body)
    if block.mark.startswith("fragment:"):
        name = block.mark.split(":", 1)[1].strip()
        base = tomllib.loads((ROOT / "configs" / f"{name}.toml").read_text(encoding="utf-8"))
        assert not _is_sweep(data), f"{block.where}: a fragment changes a scenario"
        text = dumps_toml(_over(base, data))
        assert isinstance(loads_scenario(text, source=block.where), Scenario)
    elif _is_sweep(data):
        configs = tmp_path / "configs"
        shutil.copytree(ROOT / "configs", configs)
        path = configs / "doc-sweep.toml"
        path.write_text(block.body, encoding="utf-8")
        sweep = load_sweep(path)
        assert sweep.axes, f"{block.where}: a sweep with no axis"
    else:
        assert isinstance(loads_scenario(block.body, source=block.where), Scenario)


def _fields(model: Any) -> set[str]:
    return {f.alias or name for name, f in model.model_fields.items()}


def _model_at(path: str) -> Any:
    """The pydantic model of a table of a scenario, by its dotted path (``controller.safe``)."""
    model: Any = Scenario
    for part in path.split("."):
        model = model.model_fields[part].annotation
        model = getattr(model, "__args__", (model,))[0]  # list[X] -> X
    return model


def _named(body: str) -> dict[str, set[str]]:
    """The keys each table of a TOML text names, a commented-out ``# key = ...`` too, and a
    table's subtables (``[controller.safe]`` names ``safe`` in ``controller``)."""
    named: dict[str, set[str]] = {"": set()}
    table = ""
    for line in body.splitlines():
        head = re.match(r"\[\[?([\w.]+)\]\]?", line)
        if head:
            table = head.group(1)
            named.setdefault(table, set())
            parent, _, leaf = table.rpartition(".")
            named.setdefault(parent, set()).add(leaf)
            continue
        key = re.match(r"(?:#\s*)?(\w+) = ", line)
        if key:
            named[table].add(key.group(1))
    return named


def test_the_reference_names_every_key_with_its_default() -> None:
    (block,) = _of("toml", mark="reference")
    sc = loads_scenario(block.body, source=block.where)
    named = _named(block.body)
    assert named.pop("") == _fields(Scenario), "every section, and no other"
    for table, keys in named.items():
        assert keys == _fields(_model_at(table)), f"[{table}]: every key, and no other"
    # the tables with no required key show exactly their defaults
    for name in ("run", "controller", "sensing", "links", "network", "record"):
        got = getattr(sc, name)
        assert got == type(got)(), f"[{name}] shows a value that is not its default"


# ---- shell commands -------------------------------------------------------------------------

EXIT = re.compile(r"\(exit (\d+)\)")


@dataclass(frozen=True)
class Command:
    argv: tuple[str, ...]  # after "fleet"
    code: int
    line: str


def _commands(block: Block) -> list[Command]:
    out = []
    for raw in block.body.splitlines():
        line = raw.strip().removeprefix("$ ")
        if not line.startswith("fleet "):
            continue
        code = EXIT.search(line.split("#", 1)[1]) if "#" in line else None
        words = shlex.split(line, comments=True)
        if words[-1] == "&":
            words.pop()
        out.append(Command(tuple(words[1:]), int(code.group(1)) if code else 0, line))
    return out


SHELL_BLOCKS = [b for b in BLOCKS if b.lang in SHELL]
FAST = [b for b in SHELL_BLOCKS if b.mark != "slow" and _commands(b)]
SLOW = [b for b in SHELL_BLOCKS if b.mark == "slow"]


@pytest.fixture(scope="module")
def paper_record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    where = tmp_path_factory.mktemp("paper")
    with _in(where):
        assert _fleet(["sim", str(ROOT / "configs" / "paper.toml"), "--quiet"])[0] == 0
    return where / "runs" / "paper.mcap"


@pytest.fixture
def workdir(tmp_path: Path, paper_record: Path) -> Path:
    for name in ("bench", "configs", "docs", "examples"):
        shutil.copytree(ROOT / name, tmp_path / name)
    (tmp_path / "runs").mkdir()
    shutil.copy(paper_record, tmp_path / "runs" / "paper.mcap")
    return tmp_path


@contextlib.contextmanager
def _in(where: Path) -> Iterator[None]:
    """Run in ``where``, and put back the signal handlers the commands set."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(where)
        try:
            yield
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)


def _fleet(argv: list[str]) -> tuple[int, str]:
    """``fleet ARGV`` in this process: its exit code and its standard output."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as stop:  # argparse
            code = stop.code if isinstance(stop.code, int) else 2
    return code, out.getvalue()


def test_the_pages_have_quick_and_slow_commands() -> None:
    assert len(FAST) >= 5 and len(SLOW) >= 5
    assert all(_commands(b) for b in SLOW), "a slow block with no fleet command"


@pytest.mark.parametrize("block", FAST, ids=_ids(FAST))
def test_a_shell_block_runs(block: Block, workdir: Path) -> None:
    with _in(workdir):
        for cmd in _commands(block):
            code, out = _fleet(list(cmd.argv))
            assert code == cmd.code, f"{block.where}: {cmd.line!r} exited {code}:\n{out}"


@pytest.mark.parametrize("block", SLOW, ids=_ids(SLOW))
def test_a_slow_shell_block_parses(block: Block) -> None:
    parser, subs = build_parser(), _subparsers()
    for cmd in _commands(block):
        args = parser.parse_args(list(cmd.argv))
        assert args.command == cmd.argv[0], cmd.line
        # whole option names only (argparse would take a prefix of one)
        given = {w.split("=", 1)[0] for w in cmd.argv if w.startswith("--")}
        assert given <= _options(subs[args.command]), f"{cmd.line!r}: {given}"


def test_bench_scripts_named_in_shell_blocks_exist() -> None:
    named = {
        m.group(1)
        for b in SHELL_BLOCKS
        for m in re.finditer(r"^\s*(?:\$ )?python3? -m bench\.(\w+)", b.body, re.M)
    }
    assert named, "no bench script named"
    assert not {n for n in named if not (ROOT / "bench" / f"{n}.py").is_file()}


# ---- outputs --------------------------------------------------------------------------------

OUTPUTS = _of("text", mark="output:")


@pytest.mark.parametrize("block", OUTPUTS, ids=_ids(OUTPUTS))
def test_an_output_block_is_what_its_command_prints(block: Block, workdir: Path) -> None:
    command = block.mark.split(":", 1)[1].strip()
    code = EXIT.search(command)
    want_code = int(code.group(1)) if code else 0
    words = shlex.split(EXIT.sub("", command))
    if words[0] == "fleet":
        with _in(workdir):
            got_code, out = _fleet(words[1:])
    else:
        assert words[0] == "python", f"{block.where}: fleet or python, not {words[0]}"
        run = subprocess.run(
            [sys.executable, *words[1:]], cwd=workdir, capture_output=True, text=True, check=False
        )
        got_code, out = run.returncode, run.stdout
    assert got_code == want_code, f"{block.where}: {command!r} exited {got_code}"
    assert block.body == out, f"{block.where}: {command!r} now prints:\n{out}"


# ---- the synopsis ---------------------------------------------------------------------------

ZENOH = {"--connect", "--listen", "--mode", "--config", "--secure"}
SYNOPSES = _of("text", mark="synopsis")


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _entries(block: Block) -> dict[str, set[str]]:
    """Each ``fleet COMMAND`` entry of a synopsis and the options it names: its first line up
    to the description (three spaces or more), and the indented lines that go on with ``[``."""
    entries: dict[str, set[str]] = {}
    current: set[str] | None = None
    for line in block.body.splitlines():
        if not line.startswith(" "):
            words = line.split()
            current = entries.setdefault(words[1], set()) if words[:1] == ["fleet"] else None
            usage = re.split(r"\s{3,}", line, maxsplit=1)[0]
        elif line.lstrip().startswith("["):
            usage = line
        else:
            continue  # a line of the description
        if current is not None:
            current.update(re.findall(r"(?<![\w-])--[a-z][a-z-]*", usage))
            if "ZENOH" in usage:
                current.update(ZENOH)
    return entries


def _options(parser: argparse.ArgumentParser) -> set[str]:
    opts = {o for a in parser._actions for o in a.option_strings if o.startswith("--")}
    return opts - {"--help"}


@pytest.mark.parametrize("block", SYNOPSES, ids=_ids(SYNOPSES))
def test_a_synopsis_names_the_parsers_options(block: Block) -> None:
    subs = _subparsers()
    entries = _entries(block)
    assert entries, f"{block.where}: no fleet command"
    for name, opts in entries.items():
        assert name in subs, f"{block.where}: no command fleet {name}"
        want = _options(subs[name])
        assert opts == want, f"fleet {name}: missing {want - opts}, unknown {opts - want}"


def test_the_command_line_page_names_every_command() -> None:
    page = ROOT / "docs" / "command-line.md"
    (block,) = (b for b in SYNOPSES if b.page == page)
    assert set(_entries(block)) == set(_subparsers())


def test_the_exit_codes_table_is_the_codes() -> None:
    text = (ROOT / "docs" / "command-line.md").read_text(encoding="utf-8")
    section = text.split("## Exit codes", 1)[1]
    codes = {int(c) for c in re.findall(r"^\| (\d+) \|", section, re.M)}
    assert codes == set(EXIT_CODES)


# ---- Python ---------------------------------------------------------------------------------

PYTHON = _of("python")


def _resolves(module: str, name: str) -> bool:
    try:
        return hasattr(importlib.import_module(module), name)
    except ImportError:
        return False


@pytest.mark.parametrize("block", PYTHON, ids=_ids(PYTHON))
def test_a_python_block_parses_and_its_imports_resolve(block: Block) -> None:
    tree = ast.parse(block.body, filename=block.where)
    wanted = [
        (node.module, alias.name)
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module
        for alias in node.names
    ]
    assert wanted, f"{block.where}: no import to check"
    missing = [f"{m}:{n}" for m, n in wanted if not _resolves(m, n)]
    assert not missing, f"{block.where}: these do not import: {missing}"


# ---- links and paths ------------------------------------------------------------------------

LINK = re.compile(r"\]\(([^)\s]+)\)")
TOP = ("fleet", "agent", "world", "configs", "bench", "docs", "examples", "docker", "tests", ".ci")
#: a path in backquotes: a folder (ending in /) or a file (with an extension) of the repository
_TOPS = "|".join(re.escape(t) for t in TOP)
PATH = re.compile(rf"`((?:{_TOPS})/(?:[\w-]+/)*(?:[\w-]+\.[\w.]+)?)`")


def _slug(heading: str) -> str:
    """GitHub's anchor of a heading."""
    text = re.sub(r"[`*]", "", heading.strip().lower())
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def _anchors(page: Path) -> set[str]:
    heads = re.findall(r"^#{1,6} (.+)$", _prose(page), re.M)
    return {_slug(h) for h in heads}


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_relative_link_resolves(page: Path) -> None:
    bad = []
    for target in LINK.findall(_prose(page)):
        if re.match(r"[a-z]+:", target):
            continue  # https:, mailto:
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists() or (dest.suffix == ".md" and anchor not in _anchors(dest) | {""}):
            bad.append(target)
    assert not bad, f"{page.name}: links to nothing: {bad}"


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_path_named_exists(page: Path) -> None:
    named = set(PATH.findall(page.read_text(encoding="utf-8")))
    missing = {p for p in named if not (ROOT / p).exists()}
    assert not missing, f"{page.name}: no such file: {sorted(missing)}"


def test_every_config_is_in_the_layout() -> None:
    layout = (ROOT / "docs" / "layout.md").read_text(encoding="utf-8")
    missing = [p.name for p in sorted((ROOT / "configs").glob("*.toml")) if p.name not in layout]
    assert not missing, f"docs/layout.md does not list {missing}"


# ---- the pages themselves -------------------------------------------------------------------


@pytest.mark.parametrize("block", BLOCKS, ids=_ids(BLOCKS))
def test_every_block_names_its_language(block: Block) -> None:
    assert block.lang in {"toml", "text", "python", "mermaid", *SHELL}, block.where


def _sections(page: Path) -> list[str]:
    return re.findall(r"^## (.+)$", _prose(page), re.M)


#: a page of docs/ this long, with this many sections, opens with a list of them
LONG = [p for p in PAGES[1:] if len(p.read_text().splitlines()) >= 100 and len(_sections(p)) >= 3]


@pytest.mark.parametrize("page", LONG, ids=[p.name for p in LONG])
def test_a_long_page_opens_with_its_contents(page: Path) -> None:
    first = page.read_text(encoding="utf-8").split("\n## ", 1)[0]
    listed = re.findall(r"^- \[.+?\]\(#(.+?)\)$", first, re.M)
    assert listed == [_slug(s) for s in _sections(page)], f"{page.name}: list every section"


def test_the_readme_links_every_page() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    unlinked = [p.name for p in PAGES[1:] if f"](docs/{p.name})" not in readme]
    assert not unlinked, f"the README links no {unlinked}"
