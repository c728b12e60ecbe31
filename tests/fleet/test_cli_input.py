"""Bad input through the real ``fleet`` console script: exit 2, a clear message, no traceback.

Every test runs the installed script (or ``python -m fleet.cli``) as a subprocess in a
temporary directory. Bad scenarios are configs/paper.toml edited as text.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.toml"
PAPER_TEXT = PAPER.read_text(encoding="utf-8")

_script = shutil.which("fleet", path=str(Path(sys.executable).parent))
FLEET = [_script] if _script else [sys.executable, "-m", "fleet.cli"]
MODULE = [sys.executable, "-m", "fleet.cli"]


def fleet(*args: str | Path, cwd: Path, cmd: list[str] = FLEET) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*cmd, *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=60, check=False
    )


def assert_bad_input(res: subprocess.CompletedProcess[str], *fragments: str) -> None:
    """Exit 2, every fragment in stderr, and no Python traceback."""
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr
    for fragment in fragments:
        assert fragment in res.stderr, (fragment, res.stderr)


def edit_agent(text: str, agent_id: int, key: str, line: str | None) -> str:
    """Replace the ``key = ...`` line of the agent with ``agent_id`` (``None`` deletes it)."""
    blocks = text.split("[[agents]]")
    for n, block in enumerate(blocks):
        if re.search(rf"^id = {agent_id}$", block, flags=re.M):
            new, count = re.subn(
                rf"^{key} = .*\n", "" if line is None else line + "\n", block, count=1, flags=re.M
            )
            assert count == 1, f"agent {agent_id} has no {key} line"
            blocks[n] = new
            return "[[agents]]".join(blocks)
    raise AssertionError(f"no agent {agent_id} in the paper config")


def replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def toml_error_line() -> tuple[str, int]:
    lines = PAPER_TEXT.splitlines()
    n = lines.index("[region]                     # the connectivity disc O")
    lines[n] = "[region"
    return "\n".join(lines) + "\n", n + 1


# (case id, config text, field path, value as printed)
BAD_CONFIGS = [
    (
        "unknown key",
        edit_agent(PAPER_TEXT, 3, "k", "k = 1.0\nspeed = 2.0"),
        "agents[2].speed",
        "2.0",
    ),
    ("wrong type", edit_agent(PAPER_TEXT, 3, "k", 'k = "fast"'), "agents[2].k", '"fast"'),
    ("out of range", replace_once(PAPER_TEXT, "dt = 0.01 ", "dt = 0 "), "run.dt", "(got 0)"),
    ("nan", edit_agent(PAPER_TEXT, 2, "lambda", "lambda = nan"), "agents[1].lambda", "nan"),
    ("inf", replace_once(PAPER_TEXT, "horizon = 60.0", "horizon = inf"), "run.horizon", "inf"),
    ("boolean as number", edit_agent(PAPER_TEXT, 4, "k", "k = true"), "agents[3].k", "true"),
    ("duplicate id", edit_agent(PAPER_TEXT, 4, "id", "id = 3"), "agents[3].id", "duplicate id 3"),
    (
        "missing neighbour",
        edit_agent(PAPER_TEXT, 2, "hears", "hears = [7]"),
        "agents[1].hears[0]",
        "no agent with id 7",
    ),
    (
        "hears neither list nor all",
        edit_agent(PAPER_TEXT, 2, "hears", 'hears = "everyone"'),
        "agents[1].hears",
        '"everyone"',
    ),
    ("missing key", edit_agent(PAPER_TEXT, 2, "k", None), "agents[1].k", "missing"),
    (
        "start outside O",
        edit_agent(PAPER_TEXT, 2, "start", "start = [9.0, 0.0]"),
        "agents[1].start",
        "[9.0, 0.0]",
    ),
    (
        "goal in the obstacle",
        edit_agent(PAPER_TEXT, 3, "goal", "goal = [-3.0, -1.0]"),
        "agents[2].goal",
        "obstacles[0]",
    ),
    (
        "starts overlap",
        edit_agent(PAPER_TEXT, 4, "start", "start = [-2.0, -2.1]"),
        "agents[3].start",
        "[-2.0, -2.1]",
    ),
]


@pytest.mark.parametrize(
    ("text", "path", "value"), [pytest.param(t, p, v, id=name) for name, t, p, v in BAD_CONFIGS]
)
def test_check_refuses_a_bad_config_naming_field_and_value(
    tmp_path: Path, text: str, path: str, value: str
) -> None:
    config = write(tmp_path, text)
    res = fleet("check", config, cwd=tmp_path)
    assert_bad_input(res, "fleet check: error:", f"{config}: {path}: ", value)
    line = next(ln for ln in res.stderr.splitlines() if f"{path}: " in ln)
    assert value in line  # the value is on the line that names the field
    assert res.stdout == ""  # nothing claims the scenario is valid


def test_check_reports_a_union_field_once(tmp_path: Path) -> None:
    config = write(tmp_path, edit_agent(PAPER_TEXT, 2, "hears", 'hears = "everyone"'))
    res = fleet("check", config, cwd=tmp_path)
    assert_bad_input(res)
    assert len(res.stderr.strip().splitlines()) == 1
    assert 'list of agent ids or the string "all"' in res.stderr


def test_check_invalid_toml_names_line_and_column(tmp_path: Path) -> None:
    text, line = toml_error_line()
    res = fleet("check", write(tmp_path, text), cwd=tmp_path)
    assert_bad_input(res, "not valid TOML", f"line {line}, column")


def test_check_missing_file(tmp_path: Path) -> None:
    res = fleet("check", tmp_path / "absent.toml", cwd=tmp_path)
    assert_bad_input(res, "no such file", "absent.toml")


def test_check_valid_config_prints_what_it_found(tmp_path: Path) -> None:
    res = fleet("check", PAPER, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "valid and feasible scenario 'paper'" in res.stdout
    assert "4 agents, 1 obstacles" in res.stdout
    assert "agent 4 (follower)" in res.stdout and "hears [1, 2, 3]" in res.stdout
    assert "0 warning(s)" in res.stdout
    assert res.stderr == ""


def test_check_prints_remark3_warning_and_still_exits_0(tmp_path: Path) -> None:
    config = write(tmp_path, edit_agent(PAPER_TEXT, 2, "k", "k = 0.4"))
    res = fleet("check", config, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "fleet: warning: agents[1].k: " in res.stderr
    assert "Remark 3" in res.stderr
    assert "agents.id=" not in res.stderr
    assert "1 warning(s)" in res.stdout


def test_python_dash_m_fleet_cli_works(tmp_path: Path) -> None:
    ok = fleet("check", PAPER, cwd=tmp_path, cmd=MODULE)
    assert ok.returncode == 0, ok.stderr
    assert "valid and feasible" in ok.stdout
    bad = fleet(
        "check",
        write(tmp_path, edit_agent(PAPER_TEXT, 3, "k", "k = -1.0")),
        cwd=tmp_path,
        cmd=MODULE,
    )
    assert_bad_input(bad, "agents[2].k: ", "(got -1.0)")


# --- bad command lines: argparse exits 2 with a usage line ------------------------------


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        pytest.param(
            ("agent", PAPER, "--id", "abc"), ("--id", "'abc'", "whole number"), id="id not a number"
        ),
        pytest.param(("agent", PAPER, "--id", "-1"), ("--id", "-1", ">= 0"), id="id negative"),
        pytest.param(("agent", PAPER), ("--id",), id="id missing"),
        pytest.param(("bogus",), ("invalid choice: 'bogus'",), id="unknown subcommand"),
        pytest.param((), ("COMMAND",), id="no subcommand"),
        pytest.param(("check",), ("CONFIG",), id="check without config"),
        pytest.param(
            ("check", PAPER, "--bogus"), ("unrecognized arguments: --bogus",), id="unknown flag"
        ),
        pytest.param(("up", PAPER, "--clock", "fast"), ("--clock", "'fast'"), id="bad choice"),
    ],
)
def test_bad_command_line_is_a_usage_error(
    tmp_path: Path, args: tuple[str | Path, ...], fragments: tuple[str, ...]
) -> None:
    res = fleet(*args, cwd=tmp_path)
    assert_bad_input(res, "usage: fleet", *fragments)
    assert res.stdout == ""


# --- sim and report --------------------------------------------------------------------


def test_sim_refuses_a_bad_config_and_writes_no_record(tmp_path: Path) -> None:
    config = write(tmp_path, edit_agent(PAPER_TEXT, 4, "k", 'k = "fast"'))
    out = tmp_path / "x.mcap"
    res = fleet("sim", config, "--out", out, cwd=tmp_path)
    assert_bad_input(res, "fleet sim: error:", "agents[3].k: ", '"fast"')
    assert not out.exists()


def test_sim_refuses_an_infeasible_config(tmp_path: Path) -> None:
    config = write(tmp_path, edit_agent(PAPER_TEXT, 1, "goal", "goal = [-3.0, 6.5]"))
    out = tmp_path / "x.mcap"
    res = fleet("sim", config, "--out", out, cwd=tmp_path)
    assert_bad_input(res, "agents[0].goal: ", "[-3.0, 6.5]", "outside the disc O")
    assert not out.exists()


def test_sim_paper_writes_a_record_that_report_reads(tmp_path: Path) -> None:
    out = tmp_path / "x.mcap"
    res = fleet("sim", PAPER, "--out", out, "--quiet", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert out.is_file() and out.stat().st_size > 0
    assert f"record: {out}" in res.stdout
    rep = fleet("report", out, "--json", cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr
    assert json.loads(rep.stdout)["ok"] is True


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        pytest.param(PAPER_TEXT.encode(), "not an MCAP file", id="a TOML file"),
        pytest.param(b"", "not an MCAP file", id="an empty file"),
        pytest.param(bytes(range(256)) * 4, "not an MCAP file", id="random bytes"),
    ],
)
def test_report_refuses_a_file_that_is_not_mcap(
    tmp_path: Path, content: bytes, fragment: str
) -> None:
    path = tmp_path / "fake.mcap"
    path.write_bytes(content)
    res = fleet("report", path, cwd=tmp_path)
    assert_bad_input(res, "fleet report: error:", fragment, "fake.mcap")


def test_report_missing_record(tmp_path: Path) -> None:
    res = fleet("report", tmp_path / "absent.mcap", cwd=tmp_path)
    assert_bad_input(res, "absent.mcap")


def test_up_refuses_bad_output_places_before_starting_anything(tmp_path: Path) -> None:
    paper = ROOT / "configs" / "paper.toml"
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    res = fleet("up", paper, "--out", blocker / "run.mcap", cwd=tmp_path)
    assert_bad_input(res, "--out", str(blocker))
    res = fleet("up", paper, "--logs", blocker, "--out", tmp_path / "r.mcap", cwd=tmp_path)
    assert_bad_input(res, "--logs", str(blocker))
    assert not (tmp_path / "r.mcap").exists()
    res = fleet("up", paper, "--port", "70000", cwd=tmp_path)
    assert res.returncode == 2 and "--port" in res.stderr and "70000" in res.stderr


def test_up_refuses_a_port_already_in_use(tmp_path: Path) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        res = fleet("up", ROOT / "configs" / "paper.toml", "--port", str(port), cwd=tmp_path)
    assert_bad_input(res, "--port", str(port))


def test_a_real_robot_in_the_loop_runs_in_real_time_only(tmp_path: Path) -> None:
    hil = ROOT / "configs" / "hil.toml"
    field = "agents[3].external: agent 4 is a real robot in the loop"
    assert_bad_input(fleet("sim", hil, cwd=tmp_path), field, "not in fleet sim")
    res = fleet("up", hil, "--clock", "lockstep", cwd=tmp_path)
    assert_bad_input(res, field, "not in a lockstep fleet up")
    res = fleet("world", hil, "--clock", "lockstep", cwd=tmp_path)
    assert_bad_input(res, field, "not in a lockstep world")
    res = fleet("check", hil, cwd=tmp_path)
    assert res.returncode == 0 and "EXTERNAL: a real robot" in res.stdout
    assert "real time only (fleet up --clock realtime)" in res.stdout
    assert_bad_input(
        fleet("robot", PAPER, "--id", "4", cwd=tmp_path), "agents[3].external is false"
    )
    res = fleet("robot", hil, "--id", "4", "--rate", "0", cwd=tmp_path)
    assert_bad_input(res, "--rate", "got 0")
    assert not (tmp_path / "runs").exists()


# --- the role commands: one shared set of flags --------------------------------------

#: each role command, with the flags it needs besides the shared ones
ROLES = {
    "world": ("world",),
    "agent": ("agent", "--id", "1"),
    "supervisor": ("supervisor", "--out", "sup.mcap"),
    "robot": ("robot", "--id", "4"),
}


@pytest.mark.parametrize("role", list(ROLES))
@pytest.mark.parametrize(
    "flag",
    ["--listen=tcp/127.0.0.1:notaport", "--connect=tcp/127.0.0.1:99999", "--connect=nowhere"],
)
def test_roles_refuse_bad_endpoints(tmp_path: Path, role: str, flag: str) -> None:
    res = fleet(*ROLES[role], PAPER, flag, cwd=tmp_path)
    assert_bad_input(res, flag.split("=")[0], flag.split("=")[1])
    assert not (tmp_path / "sup.mcap").exists()


@pytest.mark.parametrize("role", list(ROLES))
def test_roles_share_the_run_id_clock_and_config_checks(tmp_path: Path, role: str) -> None:
    res = fleet(*ROLES[role], PAPER, "--clock", "fast", cwd=tmp_path)
    assert_bad_input(res, "usage: fleet", "--clock", "'fast'")
    res = fleet(*ROLES[role], PAPER, "--run-id", "bad.id", cwd=tmp_path)
    assert_bad_input(res, f"fleet {role}: error:", "--run-id", "'bad.id'")
    config = write(tmp_path, edit_agent(PAPER_TEXT, 4, "k", 'k = "fast"'))
    res = fleet(*ROLES[role], config, cwd=tmp_path)
    assert_bad_input(res, f"fleet {role}: error:", "agents[3].k: ", '"fast"')
    assert not (tmp_path / "sup.mcap").exists()


@pytest.mark.parametrize("role", list(ROLES))
def test_roles_have_no_quiet_flag(tmp_path: Path, role: str) -> None:
    res = fleet(*ROLES[role], PAPER, "--quiet", cwd=tmp_path)
    assert_bad_input(res, "usage: fleet", "unrecognized arguments: --quiet")
    assert not (tmp_path / "sup.mcap").exists()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        ((), ("--listen", "a router needs an endpoint")),
        (("--listen", "tcp/127.0.0.1:notaport"), ("--listen", "notaport")),
        (("--listen", "tcp/127.0.0.1:7447", "--mode", "client"), ("--mode", "client")),
    ],
)
def test_router_refuses_bad_flags(
    tmp_path: Path, args: tuple[str, ...], fragments: tuple[str, ...]
) -> None:
    res = fleet("router", *args, cwd=tmp_path)
    assert_bad_input(res, *fragments)


def test_check_prints_the_radio_and_the_faults(tmp_path: Path) -> None:
    config = write(
        tmp_path,
        PAPER_TEXT
        + "\n[links]\nloss = 0.25\n\n[[faults]]\n"
        + 'kind = "blackout"\nat = 1.0\nagent = 3\nduration = 0.5\n',
    )
    res = fleet("check", config, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert "radio: latency 0 s" in res.stdout and "loss 0.25" in res.stdout
    assert "faults[0]: blackout agent 3 at step 100 to step 150" in res.stdout
