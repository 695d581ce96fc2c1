# Single-machine deployment of a distributed essg run with Docker Compose: a Zenoh router,
# a one-shot cache builder, the learner and ESSG_ACTORS actors (default 2), all from the
# local image essg:latest (scripts/docker-image.sh; no registry is used).
#
#   bash scripts/docker-image.sh                                  # base image + app image
#   docker-compose -f deploy/docker-compose.yml up -d --scale actor=2
#   docker wait "$(docker-compose -f deploy/docker-compose.yml ps -q learner)"
#   docker-compose -f deploy/docker-compose.yml down              # stops the actors
# (`docker compose` works the same; scripts/compose-check.sh runs all of it and checks
# the metrics.)
#
# Everyone connects to tcp/router:7447 in client mode: explicit endpoints, no multicast
# scouting (containers have none), nobody but the router listens. The learner runs
# deploy/compose.toml and exits when its block budget is done; actors run until compose
# stops them (SIGTERM ends them between chunks). The cache is built first by the `cache`
# service; the learner and actors start after it completed and open the same file.
#
# Host folders (bind mounts), relative to this file unless absolute:
#   ESSG_COMPOSE_CACHE  cache folder mounted at /cache   (default ../runs/compose/cache)
#   ESSG_COMPOSE_RUNS   run folders mounted at /runs     (default ../runs/compose/runs)
#   ESSG_RUN_NAME       the learner's run folder in it   (default compose)
# Other settings: ESSG_IMAGE (default essg:latest), ESSG_ACTOR_ENVS (default 8),
# ESSG_UID/ESSG_GID (owner of what the containers write; default 0:0).
# Zenoh is built without shared memory, so the default 64 MB /dev/shm is enough.
#
# The learner and the actors mount the cache read-only, which makes them read it without
# LMDB's lock file (safe: a cache is never written in place). With a lock file, readers
# register under their process id, and every container's main process is pid 1 in its
# own pid namespace: the second container's first read fails with EAGAIN (os error 11).

x-essg: &essg
  image: ${ESSG_IMAGE:-essg:latest}
  user: "${ESSG_UID:-0}:${ESSG_GID:-0}"

services:
  router:
    image: ${ESSG_IMAGE:-essg:latest}
    command: ["essg-router", "--listen", "tcp/0.0.0.0:7447"]
    stop_grace_period: 10s

  cache:
    <<: *essg
    volumes:
      - ${ESSG_COMPOSE_CACHE:-../runs/compose/cache}:/cache
    # A no-op when the file exists (a finished build is renamed into place atomically).
    command:
      - sh
      - -c
      - >-
        test -e /cache/procgen6-small.lmdb
        || exec essg-cache build --procgen 6 --preset small --quiet --out /cache/procgen6-small.lmdb
    restart: "no"

  learner:
    <<: *essg
    command:
      - essg-learner
      - --config
      - /etc/essg/compose.toml
      - --run-dir
      - /runs/${ESSG_RUN_NAME:-compose}
      - --resume-or-start
    volumes:
      - ${ESSG_COMPOSE_CACHE:-../runs/compose/cache}:/cache:ro
      - ${ESSG_COMPOSE_RUNS:-../runs/compose/runs}:/runs
      - ./compose.toml:/etc/essg/compose.toml:ro
    depends_on:
      router:
        condition: service_started
      cache:
        condition: service_completed_successfully
    restart: "no"
    stop_grace_period: 30s

  actor:
    <<: *essg
    command:
      - essg-actor
      - --mode
      - client
      - --connect
      - tcp/router:7447
      - --run-id
      - compose
      - --envs
      - "${ESSG_ACTOR_ENVS:-8}"
      - --cache
      - /cache/procgen6-small.lmdb
      - --threads
      - "1"
      - --wait-timeout
      - "${ESSG_ACTOR_WAIT_TIMEOUT:-300}"
    volumes:
      - ${ESSG_COMPOSE_CACHE:-../runs/compose/cache}:/cache:ro
    depends_on:
      router:
        condition: service_started
      cache:
        condition: service_completed_successfully
    # `docker-compose up --scale actor=N` overrides this (Compose v1 ignores deploy:).
    deploy:
      replicas: ${ESSG_ACTORS:-2}
    restart: "no"
    stop_grace_period: 30s
