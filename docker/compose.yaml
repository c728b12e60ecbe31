# The paper scenario with every role in its own container (its own host and address).
#   docker compose -f docker/compose.yaml up --abort-on-container-exit
# The world listens on the compose network; every other role connects to it and
# listens on its own container address, so the Zenoh peers form a mesh.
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
    command: [world, configs/paper.toml, --run-id, paper, --listen, "tcp/0.0.0.0:7447"]
  supervisor:
    <<: *role
    user: root
    command: [supervisor, configs/paper.toml, --run-id, paper, --out, runs/paper-docker.mcap,
              --connect, "tcp/world:7447", --listen, "tcp/0.0.0.0:0"]
  agent1:
    <<: *role
    command: [agent, configs/paper.toml, --id, "1", --run-id, paper,
              --connect, "tcp/world:7447", --listen, "tcp/0.0.0.0:0"]
  agent2:
    <<: *role
    command: [agent, configs/paper.toml, --id, "2", --run-id, paper,
              --connect, "tcp/world:7447", --listen, "tcp/0.0.0.0:0"]
  agent3:
    <<: *role
    command: [agent, configs/paper.toml, --id, "3", --run-id, paper,
              --connect, "tcp/world:7447", --listen, "tcp/0.0.0.0:0"]
  agent4:
    <<: *role
    command: [agent, configs/paper.toml, --id, "4", --run-id, paper,
              --connect, "tcp/world:7447", --listen, "tcp/0.0.0.0:0"]
