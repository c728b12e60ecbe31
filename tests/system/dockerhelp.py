"""Helpers for the Docker system test: a Docker engine of the test's own, a Debian base image
made with debootstrap (no image registry needed), a build context with a wheel directory (no
package index needed inside the build), and the docker and compose command lines.

The engine this starts is a ``dockerd`` of its own: its data root, exec root, pid file, socket
and (empty) config file are in a folder of the test's, it makes no default bridge and touches no
iptables rule, so it shares nothing with another engine on the machine. It is started through
:class:`syshelp.Procs` and stopped by its pid (SIGTERM, then SIGKILL by process group).
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
import tomllib
import urllib.request
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from syshelp import ROOT, Proc, Procs, wait_for

#: the Debian archive debootstrap fetches from (a package registry)
DEBIAN_MIRROR = os.environ.get("FLEET_DEBIAN_MIRROR", "http://deb.debian.org/debian")
SUITE = "bookworm"
#: python3-venv brings pip into the image's venv (ensurepip): Debian's own pip is not needed
BASE_PACKAGES = "python3,python3-venv"
#: the Python of that suite: the wheels pip downloads here are for it, whatever runs the test
SUITE_PYTHON = (3, 11)
#: the oldest and newest glibc of the manylinux wheels that suite's Python can take (bookworm:
#: glibc 2.36)
SUITE_GLIBC = (5, 36)
#: what the Dockerfile copies; the build context when the repository's file list is not known
CONTEXT_PATHS = ("pyproject.toml", "README.md", "fleet", "agent", "world", "configs", "docker")


# ---- what this machine has -------------------------------------------------------------------


def compose_command(env: Mapping[str, str] | None = None) -> list[str] | None:
    """``docker compose`` (v2) when the CLI has it, else ``docker-compose`` (v1), else None."""
    docker = shutil.which("docker")
    if docker is not None:
        with contextlib.suppress(subprocess.TimeoutExpired, OSError):
            res = subprocess.run(
                [docker, "compose", "version"],
                capture_output=True,
                text=True,
                timeout=30,
                env=dict(env) if env is not None else None,
                check=False,
            )
            if res.returncode == 0:
                return [docker, "compose"]
    v1 = shutil.which("docker-compose")
    return [v1] if v1 else None


def mirror_reachable(timeout: float = 15.0) -> str | None:
    """None when the Debian mirror answers, else why not."""
    url = f"{DEBIAN_MIRROR}/dists/{SUITE}/InRelease"
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            resp.read(64)
    except OSError as err:
        return f"the Debian mirror is unreachable ({url}: {err})"
    return None


def why_not_here() -> str | None:
    """Why this machine cannot run the Docker test (a skip reason), or None. The mirror is
    checked apart (it costs a request)."""
    if os.geteuid() != 0:
        return "needs root (to run dockerd and debootstrap)"
    missing = [b for b in ("docker", "debootstrap") if shutil.which(b) is None]
    if missing:
        return f"no {' or '.join(missing)} on PATH (apt-get install docker.io debootstrap)"
    if shutil.which("dockerd") is None and running_engine() is None:
        return "no engine answers and there is no dockerd to start one (apt-get install docker.io)"
    if compose_command() is None:
        return "neither `docker compose` nor `docker-compose` (apt-get install docker-compose)"
    return None


# ---- running commands --------------------------------------------------------------------------


def run(
    argv: Sequence[str | os.PathLike[str]],
    timeout: float,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
) -> subprocess.CompletedProcess[str]:
    """Run a short command to its end (at the deadline, subprocess kills it by pid)."""
    return subprocess.run(
        [str(a) for a in argv],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(env) if env is not None else None,
        cwd=cwd,
        check=False,
    )


def check(res: subprocess.CompletedProcess[str], what: str) -> str:
    """The stdout of a command that must have exited 0; fails the test with its output."""
    assert res.returncode == 0, (
        f"{what} exited {res.returncode}: {' '.join(res.args)}\n"
        f"--- stdout ---\n{res.stdout[-3000:]}\n--- stderr ---\n{res.stderr[-3000:]}"
    )
    return res.stdout


# ---- processes with many short-lived children ------------------------------------------------
# debootstrap and dockerd start and end processes all the time: syshelp's walk over /proc can
# then meet a process that has just ended (FileNotFoundError), so these read /proc only when
# needed, and again when that happens.


def snapshot(proc: Proc, tries: int = 5) -> None:
    """``proc.snapshot()`` (remember its descendants), again when one ended meanwhile."""
    for _ in range(tries):
        with contextlib.suppress(FileNotFoundError):
            proc.snapshot()
            return


def cleanup(procs: Procs, tries: int = 5) -> None:
    """``procs.cleanup()`` (SIGKILL what is left, by group and pid), again when a descendant
    ended while it read /proc."""
    for _ in range(tries):
        with contextlib.suppress(FileNotFoundError):
            procs.cleanup()
            return


def wait_exit(proc: Proc, timeout: float) -> int:
    """Its exit code; fails the test (with its output) at the deadline. Unlike ``Proc.wait``,
    it does not walk /proc meanwhile."""
    try:
        return proc.popen.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        raise AssertionError(
            f"{proc.name} (pid {proc.pid}) still running after {timeout:g} s\n{proc.output()}"
        ) from None


# ---- the engine ------------------------------------------------------------------------------


@dataclass
class Engine:
    """A Docker engine to talk to: ``env`` is the docker CLI's and compose's environment."""

    env: dict[str, str]
    proc: Proc | None = None  # the dockerd this test started, or None for one already running
    root: Path | None = None  # its folder

    def docker(self, *args: str | os.PathLike[str], timeout: float = 60.0) -> str:
        docker = shutil.which("docker", path=self.env.get("PATH"))
        assert docker is not None
        return check(run([docker, *args], timeout, env=self.env), f"docker {args[0]}")

    def docker_res(
        self, *args: str | os.PathLike[str], timeout: float = 60.0
    ) -> subprocess.CompletedProcess[str]:
        docker = shutil.which("docker", path=self.env.get("PATH"))
        assert docker is not None
        return run([docker, *args], timeout, env=self.env)

    def wait_ready(self, deadline: float = 90.0) -> None:
        """Until ``docker info`` answers; fails the test (with dockerd's log) when the dockerd
        this test started dies or does not answer in time."""
        proc = self.proc

        def died() -> str | None:
            rc = None if proc is None else proc.popen.poll()
            return None if rc is None or proc is None else f"dockerd exited {rc}\n{proc.output()}"

        wait_for("dockerd to answer", lambda: _answers(self.env, 5.0), deadline, 0.2, died)
        if proc is not None:
            snapshot(proc)  # remember its containerd

    def inspect(self, *ids: str) -> list[dict[str, Any]]:
        if not ids:
            return []
        found: list[dict[str, Any]] = json.loads(self.docker("inspect", *ids))
        return found


def _answers(env: Mapping[str, str], timeout: float = 10.0) -> bool:
    docker = shutil.which("docker", path=env.get("PATH"))
    if docker is None:
        return False
    try:
        res = run([docker, "info", "--format", "{{.ServerVersion}}"], timeout, env=env)
    except subprocess.TimeoutExpired:
        return False
    return res.returncode == 0 and bool(res.stdout.strip())


def running_engine() -> Engine | None:
    """The engine DOCKER_HOST (or the default socket) points at, if one answers."""
    env = dict(os.environ)
    if "DOCKER_HOST" not in env and not Path("/var/run/docker.sock").exists():
        return None
    return Engine(env) if _answers(env) else None


def launch_engine(procs: Procs, root: Path) -> Engine:
    """Start a dockerd of this test's own under ``root`` (then :meth:`Engine.wait_ready`)."""
    if shutil.which("dockerd") is None:
        raise AssertionError("no engine is running and there is no dockerd to start one")
    root.mkdir(parents=True, exist_ok=True)
    (root / "daemon.json").write_text("{}\n")
    sock = root / "docker.sock"
    argv: list[str | os.PathLike[str]] = [
        "dockerd",
        "--config-file", root / "daemon.json",
        "--data-root", root / "data",
        "--exec-root", root / "exec",
        "--pidfile", root / "docker.pid",
        "--host", f"unix://{sock}",
        "--bridge", "none",  # no docker0: the test's containers are on their own network
        "--iptables=false",
        "--ip-masq=false",
        "--ip6tables=false",
    ]  # fmt: skip
    proc = procs.start("dockerd", argv)
    env = dict(os.environ)
    env.pop("DOCKER_CONTEXT", None)
    env["DOCKER_HOST"] = f"unix://{sock}"
    return Engine(env, proc, root)


def stop_engine(engine: Engine, procs: Procs, deadline: float = 60.0) -> list[str]:
    """Stop the dockerd this test started, by its pid: SIGTERM (it stops its containers and its
    containerd), then what is left by process group. Removes its folder when nothing is mounted
    there any more. Returns what went wrong (nothing to say: an empty list)."""
    problems: list[str] = []
    proc = engine.proc
    if proc is None:
        return problems
    if proc.popen.poll() is None:
        snapshot(proc)
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            wait_exit(proc, deadline)
        except AssertionError as err:
            problems.append(str(err).splitlines()[0])
    cleanup(procs)  # SIGKILL whatever of its group and its descendants is still there
    left = proc.left_over()
    if left:
        problems.append(f"processes of dockerd left: {left}")
    if engine.root is not None and not remove_tree(engine.root):
        problems.append(f"mounts left under {engine.root}: {mounts_under(engine.root)}")
    return problems


# ---- folders with mounts in them -------------------------------------------------------------


def mounts_under(path: Path) -> list[str]:
    """Mount points at or under ``path`` (from /proc/self/mountinfo), deepest first."""
    base = str(path.resolve())
    found = []
    with open("/proc/self/mountinfo", encoding="utf-8") as f:
        for line in f:
            point = line.split()[4].encode().decode("unicode_escape")  # \040 and the like
            if point == base or point.startswith(base + "/"):
                found.append(point)
    return sorted(found, key=len, reverse=True)


def remove_tree(path: Path) -> bool:
    """Remove a folder an engine or debootstrap used, never through a mount: unmount what is
    still mounted under it first; leave it when that fails. True when it is gone."""
    if not path.exists():
        return True
    for point in mounts_under(path):
        with contextlib.suppress(subprocess.TimeoutExpired):
            run(["umount", point], 30.0)
    if mounts_under(path):
        return False
    shutil.rmtree(path, ignore_errors=True)
    return not path.exists()


# ---- the inputs of the image -----------------------------------------------------------------


def repo_files() -> list[Path]:
    """The repository's files (tracked, and new ones that are not ignored), relative to it."""
    try:
        res = run(["git", "ls-files", "-z", "-c", "-o", "--exclude-standard"], 60.0, cwd=ROOT)
    except (OSError, subprocess.TimeoutExpired):
        res = None
    if res is None or res.returncode != 0:
        return [
            p.relative_to(ROOT)
            for top in CONTEXT_PATHS
            for p in ([ROOT / top] if (ROOT / top).is_file() else (ROOT / top).rglob("*"))
            if p.is_file() and "__pycache__" not in p.parts
        ]
    return sorted({Path(n) for n in res.stdout.split("\0") if n and (ROOT / n).is_file()})


def stage_context(dst: Path) -> Path:
    """A copy of the repository's files (no .venv, no .git, no runs) as a build context."""
    for rel in repo_files():
        target = dst / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)
    return dst


def target_tags() -> list[str]:
    """pip's flags that pick wheels for the base image's Python and platform (CPython
    ``SUITE_PYTHON`` on this machine's architecture, manylinux up to the suite's glibc), not
    for the Python that runs the test: the image's Python is what matters."""
    arch = platform.machine()
    lo, hi = SUITE_GLIBC
    plats = [f"manylinux_2_{v}_{arch}" for v in range(hi, lo - 1, -1)]
    plats += [f"manylinux2014_{arch}", f"manylinux2010_{arch}", f"manylinux1_{arch}"]
    flags = ["--only-binary=:all:", "--implementation", "cp"]
    flags += ["--python-version", ".".join(map(str, SUITE_PYTHON))]
    for p in plats:
        flags += ["--platform", p]
    return flags


def project_requirements(project: Path) -> list[str]:
    """What the image installs: fleet's dependencies (no extras) and its build backend."""
    with (project / "pyproject.toml").open("rb") as f:
        doc = tomllib.load(f)
    return [*doc["project"]["dependencies"], *doc["build-system"]["requires"]]


def start_pip_download(procs: Procs, project: Path, wheels: Path) -> Proc:
    """Every wheel the image needs to build and install fleet from its sources (its
    dependencies and the build backend), for the base image's Python, by this venv's pip."""
    return procs.start(
        "pip download",
        [
            sys.executable, "-m", "pip", "download", "-q", "-d", wheels, *target_tags(),
            *project_requirements(project),
        ],
    )  # fmt: skip


def start_debootstrap(procs: Procs, rootfs: Path) -> Proc:
    return procs.start(
        "debootstrap",
        [
            "debootstrap",
            "--variant=minbase",
            f"--include={BASE_PACKAGES}",
            SUITE,
            rootfs,
            DEBIAN_MIRROR,
        ],
        env={"DEBIAN_FRONTEND": "noninteractive"},
    )


def tar_rootfs(rootfs: Path, tar_path: Path, timeout: float = 300.0) -> Path:
    """The root file system as a tar for ``docker import``, without apt's downloaded debs."""
    check(
        run(
            ["tar", "-C", rootfs, "--exclude=./var/cache/apt/archives/*.deb", "-cf", tar_path, "."],
            timeout,
        ),
        "tar",
    )
    return tar_path


# ---- timings ---------------------------------------------------------------------------------


@dataclass
class Timings:
    """Wall-clock seconds of each phase, printed at the end of the session (pytest -s)."""

    seconds: dict[str, float] = field(default_factory=dict)

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        t0 = time.monotonic()
        try:
            yield
        finally:
            self.seconds[name] = round(time.monotonic() - t0, 1)

    def __str__(self) -> str:
        return ", ".join(f"{k} {v:g} s" for k, v in self.seconds.items())
