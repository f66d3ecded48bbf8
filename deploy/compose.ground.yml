# The ground station of a split deployment as containers (docs/deploy.md), the compose equivalent of
#   ibvs up --role ground --secrets OUT/ground --link tls/<onboard radio address>:7448
#
#   IBVS_SECRETS=/path/to/OUT/ground IBVS_ONBOARD_ADDR=<onboard radio address> \
#     docker compose -f deploy/compose.ground.yml up -d
#   IBVS_SECRETS=... IBVS_ONBOARD_ADDR=... docker compose -f deploy/compose.ground.yml run --rm task \
#     ibvs task send --tag 0 --depth 1
#
# A router only: it dials the onboard TLS link (and keeps retrying while the link is down) and
# is published on the host's loopback for the operator's tools (users operator / observer). The
# image runs as uid 1000: `chown -R 1000 OUT/ground`; mounted read-only.
name: aerial-ibvs-ground

services:
  router:
    build: ..
    image: ${IBVS_IMAGE:-aerial-ibvs:latest}
    init: true
    restart: unless-stopped
    stop_grace_period: 10s
    command: >-
      router --role ground --secrets /secrets --endpoint tcp/0.0.0.0:7447
      --link tls/${IBVS_ONBOARD_ADDR:?set IBVS_ONBOARD_ADDR to the onboard link address}:7448
    environment:
      IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}
    volumes:
      - ${IBVS_SECRETS:?set IBVS_SECRETS to the ground folder made by ibvs certs}:/secrets:ro
    ports:
      - "127.0.0.1:${IBVS_ROUTER_PORT:-7447}:7447"   # the operator's tools on this host
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 1).close()"]
      interval: 2s
      timeout: 2s
      retries: 15
      start_period: 5s

  # `docker compose -f deploy/compose.ground.yml run --rm task ibvs task send --tag 0 --depth 1`
  task:
    image: ${IBVS_IMAGE:-aerial-ibvs:latest}
    init: true
    profiles: [tools]
    restart: "no"
    depends_on:
      router:
        condition: service_healthy
    command: task status
    environment:
      IBVS_ENDPOINT: tcp/router:7447
      IBVS_ROBOT: ${IBVS_ROBOT:-uav}
      IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}
      ZENOH_CONFIG: /secrets/${IBVS_USER:-operator}.json5   # operator, or observer (read only)
    volumes:
      - ${IBVS_SECRETS:?set IBVS_SECRETS to the ground folder made by ibvs certs}:/secrets:ro
