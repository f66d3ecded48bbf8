#!/usr/bin/env bash
# A stand-in for python:3.11-slim-bookworm where no container registry can be reached (the
# project's CI machines): Debian bookworm's own Python 3.11, made with debootstrap, as root.
#   deploy/standin_base.sh IMAGE [CACHE_DIR]
# Users pull the real image; this only lets `make compose-test` build the project's Dockerfile
# (docs/docker.md). CACHE_DIR keeps the downloaded .debs and the finished tree as a tar (named
# by this script's checksum): debootstrap takes 1 min on an idle 2-core machine and up to 9 on a
# loaded one, an import of the tar seconds, so an engine whose images were wiped is quick again.
set -euo pipefail
image=${1:?usage: standin_base.sh IMAGE [CACHE_DIR]}
cache=${2:-/var/tmp/aerial-ibvs-compose-test}
mirror=${IBVS_DEBIAN_MIRROR:-http://deb.debian.org/debian}
tarball=$cache/standin-$(sha256sum "$0" | cut -c1-12).tar
mkdir -p "$cache/debootstrap-debs"
t0=$(date +%s)

import_tar() {
  docker import \
    -c 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    -c 'ENV LANG=C.UTF-8' \
    -c 'CMD ["python3"]' \
    -m "aerial-ibvs stand-in for python:3.11-slim-bookworm (debootstrap bookworm minbase)" \
    "$tarball" "$image" >/dev/null
  echo "standin: $image imported from $tarball in $(( $(date +%s) - t0 )) s" \
       "($(docker image inspect -f '{{.Size}}' "$image" | awk '{printf "%.0f MB", $1/1e6}'))"
}
if [ -f "$tarball" ]; then
  import_tar
  exit 0
fi

root=$(mktemp -d /var/tmp/aerial-ibvs-standin.XXXXXX)
trap 'rm -rf "$root" "$tarball.part"' EXIT
echo "standin: debootstrap bookworm into $root (debs cached in $cache/debootstrap-debs)"
debootstrap --variant=minbase --cache-dir="$cache/debootstrap-debs" \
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
tar -C "$root" -cf "$tarball.part" .
mv "$tarball.part" "$tarball"
rm -f "$cache"/standin-*.tar.part
for old in "$cache"/standin-*.tar; do [ "$old" = "$tarball" ] || rm -f "$old"; done  # older recipes
import_tar
