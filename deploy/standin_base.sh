#!/usr/bin/env bash
# A stand-in for python:3.11-slim-bookworm where no container registry can be reached (the
# project's CI machines): Debian bookworm's own Python 3.11, made with debootstrap, as root.
#   deploy/standin_base.sh IMAGE [CACHE_DIR]
# Users pull the real image; this only lets `make compose-test` build the project's Dockerfile
# (docs/docker.md). CACHE_DIR keeps the downloaded .debs, so a rebuild downloads nothing.
set -euo pipefail
image=${1:?usage: standin_base.sh IMAGE [CACHE_DIR]}
cache=${2:-/var/tmp/aerial-ibvs-compose-test}/debootstrap-debs
mirror=${IBVS_DEBIAN_MIRROR:-http://deb.debian.org/debian}
mkdir -p "$cache"
root=$(mktemp -d /var/tmp/aerial-ibvs-standin.XXXXXX)
trap 'rm -rf "$root"' EXIT
t0=$(date +%s)
echo "standin: debootstrap bookworm into $root (debs cached in $cache)"
debootstrap --variant=minbase --cache-dir="$cache" \
  --include=python3,python3-pip,python3-venv,ca-certificates bookworm "$root" "$mirror" >"$root.log" 2>&1 \
  || { tail -30 "$root.log"; rm -f "$root.log"; exit 1; }
rm -f "$root.log"
# The python image's conventions the Dockerfile relies on: `python` on PATH, pip may install into
# the system Python (PEP 668's marker removed: the image is the environment).
rm -f "$root/usr/lib/python3.11/EXTERNALLY-MANAGED"
ln -sf python3 "$root/usr/bin/python"
# The host's certificate bundle: the registries (Debian, PyPI) are reached through this machine's
# chain, which may hold a certificate authority of its own.
if [ -f /etc/ssl/certs/ca-certificates.crt ]; then
  cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
fi
# No apt lists or caches in the image (the Dockerfile runs apt-get update itself).
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/archives/*.deb
tar -C "$root" -c . | docker import \
  -c 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  -c 'ENV LANG=C.UTF-8' \
  -c 'CMD ["python3"]' \
  -m "aerial-ibvs stand-in for python:3.11-slim-bookworm (debootstrap bookworm minbase)" \
  - "$image" >/dev/null
echo "standin: $image imported in $(( $(date +%s) - t0 )) s ($(docker image inspect -f '{{.Size}}' "$image" | awk '{printf "%.0f MB", $1/1e6}'))"
