# The secured variant of deploy/docker-compose.yml, as an override file: the router speaks
# only QUIC (TLS 1.3), admits only the users of credentials.txt and applies the access control of
# deploy/zenoh/secure/router.json5; the learner and the actors connect to quic/router:7447
# with their rendered client configs (user/password, the throwaway CA).
#
#   bash scripts/make-certs.sh runs/compose/certs --mount /certs
#   ESSG_COMPOSE_CERTS=$PWD/runs/compose/certs docker-compose \
#       -f deploy/docker-compose.yml -f deploy/docker-compose.secure.yml up -d
#   (ESSG_COMPOSE_SECURE=1 bash scripts/compose-check.sh does all of it and checks the run)
#
# The actors of `--scale` share one user (`actor`): replicas cannot have configs of their
# own. For per-actor identities (make-certs.sh --actor ID) declare one service per actor
# with `--id ID --zenoh-config /certs/actor-ID.json5`.
#
# ESSG_COMPOSE_CERTS  the folder make-certs.sh wrote (rendered with --mount /certs)

services:
  router:
    command: ["essg-router", "--config", "/certs/router.json5", "--listen", "quic/0.0.0.0:7447"]
    volumes:
      - ${ESSG_COMPOSE_CERTS:?set ESSG_COMPOSE_CERTS to the folder of scripts/make-certs.sh DIR --mount /certs}:/certs:ro

  learner:
    command:
      - essg-learner
      - --config
      - /etc/essg/compose.toml
      - --run-dir
      - /runs/${ESSG_RUN_NAME:-compose}
      - --resume-or-start
      - --mode
      - client
      - --connect
      - quic/router:7447
      - --zenoh-config
      - /certs/learner.json5
    volumes:
      - ${ESSG_COMPOSE_CERTS:?set ESSG_COMPOSE_CERTS}:/certs:ro

  actor:
    command:
      - essg-actor
      - --mode
      - client
      - --connect
      - quic/router:7447
      - --zenoh-config
      - /certs/actor.json5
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
      - ${ESSG_COMPOSE_CERTS:?set ESSG_COMPOSE_CERTS}:/certs:ro
