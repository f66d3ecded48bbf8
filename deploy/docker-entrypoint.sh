#!/bin/sh
# Entrypoint of the aerial-ibvs image: every container runs `ibvs ARGS...`.
#
# A leading `ibvs` is dropped, so both spellings work:
#   docker compose run --rm task ibvs task send --tag 0 --depth 1
#   docker compose run --rm task task send --tag 0 --depth 1
# No arguments prints `ibvs --help`. For a shell: docker compose run --rm --entrypoint sh task
# `exec` keeps no shell between tini (compose `init: true`) and ibvs, so SIGTERM reaches ibvs.
set -eu
if [ "$#" -gt 0 ] && [ "$1" = "ibvs" ]; then
  shift
fi
if [ "$#" -eq 0 ]; then
  set -- --help
fi
exec ibvs "$@"
