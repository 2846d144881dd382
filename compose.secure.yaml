# TLS with mutual authentication and access control (services/security.py), over compose.yaml:
# every link is tls/, each container holds the CA's certificate and its own certificate and key
# only (never ca.key), and the world's router lets each participant use only its own keys.
#
#   .venv/bin/flowform certs certs --any-follower      # once: ./certs, a CA and a certificate each
#   .venv/bin/podman-compose -f compose.yaml -f compose.secure.yaml up --abort-on-container-failure
#   .venv/bin/podman-compose -f compose.yaml -f compose.secure.yaml down
#   flowform up -f compose.yaml -f compose.secure.yaml  # the same as local processes
#
# The scaled follower replicas share the certificate `follower`, valid for any follower's keys
# but not the leader's (Compose gives replicas no identity; each claims its index from the
# world).  FLOWFORM_CERTS_DIR: the host folder of the certificates (default ./certs).
services:
  world:
    environment:
      FLOWFORM_CERTS: /certs
      FLOWFORM_LISTEN: tls/0.0.0.0:7447
    volumes:
      - ${FLOWFORM_CERTS_DIR:-./certs}/ca.crt:/certs/ca.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/world.crt:/certs/world.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/world.key:/certs/world.key:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/participants.txt:/certs/participants.txt:ro

  leader:
    environment:
      FLOWFORM_CERTS: /certs
      FLOWFORM_CONNECT: tls/world:7447
    volumes:
      - ${FLOWFORM_CERTS_DIR:-./certs}/ca.crt:/certs/ca.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/leader.crt:/certs/leader.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/leader.key:/certs/leader.key:ro

  follower:
    environment:
      FLOWFORM_CERTS: /certs
      FLOWFORM_CONNECT: tls/world:7447
    volumes:
      - ${FLOWFORM_CERTS_DIR:-./certs}/ca.crt:/certs/ca.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/follower.crt:/certs/follower.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/follower.key:/certs/follower.key:ro

  logger:
    environment:
      FLOWFORM_CERTS: /certs
      FLOWFORM_CONNECT: tls/world:7447
    volumes:
      - ${FLOWFORM_CERTS_DIR:-./certs}/ca.crt:/certs/ca.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/logger.crt:/certs/logger.crt:ro
      - ${FLOWFORM_CERTS_DIR:-./certs}/logger.key:/certs/logger.key:ro
