# flowform co-simulation, one container per service, on a Zenoh bus routed by the world.
#
#   bash .ci/containers.sh                      # as root: podman, base image, flowform:latest
#   .venv/bin/podman-compose up --abort-on-container-failure; .venv/bin/podman-compose down
#   FLOWFORM_FOLLOWERS=4 FLOWFORM_RUN_ID=four .venv/bin/podman-compose up   # 5 robots -> out/four.mcap
#   flowform up [--scale follower=N]            # the same services as local processes
#   ... -f compose.yaml -f compose.secure.yaml ...  # with TLS and access control (see that file)
# (`down` after each run: podman-compose cannot replace containers of a different scale.)
#
# Variables: FLOWFORM_SCENARIO (a path inside the image, relative to /app),
# FLOWFORM_FOLLOWERS (follower replicas = the world's --followers), FLOWFORM_RUN_ID,
# FLOWFORM_GROUP_SIZE (followers per replica; e.g. 100 robots in 4 replicas:
#   FLOWFORM_FOLLOWERS=99 FLOWFORM_GROUP_SIZE=25 flowform up --scale follower=4).
# FLOWFORM_FORCE=1 (overwrite an existing recording; without it the logger refuses).
# Recordings: ./out/<run id>.mcap.
name: flowform

x-podman:
  in_pod: false          # podman-compose: plain containers on the project network, no pod

x-service: &service
  image: flowform:latest
  ulimits:               # podman here refuses its default rlimits: give them explicitly
    nofile: {soft: 4096, hard: 8192}
    nproc: 4096
  environment: &environment
    FLOWFORM_RUN_ID: ${FLOWFORM_RUN_ID:-compose}
    FLOWFORM_CONNECT: tcp/world:7447     # clients reach the world by its service name
    FLOWFORM_STARTUP_TIMEOUT: "60"       # containers start one after another
    FLOWFORM_FORCE: ${FLOWFORM_FORCE:-0}  # 1: the logger may overwrite out/<run id>.mcap

services:
  world:                 # router and clock master; waits for all the others, then runs
    <<: *service
    build:
      context: .
      dockerfile: Containerfile
      network: host      # the build installs from PyPI
    environment:
      <<: *environment
      FLOWFORM_LISTEN: tcp/0.0.0.0:7447
    command: [python, -m, flowform_services.world,
              --scenario, "${FLOWFORM_SCENARIO:-scenarios/paper.yaml}",
              --followers, "${FLOWFORM_FOLLOWERS:-2}"]

  leader:
    <<: *service
    depends_on: [world]
    command: [python, -m, flowform_services.leader]

  follower:              # scaled; each replica claims a free robot index from the world, or with
    <<: *service         # FLOWFORM_GROUP_SIZE=K up to K consecutive ones (one process, one batch)
    depends_on: [world]
    environment:
      <<: *environment
      FLOWFORM_GROUP_SIZE: ${FLOWFORM_GROUP_SIZE:-1}
    deploy:
      mode: replicated   # the default, but podman-compose reads replicas only with it
      replicas: ${FLOWFORM_FOLLOWERS:-2}
    command: [python, -m, flowform_services.follower]

  logger:                # writes /recordings/<run id>.mcap
    <<: *service
    depends_on: [world]
    volumes:
      - ./out:/recordings
    command: [python, -m, flowform_services.logger, --out, /recordings]
