"""The Docker image and the compose file: the paper scenario with one container per role.

Where a Docker engine can be had (root, the docker CLI, debootstrap, and either an engine that
answers or dockerd to start one), with no image registry and no package index inside a build:

* a dockerd of the test's own (its own data root, exec root, socket and pid file in a temporary
  folder; no default bridge, no iptables rule), unless an engine already answers; stopped by its
  pid at the end, always;
* a Debian bookworm base made by ``debootstrap --variant=minbase`` from the Debian mirror
  (once a session) and ``docker import``-ed;
* a wheel directory filled by this venv's ``pip download`` from the repository, in a copy of
  the repository used as the build context (no .venv, no .git);
* the image built from ``docker/Dockerfile`` with the build arguments BASE and WHEELS;
* ``docker/compose.yaml`` run with ``docker compose`` or ``docker-compose``: every container
  exits 0, each on the compose network, and the record the supervisor wrote to the mounted
  folder is complete and holds the very trajectories ``fleet sim configs/paper.toml`` makes;
* then ``compose down``, and the test's images (and its engine) are removed.

Skipped, with the reason, when the machine cannot do that (not root, no docker or debootstrap,
no compose, the Debian mirror unreachable). ``pytest -s`` prints the time of each phase.
"""

from __future__ import annotations

import json
import os
import secrets
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from dockerhelp import (
    Engine,
    Timings,
    check,
    cleanup,
    compose_command,
    launch_engine,
    mirror_reachable,
    remove_tree,
    run,
    running_engine,
    stage_context,
    start_debootstrap,
    start_pip_download,
    stop_engine,
    tar_rootfs,
    wait_exit,
    why_not_here,
)
from syshelp import PAPER, ROOT, Proc, Procs, assert_same_run, raw_topic, wait_for

from fleet.core.config import load_scenario
from fleet.record.reader import RecordData, read_record

COMPOSE_FILE = ROOT / "docker" / "compose.yaml"
SERVICES = ("world", "supervisor", "agent1", "agent2", "agent3", "agent4")
#: the uid the supervisor writes the record as (not root); the image's own user has it too
RECORD_UID = 10001
RECORD = "paper-docker.mcap"

# deadlines, in seconds (the machine is shared: generous, and each wait has one)
FETCH_DEADLINE_S = 480.0  # debootstrap and pip download, side by side
IMPORT_DEADLINE_S = 180.0
BUILD_DEADLINE_S = 480.0
RUN_DEADLINE_S = 240.0  # compose up, to the end of the run (about 5 s idle)
DOWN_DEADLINE_S = 120.0
TEST_TIMEOUT_S = 1500  # the backstop: setting up the fixtures counts


def _say(text: str) -> None:
    print(f"[test_docker] {text}", flush=True)


# ---- the inputs: a Debian base and a build context with wheels (once a session) ---------------


@dataclass
class Inputs:
    context: Path  # a copy of the repository, with the wheels in wheels/
    base_tar: Path  # the debootstrap root file system, as a tar for docker import
    timings: Timings


def _wait_all(procs: dict[str, Proc], deadline_s: float) -> dict[str, float]:
    """Wait for processes that run side by side, all with one deadline, failing as soon as
    one fails; the seconds each took."""
    t0 = time.monotonic()
    took: dict[str, float] = {}

    def all_done() -> bool:
        for name, p in procs.items():
            if name not in took and p.popen.poll() is not None:
                took[name] = round(time.monotonic() - t0, 1)
        return len(took) == len(procs)

    def failed() -> str | None:
        bad = [p for p in procs.values() if p.popen.returncode not in (None, 0)]
        return "\n".join(f"{p.name} exited {p.popen.returncode}\n{p.output()}" for p in bad)

    try:
        wait_for(" and ".join(procs), all_done, deadline_s, interval=0.2, alive=failed)
    except AssertionError as err:
        pending = [p.output() for name, p in procs.items() if name not in took]
        raise AssertionError("\n".join([str(err), *pending])) from None
    return took


@pytest.fixture(scope="session")
def docker_inputs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Inputs]:
    why = why_not_here() or mirror_reachable()
    if why:
        pytest.skip(why)
    tmp = tmp_path_factory.mktemp("docker-inputs")
    procs = Procs(tmp / "procs")
    timings = Timings()
    rootfs = tmp / "rootfs"
    try:
        context = stage_context(tmp / "context")
        started = {
            "debootstrap": start_debootstrap(procs, rootfs),
            "pip download": start_pip_download(procs, context, context / "wheels"),
        }
        timings.seconds.update(_wait_all(started, FETCH_DEADLINE_S))
        assert any((context / "wheels").glob("eclipse_zenoh-*.whl")), "no zenoh wheel"
        with timings.phase("tar of the base"):
            base_tar = tar_rootfs(rootfs, tmp / "base.tar")
        remove_tree(rootfs)
        _say(f"inputs: {timings}")
        yield Inputs(context, base_tar, timings)
    finally:
        cleanup(procs)
        remove_tree(tmp)  # the base, the context and the wheels: some 300 MB
        _say(f"all timings: {timings}")


# ---- the engine and the image (once a module) -------------------------------------------------


@pytest.fixture(scope="module")
def engine(docker_inputs: Inputs) -> Iterator[Engine]:
    found = running_engine()
    if found is not None:
        _say("using the engine that already answers")
        yield found
        return
    root = Path(tempfile.mkdtemp(prefix="fleet-dockerd-"))  # short: it holds unix sockets
    procs = Procs(root / "procs")
    own = launch_engine(procs, root / "engine")
    try:
        with docker_inputs.timings.phase("dockerd start"):
            own.wait_ready()
        yield own
    finally:
        problems = stop_engine(own, procs)
        if not problems:
            remove_tree(root)
        assert not problems, problems


@dataclass
class Image:
    name: str
    base: str
    engine: Engine


@pytest.fixture(scope="module")
def image(engine: Engine, docker_inputs: Inputs) -> Iterator[Image]:
    tag = secrets.token_hex(4)
    name = f"fleet-test-{tag}"
    base, build_stage = f"{name}-base", f"{name}-build"
    ctx = docker_inputs.context
    build: list[str | os.PathLike[str]] = [
        "build",
        "--file", ctx / "docker" / "Dockerfile",
        "--build-arg", f"BASE={base}",
        "--build-arg", "WHEELS=wheels",
    ]  # fmt: skip
    try:
        with docker_inputs.timings.phase("docker import"):
            engine.docker("import", docker_inputs.base_tar, base, timeout=IMPORT_DEADLINE_S)
        with docker_inputs.timings.phase("image build"):
            # the build stage gets a name of its own, so that it is removed with the image
            for target in (["--target", "build", "-t", build_stage], ["-t", name]):
                engine.docker(*build, *target, ctx, timeout=BUILD_DEADLINE_S)
        _say(f"image {name}: {docker_inputs.timings}")
        yield Image(name, base, engine)
    finally:
        engine.docker_res("rmi", "--force", name, build_stage, base, timeout=120.0)


# ---- the tests --------------------------------------------------------------------------------

PROBE = """
import importlib.util, json, os, sys
print(json.dumps({
    "uid": os.getuid(),
    "prefix": sys.prefix,
    "fleet": importlib.util.find_spec("fleet") is not None,
    "extras": [m for m in ("matplotlib",) if importlib.util.find_spec(m)],
    "numba": importlib.util.find_spec("numba") is not None,
    "left": [p for p in ("/wheels", "/src") if os.path.exists(p)],
}))
"""


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_the_image_is_lean_and_runs_every_role_as_a_non_root_user(image: Image) -> None:
    eng = image.engine
    run_here = ("run", "--rm", "--network", "none")
    out = eng.docker(*run_here, "--entrypoint", "python3", image.name, "-c", PROBE)
    info = json.loads(out.strip().splitlines()[-1])
    assert info["uid"] != 0, info
    assert info["prefix"] == "/opt/venv", info
    assert info["fleet"], info
    assert info["extras"] == [], f"installed with extras: {info['extras']}"
    assert info["numba"], "numba is a dependency (fleet sim's fast engine), not an extra"
    assert info["left"] == [], f"the build stage's files are in the image: {info['left']}"
    # the entrypoint is fleet, with the configs beside it
    out = eng.docker(*run_here, image.name, "check", "configs/paper.toml")
    assert "paper" in out, out


@dataclass
class Compose:
    argv: list[str]
    env: dict[str, str]
    project: str
    runs: Path
    run_id: str
    engine: Engine

    def run(self, *args: str, timeout: float = 120.0) -> str:
        return check(run([*self.argv, *args], timeout, env=self.env), f"compose {args[0]}")

    def containers(self) -> list[str]:
        label = f"label=com.docker.compose.project={self.project}"
        return self.engine.docker("ps", "-a", "-q", "--filter", label).split()

    def networks(self) -> list[str]:
        label = f"label=com.docker.compose.project={self.project}"
        return self.engine.docker("network", "ls", "-q", "--filter", label).split()


@pytest.fixture
def compose(image: Image, tmp_path: Path, run_id: str) -> Iterator[Compose]:
    argv = compose_command(image.engine.env)
    assert argv is not None
    project = f"fleettest{secrets.token_hex(4)}"  # letters and digits: Compose v1 and v2 agree
    runs = tmp_path / "runs"
    runs.mkdir()
    os.chown(runs, RECORD_UID, RECORD_UID)
    env = {
        **image.engine.env,
        "FLEET_IMAGE": image.name,
        "FLEET_BASE": image.base,
        "FLEET_WHEELS": "wheels",
        "FLEET_RUNS": str(runs),
        "FLEET_RUN_ID": run_id,
        "FLEET_UID": str(RECORD_UID),
        "FLEET_GID": str(RECORD_UID),
    }
    argv += ["--file", str(COMPOSE_FILE), "--project-name", project]
    c = Compose(argv, env, project, runs, run_id, image.engine)
    try:
        yield c
    finally:
        run([*c.argv, "down", "--volumes", "--remove-orphans"], DOWN_DEADLINE_S, env=c.env)


@pytest.mark.timeout(TEST_TIMEOUT_S)
def test_compose_runs_the_paper_scenario_one_container_per_role_as_fleet_sim_does(
    compose: Compose,
    procs: Procs,
    docker_inputs: Inputs,
    sim_record: Callable[[Path], RecordData],
) -> None:
    c = compose
    # the file, with the environment's values in it
    assert sorted(c.run("config", "--services").split()) == sorted(SERVICES)
    config = c.run("config")
    assert config.count(f"image: {c.env['FLEET_IMAGE']}") == len(SERVICES), config
    assert f"BASE: {c.env['FLEET_BASE']}" in config and "WHEELS: wheels" in config, config

    t0 = time.monotonic()
    up = procs.start("compose up", [*c.argv, "up", "--no-build", "--no-color"], env=c.env)
    rc = wait_exit(up, RUN_DEADLINE_S)
    docker_inputs.timings.seconds["compose up"] = round(time.monotonic() - t0, 1)
    assert rc == 0, f"compose up exited {rc}\n{up.output()}"

    # one container per role (its own network namespace), each exited 0, each on the project's
    # network only, under its own host name; the supervisor as RECORD_UID, the others as the
    # image's user: none as root
    found = c.engine.inspect(*c.containers())
    by_service = {x["Config"]["Labels"]["com.docker.compose.service"]: x for x in found}
    assert sorted(by_service) == sorted(SERVICES), up.output()
    codes = {s: (x["State"]["Status"], x["State"]["ExitCode"]) for s, x in by_service.items()}
    assert codes == dict.fromkeys(SERVICES, ("exited", 0)), f"{codes}\n{up.output()}"
    nets = {s: sorted(x["NetworkSettings"]["Networks"]) for s, x in by_service.items()}
    assert nets == {s: [f"{c.project}_fleet"] for s in SERVICES}, nets
    assert {s: x["Config"]["Hostname"] for s, x in by_service.items()} == {s: s for s in SERVICES}
    users = {s: x["Config"]["User"] for s, x in by_service.items()}
    assert users.pop("supervisor") == f"{RECORD_UID}:{RECORD_UID}"
    assert users == dict.fromkeys(users, "fleet"), users

    # the record, written by the supervisor (not as root) to the mounted folder
    out = c.runs / RECORD
    assert out.is_file(), f"no record in {c.runs}: {sorted(c.runs.iterdir())}\n{up.output()}"
    assert out.stat().st_uid == RECORD_UID
    rec = read_record(out)
    assert rec.complete, up.output()
    assert rec.summary is not None and rec.summary.reason == "all_reached", rec.summary
    assert rec.config.run_id == c.run_id
    assert_same_run(rec, sim_record(PAPER))
    steps = len(rec.steps)
    assert rec.raw_counts.get(raw_topic(c.run_id, "world/state")) == steps
    for i in load_scenario(PAPER).ids:
        assert rec.raw_counts.get(raw_topic(c.run_id, f"agent/{i}/obs")) == steps + 1, i

    # down: no container and no network of the project is left
    c.run("down", "--volumes", "--remove-orphans", timeout=DOWN_DEADLINE_S)
    assert c.containers() == []
    assert c.networks() == []
    assert c.engine.docker_res("network", "inspect", f"{c.project}_fleet").returncode != 0
