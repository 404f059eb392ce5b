#!/usr/bin/env bash
# Makes a Debian base image without a registry: debootstrap a minimal Debian
# (from Debian's package mirror) into a folder and `docker import` it.
#
#   deploy/base-image.sh                 # caadrl-base:bookworm
#   deploy/base-image.sh NAME:TAG SUITE  # another name or Debian release
#
# The Dockerfile takes it as its runtime base where no registry answers:
#   docker build --build-arg RUNTIME_IMAGE=caadrl-base:bookworm ...
# Needs root, debootstrap (apt-get install debootstrap) and a running dockerd.
# The suite should be the host's Debian release when the image packs binaries
# built on the host (deploy/container-test.sh does): they link its glibc.
set -euo pipefail
image=${1:-caadrl-base:bookworm}
suite=${2:-bookworm}
mirror=${DEBIAN_MIRROR:-http://deb.debian.org/debian}
command -v debootstrap >/dev/null || { echo "base-image.sh: debootstrap is missing: apt-get install -y debootstrap" >&2; exit 2; }
docker info >/dev/null 2>&1 || { echo "base-image.sh: no docker daemon answers (start dockerd as root)" >&2; exit 2; }
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
echo "base-image.sh: debootstrap $suite (minbase) from $mirror"
debootstrap --variant=minbase "$suite" "$root" "$mirror" > "$root.log" 2>&1 || {
  tail -20 "$root.log" >&2; rm -f "$root.log"; echo "base-image.sh: debootstrap failed" >&2; exit 1; }
rm -f "$root.log"
# Package lists and caches are not needed at run time.
rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
tar -C "$root" -c . | docker import - "$image" >/dev/null
echo "base-image.sh: made $image ($(docker image inspect -f '{{.Size}}' "$image" | awk '{printf "%.0f MB", $1/1e6}'))"
