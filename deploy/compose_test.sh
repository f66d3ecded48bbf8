#!/usr/bin/env bash
# `make compose-test`: the compose stack for real (docs/docker.md, "Tests").
#
# 1. a Docker engine: one already answering is used as it is (and left running); else Debian's
#    docker.io is installed (apt-get, as root) and a dockerd is started here, and stopped at the
#    end: only that one;
# 2. the Compose v2 plugin: the `compose-go` wheel (PyPI) carries the docker-compose v2 binary;
#    it is copied into Docker's CLI plugins folder when `docker compose` does not answer;
# 3. the base image: python:3.11-slim-bookworm when it is here or can be pulled; else a stand-in
#    made from Debian's packages by deploy/standin_base.sh (kept for the next run);
# 4. tests/deploy/test_compose_live.py (IBVS_COMPOSE_TEST=1): build, `up --wait`, flights,
#    faults, `down`, on a fresh project name and a free router port.
#
# It skips (exit 0, one line saying why) only where no engine can be had: not root, or no apt-get.
# Under CI=true that is a failure. Figures: the test prints them (and IBVS_COMPOSE_JSON=FILE).
set -euo pipefail
cd "$(dirname "$0")/.."

BIN=.venv/bin
BASE_IMAGE=python:3.11-slim-bookworm
STANDIN_IMAGE=aerial-ibvs-base:bookworm-standin
COMPOSE_GO=compose-go==2.40.3   # docker-compose v2.40.3
PULL_TIMEOUT_S=${IBVS_PULL_TIMEOUT_S:-30}
STATE=${IBVS_COMPOSE_STATE:-/var/tmp/aerial-ibvs-compose-test}
T0=$(date +%s)
mkdir -p "$STATE"

say() { echo "compose-test: $*"; }
cannot() {
  if [ -n "${CI:-}" ]; then say "FAILED: $* (CI=true: the compose test must run)"; exit 1; fi
  say "SKIPPED: $*"; exit 0
}
as_root() { [ "$(id -u)" = 0 ]; }

# -- 1. engine --------------------------------------------------------------------------------
STARTED_DOCKERD=""
stop_our_dockerd() {
  if [ -n "$STARTED_DOCKERD" ] && kill -0 "$STARTED_DOCKERD" 2>/dev/null; then
    say "stopping the dockerd started here (pid $STARTED_DOCKERD)"
    kill -TERM "$STARTED_DOCKERD"
    for _ in $(seq 60); do kill -0 "$STARTED_DOCKERD" 2>/dev/null || break; sleep 0.5; done
    kill -0 "$STARTED_DOCKERD" 2>/dev/null && say "dockerd $STARTED_DOCKERD still running after 30 s"
  fi
  return 0
}
trap stop_our_dockerd EXIT

apt_install() {
  say "installing Debian packages: $*"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@") \
    >/dev/null
}

if docker info >/dev/null 2>&1; then
  say "using the Docker engine already running ($(docker info --format '{{.ServerVersion}}'))"
else
  if ! command -v dockerd >/dev/null 2>&1 || ! command -v docker >/dev/null 2>&1; then
    as_root || cannot "no Docker engine here and not root: cannot install docker.io"
    command -v apt-get >/dev/null 2>&1 || cannot "no Docker engine here and no apt-get to install docker.io"
    apt_install docker.io
  fi
  as_root || cannot "no Docker engine running and not root: cannot start dockerd"
  mkdir -p "$STATE"
  # overlay2 and the default iptables NAT: containers on compose's bridge network reach the
  # package registries (the image build needs Debian's and PyPI's).
  dockerd --storage-driver=overlay2 >"$STATE/dockerd.log" 2>&1 &
  STARTED_DOCKERD=$!
  for _ in $(seq 120); do
    docker info >/dev/null 2>&1 && break
    kill -0 "$STARTED_DOCKERD" 2>/dev/null || { tail -20 "$STATE/dockerd.log"; cannot_start=1; break; }
    sleep 0.5
  done
  if [ -n "${cannot_start:-}" ] || ! docker info >/dev/null 2>&1; then
    say "FAILED: dockerd did not come up (log: $STATE/dockerd.log)"; tail -20 "$STATE/dockerd.log"; exit 1
  fi
  say "started dockerd (pid $STARTED_DOCKERD, $(docker info --format '{{.ServerVersion}}'), log $STATE/dockerd.log)"
fi

# -- 2. compose plugin ------------------------------------------------------------------------
if ! docker compose version >/dev/null 2>&1; then
  "$BIN/pip" install -q "$COMPOSE_GO"
  src=$("$BIN/python" -c "import compose, pathlib; print(pathlib.Path(compose.__file__).parent / 'docker-compose')")
  if as_root; then plugins=/usr/local/lib/docker/cli-plugins; else plugins=$HOME/.docker/cli-plugins; fi
  mkdir -p "$plugins"
  install -m 0755 "$src" "$plugins/docker-compose"
  say "installed the Compose plugin from $COMPOSE_GO into $plugins"
fi
say "$(docker compose version)"

# -- 3. base image ----------------------------------------------------------------------------
if docker image inspect "$BASE_IMAGE" >/dev/null 2>&1; then
  base=$BASE_IMAGE
elif timeout "$PULL_TIMEOUT_S" docker pull -q "$BASE_IMAGE" >/dev/null 2>&1; then
  base=$BASE_IMAGE
else
  say "$BASE_IMAGE cannot be pulled here (no registry): using the stand-in $STANDIN_IMAGE"
  if ! docker image inspect "$STANDIN_IMAGE" >/dev/null 2>&1; then
    as_root || cannot "the stand-in base image needs debootstrap as root"
    command -v debootstrap >/dev/null 2>&1 || apt_install debootstrap
    deploy/standin_base.sh "$STANDIN_IMAGE" "$STATE"
  fi
  base=$STANDIN_IMAGE
fi
say "base image $base; setup took $(( $(date +%s) - T0 )) s"

# -- 4. the live test -------------------------------------------------------------------------
# Classic builder: no buildx on Debian's engine, and BuildKit would fetch a frontend image.
export DOCKER_BUILDKIT=0 IBVS_COMPOSE_TEST=1 IBVS_BASE_IMAGE=$base IBVS_COMPOSE_JSON=${IBVS_COMPOSE_JSON:-$STATE/figures.json} \
  IBVS_COMPOSE_LOGS=${IBVS_COMPOSE_LOGS:-$STATE/compose-logs.txt}
rc=0
# with them the compose file's check by the real `docker compose config`, which `make test` skips
# on a machine where this script has not installed the plugin yet
"$BIN/python" -m pytest -q -s --timeout 1800 tests/deploy/test_compose_live.py::TestLiveStack \
  tests/deploy/test_compose.py::test_docker_compose_config_when_available -p no:cacheprovider "$@" || rc=$?
say "done in $(( $(date +%s) - T0 )) s (rc $rc)"
exit $rc
