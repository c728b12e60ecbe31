"""What a command imports to start: the CLI builds every parser, but a command pays only for
what it runs on. ``fleet --help`` and ``fleet check`` import no role's process, no Zenoh, numba
or matplotlib; a role command imports its own node module and no other role's.

Each case runs ``fleet.cli.main`` in a fresh interpreter and lists the modules it loaded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"

#: each role command's own module
NODES = {"world": "world.node", "agent": "agent.node", "supervisor": "fleet.supervisor.node"}
#: what no command that only reads or builds a scenario may load to start
HEAVY = ("zenoh", "numba", "matplotlib")


def modules_after(*argv: str) -> set[str]:
    """The modules loaded once ``fleet <argv>`` has run (or printed its help)."""
    code = (
        "import contextlib, io, json, sys\n"
        "from fleet.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):\n"
        f"    rc = main({list(argv)!r})\n"
        "print(json.dumps(sorted(sys.modules)))\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=False
    )
    assert res.returncode == 0, res.stderr
    return set(json.loads(res.stdout))


@pytest.mark.parametrize(
    "argv",
    [
        pytest.param(("--help",), id="fleet --help"),
        pytest.param(("check", str(PAPER)), id="fleet check"),
        pytest.param(("sim", "--help"), id="fleet sim --help"),
    ],
)
def test_a_command_that_runs_no_role_imports_none(argv: tuple[str, ...]) -> None:
    loaded = modules_after(*argv)
    assert "fleet.cli" in loaded
    assert not loaded & set(NODES.values())
    assert not {m for m in loaded if m.split(".")[0] in HEAVY}


@pytest.mark.parametrize("role", list(NODES))
def test_a_role_command_imports_its_own_node_only(role: str) -> None:
    loaded = modules_after(role, "--help")
    assert NODES[role] in loaded
    assert not loaded & (set(NODES.values()) - {NODES[role]})
