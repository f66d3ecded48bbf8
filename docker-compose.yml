# aerial-ibvs as containers (docs/docker.md):
#   docker compose up -d                        credentials, then router + sim + detector + controller
#   ibvs task send --tag 0 --depth 1            from the host (router published on 127.0.0.1:7447;
#                                               it logs in with the run's tools credential, no flags)
#   docker compose run --rm task ibvs task send --tag 0 --depth 1      from a container
#   docker compose down                         stops and removes every container and the network
#
# Settings: host environment variables or a `.env` file next to this file (table in docs/docker.md):
#   IBVS_ROBOT, IBVS_LOG_LEVEL         read by every service (environment below)
#   IBVS_SIM_MODE, IBVS_START          sim --mode / --start
#   IBVS_SIM_ARGS                      more `ibvs sim` options, e.g. "--noise 0.1 --wind 0.5,0"
#   IBVS_TAG_FAMILY                    detector --family
#   IBVS_MUJOCO_GL                     MUJOCO_GL of the sim (egl)
#   IBVS_WORLD, IBVS_PARAMS            file names in IBVS_CONFIG_DIR (mounted read-only on /config):
#                                      sim --world /config/$IBVS_WORLD, controller --params ...
#   IBVS_PROFILE                       controller --profile (default | fast | thesis)
#   IBVS_ROUTER_PORT                   host port of the router (127.0.0.1 only)
#   IBVS_CONFIG_DIR, IBVS_IMAGE        host folder mounted on /config (./deploy/config); image name
#   IBVS_BASE_IMAGE                    base image of the build (python:3.11-slim-bookworm)
#   IBVS_INSECURE                      1: the old open bus (no credentials; the router warns)
#   XDG_RUNTIME_DIR, HOME              the host user's: where the credentials go (below)
# Every `environment:` key set here is one a service reads; the other settings become command-line
# options (tests/deploy/test_compose.py checks both against the `ibvs` CLI).
#
# Router: `ibvs router` from our own image, NOT the official eclipse/zenoh (zenohd) image. Why:
#  - it is the router the tests and `ibvs up` run (services/common/router.py: same zenoh 1.10.2
#    build as the services, same scouting/adminspace settings), so what CI tests is what runs here;
#    no zenohd can be had on the project's machines to test a zenohd config with;
#  - one image to build and no second image to pin and keep in step with the pip package;
#  - routing runs on zenoh's own threads, not Python's (zenoh's router is Rust code inside the
#    extension: no Python and no GIL per message), so the Python process around it adds no
#    per-message cost.
# To use zenohd instead: image eclipse/zenoh:<the installed eclipse-zenoh version>, command
# `-l tcp/0.0.0.0:7447 --no-multicast-scouting` (zenohd ignores ZENOH_CONFIG).
#
# Closed by default (services/common/compose_credentials.py): the one-shot `credentials` service
# makes, once, a password per service user in the host user's runtime folder
# ($XDG_RUNTIME_DIR/ibvs, else ~/.config/ibvs: what `ibvs up` uses) and links it under the router's
# host endpoint, so the host's `ibvs` of that user logs in as `tools` with no flags. Every other
# container mounts that folder read-only on /secrets and runs under its own uid (`user:`), owner
# of its own file only (0400): a compromised detector cannot read the controller's credential. The
# router checks every session against users.txt and the services' access list (the roles of
# `ibvs up`). That container runs as root with only the capabilities to make and chown the files,
# no network, and mounts the host user's XDG_RUNTIME_DIR (else HOME: a folder that exists, so that
# Docker never makes a root-owned ~/.config for a missing bind source).
#
# `docker compose down` leaves no container, network or volume behind: no named or external
# volumes or networks, only compose's default network (removed by `down`) and bind mounts,
# read-only but for the credentials service's. The credentials folder stays, for the next `up`
# (remove it to rotate them, docs/docker.md).
#
# Health: every service's check is `ibvs health <service>` (services/task_cli/cmd_health.py): its
# liveliness token alive/<service> and its diag/<service> reply; the router's, its zenoh admin
# space. `docker compose up -d --wait` returns once all four are healthy.
#
# Optional options are spelled `${VAR:+--opt=}${VAR:-}`, never `${VAR:+--opt ${VAR}}`: compose
# interpolates a nested ${VAR} even where the outer one is unset, and warns for each.

name: aerial-ibvs

x-service: &service
  image: ${IBVS_IMAGE:-aerial-ibvs:latest}
  init: true                 # tini as PID 1: forwards SIGTERM to ibvs, reaps children
  # the policy of `ibvs up --restart on-failure`: a service that exits (crash, OOM kill) is restarted
  # after a delay the engine doubles from 100 ms, at most 5 times (then left down: a crash loop is
  # reported by `docker compose ps`, not looped forever); a clean exit (SIGTERM, `docker compose
  # stop`) stays down. The router keeps `unless-stopped`: never taken down by a service.
  restart: on-failure:5
  stop_grace_period: 10s
  depends_on:
    router:
      condition: service_healthy
  labels:
    # a switch to or from IBVS_INSECURE recreates every service (a label is part of its config):
    # one still running would keep the session of the other kind, which the new router refuses
    org.aerial-ibvs.insecure: ${IBVS_INSECURE:-0}
  volumes:
    - ${IBVS_CONFIG_DIR:-./deploy/config}:/config:ro
    - &secrets ${XDG_RUNTIME_DIR:-$HOME/.config}/ibvs/compose-tcp-127.0.0.1-${IBVS_ROUTER_PORT:-7447}:/secrets:ro

# Timing of every health check (the `test:` is per service, `ibvs health SERVICE --timeout 10`).
# One check is a Python start (~0.2 CPU s; every 5 s keeps four of them under a tenth of a core),
# which took 10-30 s on a 2-core machine at a load average of 20-40: a generous timeout and
# retries, so that only a service that stopped answering turns unhealthy, never a slow machine
# (an unhealthy router keeps `docker compose run` and `up` of the others from starting).
x-health: &health
  interval: 5s
  timeout: 60s
  retries: 5
  start_period: 60s

x-bus-env: &bus-env
  # Each service connects to the router by its compose host name; the bus layer retries forever.
  IBVS_ENDPOINT: tcp/router:7447
  IBVS_ROBOT: ${IBVS_ROBOT:-uav}
  IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}

services:
  # One-shot: makes (or keeps) the run's credentials, then exits 0; the router waits for it.
  credentials:
    image: ${IBVS_IMAGE:-aerial-ibvs:latest}
    init: true
    restart: "no"
    user: "0:0"                # to give each file to its container's uid
    cap_drop: [ALL]
    cap_add: [CHOWN, DAC_OVERRIDE, FOWNER]
    security_opt: ["no-new-privileges:true"]
    network_mode: none
    command: credentials --publish tcp/127.0.0.1:${IBVS_ROUTER_PORT:-7447} --owner-of /host
    environment:
      # runtime_root() in here is the host user's, seen through /host
      XDG_RUNTIME_DIR: ${XDG_RUNTIME_DIR:+/host}
      HOME: /host
      IBVS_INSECURE: ${IBVS_INSECURE:-0}
      IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}
    volumes:
      - ${XDG_RUNTIME_DIR:-$HOME}:/host

  router:
    build:                   # the one image; the other services use it by name
      context: .
      args:
        BASE_IMAGE: ${IBVS_BASE_IMAGE:-python:3.11-slim-bookworm}
    image: ${IBVS_IMAGE:-aerial-ibvs:latest}
    init: true
    restart: unless-stopped
    stop_grace_period: 10s
    user: "61000:61000"        # owner of users.txt (COMPOSE_UIDS)
    group_add: ["61004"]       # its health check reads tools.json5 (0640, group of the tools)
    depends_on:
      credentials:
        condition: service_completed_successfully
    command: router --endpoint tcp/0.0.0.0:7447 --users /secrets/users.txt
    environment:
      IBVS_LOG_LEVEL: ${IBVS_LOG_LEVEL:-INFO}
      IBVS_INSECURE: ${IBVS_INSECURE:-0}      # 1: --users ignored, open bus, a warning in its log
    volumes:
      - *secrets
    ports:
      # Host side on loopback only: `ibvs task send` from this host, nobody else on the network.
      - "127.0.0.1:${IBVS_ROUTER_PORT:-7447}:7447"
    healthcheck:
      <<: *health
      test: ["CMD", "ibvs", "health", "router", "--endpoint", "tcp/127.0.0.1:7447",
             "--zenoh-config", "/secrets/tools.json5", "--timeout", "10"]

  sim:
    <<: *service
    user: "61001:61001"        # owner of robot.json5 (COMPOSE_UIDS), as each service below its own
    command: >-
      sim --mode ${IBVS_SIM_MODE:-realtime}
      ${IBVS_WORLD:+--world=/config/}${IBVS_WORLD:-}
      ${IBVS_START:+--start=}${IBVS_START:-}
      ${IBVS_SIM_ARGS:-}
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/robot.json5   # the sim is camera + vehicle (ACL user `robot`)
      # Read by MuJoCo (the image sets egl too). A namespaced host variable, so that a host's own
      # MUJOCO_GL (glfw on a desktop) does not leak into the container.
      MUJOCO_GL: ${IBVS_MUJOCO_GL:-egl}
    healthcheck:
      <<: *health
      test: ["CMD", "ibvs", "health", "robot", "--timeout", "10"]

  detector:
    <<: *service
    user: "61002:61002"
    command: detector --family ${IBVS_TAG_FAMILY:-36h11}
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/detector.json5
    healthcheck:
      <<: *health
      test: ["CMD", "ibvs", "health", "detector", "--timeout", "10"]

  controller:
    <<: *service
    user: "61003:61003"
    command: >-
      controller
      ${IBVS_PARAMS:+--params=/config/}${IBVS_PARAMS:-}
      ${IBVS_PROFILE:+--profile=}${IBVS_PROFILE:-}
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/controller.json5
    healthcheck:
      <<: *health
      test: ["CMD", "ibvs", "health", "controller", "--timeout", "10"]

  # One-shot `ibvs` commands in a container (not started by `up`):
  #   docker compose run --rm task ibvs task send --tag 0 --depth 1
  #   docker compose run --rm task                  (default: `ibvs task status`)
  # Pose files for `task send --pose-file` go in IBVS_CONFIG_DIR: --pose-file /config/pose.yaml
  task:
    <<: *service
    profiles: [tools]
    restart: "no"
    user: "61004:61004"        # tools.json5 is group-readable by it (and owned by the host user)
    command: task status
    environment:
      <<: *bus-env
      ZENOH_CONFIG: /secrets/tools.json5
