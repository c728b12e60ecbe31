# The paper scenario with every role in its own container (its own host and address).
#   docker compose -f docker/compose.yaml up --abort-on-container-exit
# A star, as `fleet up` runs it: the world is the hub (a Zenoh router) on the compose
# network, and every other role is a client that connects to it.
x-role: &role
  image: fleet
  build:
    context: ..
    dockerfile: docker/Dockerfile
  volumes:
    - ../runs:/opt/fleet/runs
  environment:
    PYTHONUNBUFFERED: "1"

services:
  world:
    <<: *role
    command: [world, configs/paper.toml, --run-id, paper, --mode, router,
              --listen, "tcp/0.0.0.0:7447"]
  supervisor:
    <<: *role
    user: root
    command: [supervisor, configs/paper.toml, --run-id, paper, --out, runs/paper-docker.mcap,
              --mode, client, --connect, "tcp/world:7447"]
  agent1:
    <<: *role
    command: [agent, configs/paper.toml, --id, "1", --run-id, paper,
              --mode, client, --connect, "tcp/world:7447"]
  agent2:
    <<: *role
    command: [agent, configs/paper.toml, --id, "2", --run-id, paper,
              --mode, client, --connect, "tcp/world:7447"]
  agent3:
    <<: *role
    command: [agent, configs/paper.toml, --id, "3", --run-id, paper,
              --mode, client, --connect, "tcp/world:7447"]
  agent4:
    <<: *role
    command: [agent, configs/paper.toml, --id, "4", --run-id, paper,
              --mode, client, --connect, "tcp/world:7447"]
