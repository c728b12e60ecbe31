"""The shape of the code, checked from its source: no import cycles, and no long functions.

* **No cycle**: the modules of fleet, agent and world import one another without a cycle,
  counting every import wherever it stands (a function-level import is an import), but not
  those under ``if TYPE_CHECKING:`` (never run). A cycle hidden by a function-level import is a
  layer the import-linter contracts (pyproject.toml, ``lint-imports`` in CI) cannot see.
* **Short functions**: no function or method of the project's code (fleet, agent, world,
  bench, examples) is over :data:`MAX_LINES` lines, but for the few :data:`LONG` names, each
  with the reason it must be.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("fleet", "agent", "world")
CODE = (*PACKAGES, "bench", "examples")
MAX_LINES = 100
#: "path:qualified name" -> why it is longer than MAX_LINES
LONG: dict[str, str] = {}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def modules(roots: tuple[str, ...] = PACKAGES) -> dict[str, Path]:
    return {module_name(p): p for r in roots for p in sorted((ROOT / r).rglob("*.py"))}


def _type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST) -> Iterator[ast.Import | ast.ImportFrom]:
    """Every import of a module, at any depth, but those under ``if TYPE_CHECKING:``."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, ast.If) and _type_checking(node):
            for other in node.orelse:
                yield from _imports(other)
            continue
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        yield from _imports(node)


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project's modules it imports (``from pkg import sub`` is ``pkg.sub``)."""
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        is_pkg = path.name == "__init__.py"
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                    pkg = pkg[: len(pkg) - node.level + 1]
                    base = ".".join([*pkg, base] if base else pkg)
                targets = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in mods]
                targets = targets or [base]
            for t in targets:
                while t and t not in mods:  # import a.b.c of a module a.b: a.b
                    t = t.rpartition(".")[0]
                if t and t != name:
                    graph[name].add(t)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_module_imports_itself_round_a_cycle() -> None:
    graph = import_graph(modules())
    assert len(graph) > 40 and graph["fleet.sim"], "the walk found the modules and their imports"
    found = cycles(graph)
    assert found == [], "import cycles (function-level imports included):\n" + "\n".join(
        " <-> ".join(c) for c in found
    )


def test_the_cycle_check_sees_a_function_level_cycle(tmp_path: Path) -> None:
    # the check itself, on a package of its own: a cycle through a function-level import
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from pkg import b\n")
    (pkg / "b.py").write_text("def f():\n    from pkg.a import x\n")
    (pkg / "c.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pkg.a\n"
    )
    mods = {
        ".".join(p.relative_to(tmp_path).with_suffix("").parts).removesuffix(".__init__"): p
        for p in pkg.glob("*.py")
    }
    graph = import_graph(mods)
    assert cycles(graph) == [["pkg.a", "pkg.b"]]
    assert graph["pkg.c"] == set()  # typing-only imports are not run


def functions(path: Path) -> Iterator[tuple[str, int]]:
    """Every function and method of a file: its qualified name and its length in lines."""

    def walk(node: ast.AST, prefix: str) -> Iterator[tuple[str, int]]:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
                name = f"{prefix}{child.name}"
                yield name, (child.end_lineno or child.lineno) - child.lineno + 1
                yield from walk(child, f"{name}.")
            elif isinstance(child, ast.ClassDef):
                yield from walk(child, f"{prefix}{child.name}.")
            else:
                yield from walk(child, prefix)

    yield from walk(ast.parse(path.read_text(encoding="utf-8")), "")


@pytest.mark.parametrize("root", CODE)
def test_no_function_is_over_the_limit(root: str) -> None:
    files = sorted((ROOT / root).rglob("*.py"))
    assert files, f"no Python files under {root}/"
    long = {
        f"{p.relative_to(ROOT)}:{name}": n
        for p in files
        for name, n in functions(p)
        if n > MAX_LINES
    }
    unexplained = {k: n for k, n in long.items() if k not in LONG}
    assert unexplained == {}, f"functions over {MAX_LINES} lines: {unexplained}"
    stale = [k for k in LONG if k.startswith(f"{root}/") and k not in long]
    assert stale == [], f"LONG names functions that are short now (or gone): {stale}"
