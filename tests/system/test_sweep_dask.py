"""``fleet sweep --scheduler`` on a real local Dask cluster, started by hand as a user would.

A scheduler (``dask scheduler``) and two workers (``dask worker ... --nworkers 1 --nthreads 1``)
run as their own processes, from this venv (so that the workers import ``fleet``), all on
127.0.0.1: ``--host 127.0.0.1`` for the comms, and ``--dashboard-address 127.0.0.1:0`` for the
HTTP servers, which Dask starts even with ``--no-dashboard`` (on 0.0.0.0 unless told). The
scheduler takes a free port (``--port 0``) and writes its address to a scheduler file, which
the workers and the sweep are given, so no port is guessed. Ready means the scheduler counts
two workers, asked through a ``distributed.Client``.

Then the same sweep (a dozen short runs of configs/paper.toml over ``controller.delta``,
``links.loss`` and three repeats) runs on the cluster and on two local workers
(``--jobs 2``): the two tables are identical but for ``wall_s``, and the cluster's scheduler
saw every run. At the end every process is ended (SIGTERM to its process group, then SIGKILL
by the ``procs`` fixture for anything left) and none of them listened anywhere but 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from syshelp import PAPER, Proc, Procs, all_gone, config_copy, wait_for

from fleet.net.session import free_tcp_port
from fleet.sweep import read_table

distributed = pytest.importorskip(
    "distributed", reason="fleet sweep --scheduler needs the extra 'cluster' (distributed)"
)

_script = shutil.which("dask", path=str(Path(sys.executable).parent))
#: this venv's ``dask`` console script (its shebang is this venv's python), or the module
DASK = [_script] if _script else [sys.executable, "-m", "dask"]
LOOPBACK = "127.0.0.1"
READY_S = 30.0
SWEEP_S = 60.0
END_S = 15.0

#: 2 deltas x 2 losses x 3 repeats: 12 runs of 4 s of simulated time each (to the horizon)
SWEEP = """\
[sweep]
base = "paper.toml"
repeats = 3

[axes]
"controller.delta" = [1.5, 3.0]
"links.loss" = [0.0, 0.3]
"""
RUNS = 12


@dataclass
class Cluster:
    address: str
    procs: list[Proc]


def _sweep_file(tmp_path: Path) -> Path:
    config_copy(PAPER, tmp_path / "paper.toml", run={"horizon": 4.0, "stop_when_done": False})
    path = tmp_path / "sweep.toml"
    path.write_text(SWEEP, encoding="utf-8")
    return path


def _dead(procs: list[Proc]) -> str | None:
    for p in procs:
        rc = p.poll()
        if rc is not None:
            return f"{p.name} exited with {rc}\n{p.output()}"
    return None


def _address(scheduler_file: Path) -> str | None:
    try:
        return str(json.loads(scheduler_file.read_text(encoding="utf-8"))["address"])
    except (FileNotFoundError, ValueError, KeyError):
        return None  # not written yet, or being written


def _wait_for_workers(address: str, n: int, started: list[Proc]) -> None:
    client = distributed.Client(address, timeout="10s")
    try:
        wait_for(
            f"{n} Dask workers registered with the scheduler",
            lambda: len(client.scheduler_info()["workers"]) == n,
            READY_S,
            interval=0.1,
            alive=lambda: _dead(started),
        )
    finally:
        client.close()


@pytest.fixture
def cluster(procs: Procs, tmp_path: Path) -> Iterator[Cluster]:
    """A scheduler and two one-thread workers on 127.0.0.1; ended (SIGTERM to each process
    group) when the test is done, SIGKILLed by ``procs`` if they linger."""
    scratch = tmp_path / "dask-scratch"
    env = {"DASK_TEMPORARY_DIRECTORY": str(scratch)}
    scheduler_file = tmp_path / "scheduler.json"
    common = ["--no-dashboard", "--dashboard-address", f"{LOOPBACK}:0"]
    where = ["--scheduler-file", str(scheduler_file)]
    scheduler = procs.start(
        "dask-scheduler",
        [*DASK, "scheduler", "--host", LOOPBACK, "--port", "0", *common, *where],
        env=env,
    )
    address = wait_for(
        "the Dask scheduler's address in its scheduler file",
        lambda: _address(scheduler_file),
        READY_S,
        alive=lambda: _dead([scheduler]),
    )
    assert address.startswith(f"tcp://{LOOPBACK}:"), address
    started = [scheduler]
    one = ["--nworkers", "1", "--nthreads", "1", "--host", LOOPBACK]
    for n in (1, 2):
        mine = ["--local-directory", str(scratch), "--name", f"w{n}"]
        argv = [*DASK, "worker", address, *one, *common, *mine]
        started.append(procs.start(f"dask-worker-{n}", argv, env=env))
    _wait_for_workers(address, 2, started)
    for p in started:
        p.snapshot()  # the nannies' worker processes, to end and to check
    yield Cluster(address, started)
    end_cluster(started)


def end_cluster(started: list[Proc]) -> None:
    """SIGTERM each process group (workers first), wait for each to exit, and check that no
    process any of them started is left."""
    for p in reversed(started):
        if p.popen.poll() is None:
            p.snapshot()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
    for p in reversed(started):
        p.wait(END_S)
    seen = [(pid, st) for p in started for pid, st in p.seen.items()]
    wait_for("the Dask processes' children to end", lambda: not all_gone(seen), END_S)


# ---- the addresses a process listens on ---------------------------------------------------


def _socket_inodes(pid: int) -> set[int]:
    out: set[int] = set()
    try:
        fds = list(Path(f"/proc/{pid}/fd").iterdir())
    except (FileNotFoundError, PermissionError):
        return out
    for fd in fds:
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def _ipv4(hex_addr: str) -> str:
    return ".".join(str(int(hex_addr[i : i + 2], 16)) for i in (6, 4, 2, 0))


def _ipv6(hex_addr: str) -> str:
    import ipaddress

    words = [hex_addr[i : i + 8] for i in range(0, 32, 8)]
    raw = b"".join(bytes.fromhex(w)[::-1] for w in words)  # each 32-bit word is host order
    return str(ipaddress.IPv6Address(raw))


def listening(pids: set[int]) -> list[tuple[int, str, str, int]]:
    """(pid, protocol, address, port) of every listening TCP socket and every bound,
    unconnected UDP socket the processes hold (/proc/net/{tcp,tcp6,udp,udp6})."""
    owner = {inode: pid for pid in pids for inode in _socket_inodes(pid)}
    found = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        try:
            lines = Path(f"/proc/net/{proto}").read_text().splitlines()[1:]
        except FileNotFoundError:
            continue
        for line in lines:
            f = line.split()
            local, remote, state, inode = f[1], f[2], f[3], int(f[9])
            if inode not in owner:
                continue
            if proto.startswith("tcp") and state != "0A":  # 0A: LISTEN
                continue
            if proto.startswith("udp") and int(remote.split(":")[1], 16) != 0:
                continue  # a connected UDP socket (a DNS query) takes no datagrams from others
            host, port = local.split(":")
            addr = _ipv4(host) if len(host) == 8 else _ipv6(host)
            found.append((owner[inode], proto, addr, int(port, 16)))
    return found


def all_pids(started: list[Proc]) -> set[int]:
    pids: set[int] = set()
    for p in started:
        if p.popen.poll() is None:
            pids.add(p.pid)
            pids.update(p.snapshot())
    return pids


# ---- the tests -----------------------------------------------------------------------------


def _run_sweep(procs: Procs, name: str, *args: str) -> Proc:
    p = procs.fleet(name, "sweep", *args, "--quiet")
    rc = p.wait(SWEEP_S)
    assert rc == 0, f"fleet sweep exited {rc}\n{p.output()}"
    assert "Traceback" not in p.stderr, p.output()
    return p


def _rows(path: Path) -> tuple[list[str], list[dict[str, object]]]:
    header, rows = read_table(path)
    return header, [{c: v for c, v in r.items() if c != "wall_s"} for r in rows]


def _runs_seen(address: str) -> int:
    """How many ``run_task`` keys the scheduler saw go to memory (its transition log)."""

    def count(dask_scheduler: object) -> int:
        log = getattr(dask_scheduler, "transition_log", [])
        return len(
            {str(e[0]) for e in log if str(e[0]).startswith("run_task") and e[2] == "memory"}
        )

    client = distributed.Client(address, timeout="10s")
    try:
        return int(client.run_on_scheduler(count))
    finally:
        client.close()


@pytest.mark.timeout(120)
def test_a_sweep_on_a_dask_cluster_gives_the_local_table(
    procs: Procs, cluster: Cluster, tmp_path: Path
) -> None:
    sweep = _sweep_file(tmp_path)
    on_dask = tmp_path / "dask.csv"
    local = tmp_path / "local.csv"

    p = _run_sweep(
        procs, "sweep-dask", str(sweep), "--out", str(on_dask), "--scheduler", cluster.address
    )
    assert f"{RUNS} runs (0 already in the table, {RUNS} run now, 0 failed)" in p.stdout, p.output()
    assert _runs_seen(cluster.address) == RUNS  # they ran on the cluster, not in the sweep

    # every process of the cluster listens on 127.0.0.1 only (comms, nannies, HTTP servers)
    sockets = listening(all_pids(cluster.procs))
    elsewhere = [s for s in sockets if s[2] != LOOPBACK]
    assert not elsewhere, f"listening beyond {LOOPBACK}: {elsewhere}"
    port = int(cluster.address.rsplit(":", 1)[1])
    assert any(s[1] == "tcp" and s[3] == port for s in sockets), sockets  # the check saw them

    q = _run_sweep(procs, "sweep-local", str(sweep), "--out", str(local), "--jobs", "2")
    wait_for("the local sweep's worker processes to end", lambda: not q.left_over(), END_S)

    dask_header, dask_rows = _rows(on_dask)
    local_header, local_rows = _rows(local)
    assert dask_header == local_header
    assert "controller.delta" in dask_header and "wall_s" in dask_header
    assert len(dask_rows) == RUNS
    assert [r["error"] for r in dask_rows] == [None] * RUNS
    assert [r["index"] for r in dask_rows] == list(range(RUNS))  # rewritten in run order
    for a, b in zip(dask_rows, local_rows, strict=True):
        assert a == b, f"run {a['index']} differs\n  dask : {a}\n  local: {b}"
    # the repeats and the loss change the runs: the table is not one row twelve times
    assert len({r["seed"] for r in dask_rows}) == 3
    assert len({r["scenario_hash"] for r in dask_rows}) == RUNS

    end_cluster(cluster.procs)
    assert all(p.popen.poll() is not None for p in cluster.procs)


@pytest.mark.timeout(60)
def test_an_unreachable_scheduler_is_a_clear_error(procs: Procs, tmp_path: Path) -> None:
    sweep = _sweep_file(tmp_path)
    nobody = f"tcp://{LOOPBACK}:{free_tcp_port()}"  # free: nothing listens there
    p = procs.fleet(
        "sweep-nowhere",
        "sweep",
        str(sweep),
        "--out",
        str(tmp_path / "x.csv"),
        "--scheduler",
        nobody,
        "--quiet",
    )
    rc = p.wait(40.0)
    assert rc == 3, p.output()
    assert f"fleet sweep: failure: --scheduler: cannot reach {nobody}" in p.stderr, p.output()
    assert "Traceback" not in p.stderr, p.output()
    assert p.stdout == "", p.output()


@pytest.mark.timeout(60)
def test_a_malformed_scheduler_address_is_bad_input(procs: Procs, tmp_path: Path) -> None:
    sweep = _sweep_file(tmp_path)
    p = procs.fleet(
        "sweep-malformed",
        "sweep",
        str(sweep),
        "--out",
        str(tmp_path / "x.csv"),
        "--scheduler",
        f"{LOOPBACK}:not-a-port",
        "--quiet",
    )
    rc = p.wait(40.0)
    assert "Traceback" not in p.stderr, p.output()
    assert rc == 2, p.output()
    assert "--scheduler" in p.stderr and "not a scheduler address" in p.stderr, p.output()
    assert not (tmp_path / "x.csv").exists()  # nothing written: it failed before the table
