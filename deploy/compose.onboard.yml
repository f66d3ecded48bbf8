# The onboard host of a split deployment as containers (docs/deploy.md), the compose equivalent of
#   ibvs up --role onboard --secrets OUT/onboard --link tls/<radio address>:7448
#
#   IBVS_SECRETS=/path/to/OUT/onboard IBVS_LINK_ADDR=<radio address> \
#     docker compose -f deploy/compose.onboard.yml up -d
#
# The router listens on the compose network for the services (user/password checked on every
# session) and on the TLS link, published on IBVS_LINK_ADDR:7448 only (the address the onboard
# certificate names: `ibvs certs --host <radio address>`). The image runs as uid 1000: make the
# secrets readable by it (`chown -R 1000 OUT/onboard`); they are mounted read-only.
name: aerial-ibvs-onboard

x-service: &service
  image: ${IBVS_IMAGE:-aerial-ibvs:latest}
  init: true
  # the policy of `ibvs up --restart on-failure`: a service that exits (crash, OOM kill) is restarted
  # after a delay the engine doubles from 100 ms, at most 5 times (then left down: a crash loop is
  # reported by `docker compose ps`, not looped forever); a clean exit (SIGTERM, `docker compose
  # stop`) stays down. The router keeps `unless-stopped`: never taken down by a service.
  restart: on-failure:5
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy
  volumes:
    - ${IBVS_SECRETS:?set IBVS_SECRETS to the onboard folder made by ibvs certs}:/secrets:ro

x-bus-env: &bus-env
  IBVS_ENDPOINT: tcp/router:7447
  IBVS_ROBOT: ${IBVS_ROBOT:-uav}
  IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}

services:
  router:
    build: ..
    image: ${IBVS_IMAGE:-aerial-ibvs:latest}
    init: true
    restart: unless-stopped
    stop_grace_period: 10s
    command: router --role onboard --secrets /secrets --endpoint tcp/0.0.0.0:7447 --link tls/0.0.0.0:7448
    environment:
      IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}
    volumes:
      - ${IBVS_SECRETS:?set IBVS_SECRETS to the onboard folder made by ibvs certs}:/secrets:ro
    ports:
      - "${IBVS_LINK_ADDR:-127.0.0.1}:7448:7448"   # the TLS link, for the ground router only
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 1).close()"]
      interval: 2s
      timeout: 2s
      retries: 15
      start_period: 5s

  sim:
    <<: *service
    command: sim --mode realtime
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/robot.json5   # one credential per service (least privilege, docs/deploy.md)
      MUJOCO_GL: ${IBVS_MUJOCO_GL:-egl}

  detector:
    <<: *service
    command: detector --family 36h11
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/detector.json5

  controller:
    <<: *service
    command: controller
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/controller.json5
