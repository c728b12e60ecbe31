# The paper scenario (configs/paper.toml, agents 1-4) with every role in its own container,
# each its own host with its own address on the network `fleet`. From the repository root:
#   docker compose -f docker/compose.yaml up        (or docker-compose, Compose v1)
# It ends by itself: every container exits 0 when every agent reached its goal, and the
# supervisor leaves the record in runs/paper-docker.mcap (then: fleet report runs/paper-docker.mcap).
# A star, as `fleet up` runs it: the world is the hub (a Zenoh router) at tcp/world:7447, and
# every other role is a client that connects to it (and retries for 30 s while the run starts).
#
# Every setting has a default; override with environment variables:
#   FLEET_IMAGE   the image every role runs (fleet; built from docker/Dockerfile when missing)
#   FLEET_BASE    its build argument BASE, the base image (python:3.11-slim)
#   FLEET_WHEELS  its build argument WHEELS, a wheel directory inside the repository for a build
#                 with no package index (none)
#   FLEET_RUNS    the host directory the record goes to (../runs, next to this folder: runs/)
#   FLEET_RUN_ID  the run id, the Zenoh key prefix fleet/<run id>/ (paper)
#   FLEET_UID, FLEET_GID  the user the supervisor writes the record as (0, root, so that it can
#                 write to a directory Docker creates; FLEET_UID=$(id -u) FLEET_GID=$(id -g)
#                 gives you the record, if FLEET_RUNS exists and is yours)
# The other roles run as the image's own user, fleet (uid 10001).
x-role: &role
  image: ${FLEET_IMAGE:-fleet}
  build:
    context: ..
    dockerfile: docker/Dockerfile
    args:
      BASE: ${FLEET_BASE:-python:3.11-slim}
      WHEELS: ${FLEET_WHEELS:-}
  networks: [fleet]
  environment:
    PYTHONUNBUFFERED: "1"

services:
  world:
    <<: *role
    hostname: world
    command: [world, configs/paper.toml, --run-id, "${FLEET_RUN_ID:-paper}",
              --mode, router, --listen, "tcp/0.0.0.0:7447"]
  supervisor:
    <<: *role
    hostname: supervisor
    depends_on: [world]
    user: "${FLEET_UID:-0}:${FLEET_GID:-0}"
    volumes:
      - ${FLEET_RUNS:-../runs}:/opt/fleet/runs
    command: [supervisor, configs/paper.toml, --run-id, "${FLEET_RUN_ID:-paper}",
              --out, runs/paper-docker.mcap, --mode, client, --connect, "tcp/world:7447"]
  agent1:
    <<: *role
    hostname: agent1
    depends_on: [world]
    command: [agent, configs/paper.toml, --id, "1", --run-id, "${FLEET_RUN_ID:-paper}",
              --mode, client, --connect, "tcp/world:7447"]
  agent2:
    <<: *role
    hostname: agent2
    depends_on: [world]
    command: [agent, configs/paper.toml, --id, "2", --run-id, "${FLEET_RUN_ID:-paper}",
              --mode, client, --connect, "tcp/world:7447"]
  agent3:
    <<: *role
    hostname: agent3
    depends_on: [world]
    command: [agent, configs/paper.toml, --id, "3", --run-id, "${FLEET_RUN_ID:-paper}",
              --mode, client, --connect, "tcp/world:7447"]
  agent4:
    <<: *role
    hostname: agent4
    depends_on: [world]
    command: [agent, configs/paper.toml, --id, "4", --run-id, "${FLEET_RUN_ID:-paper}",
              --mode, client, --connect, "tcp/world:7447"]

networks:
  # A user-defined bridge: each container has its own address on it and finds the others by
  # name. Internal: the run needs nothing outside it, so nothing in it reaches out.
  fleet:
    internal: true
