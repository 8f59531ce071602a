#!/usr/bin/env bash
# A Debian bookworm base image for the offline build, made without a registry:
#   debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates bookworm ROOTFS
#   tar -C ROOTFS -c . | docker import - IMAGE
# Usage: deploy/offline/base-image.sh [IMAGE]      (default a2cper-base:bookworm)
# The root filesystem's tarball is cached in $A2CPER_BASE_CACHE (default /var/cache/a2cper-docker),
# under a key made of everything that decides its contents (suite, variant, packages, mirror); a
# missing or unreadable cache only means debootstrap runs again. Needs root and debootstrap.
set -euo pipefail

IMAGE="${1:-a2cper-base:bookworm}"
SUITE=bookworm
VARIANT=minbase
INCLUDE=python3,python3-venv,ca-certificates
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
CACHE="${A2CPER_BASE_CACHE:-/var/cache/a2cper-docker}"
KEY=$(printf '%s\n' "v1" "$SUITE" "$VARIANT" "$INCLUDE" "$MIRROR" "$(dpkg --print-architecture)" | sha256sum | cut -c1-16)
TARBALL="$CACHE/base-$SUITE-$KEY.tar"

if [ -s "$TARBALL" ] && docker import - "$IMAGE" < "$TARBALL" >/dev/null 2>&1; then
  echo "base image $IMAGE from the cache ($TARBALL)"
  exit 0
fi

ROOTFS=$(mktemp -d /tmp/a2cper-rootfs.XXXXXX)
trap 'rm -rf "$ROOTFS" "$TARBALL.tmp.$$"' EXIT
debootstrap --variant="$VARIANT" --include="$INCLUDE" "$SUITE" "$ROOTFS" "$MIRROR" >"$ROOTFS.log" 2>&1 \
  || { tail -n 20 "$ROOTFS.log"; rm -f "$ROOTFS.log"; exit 1; }
rm -f "$ROOTFS.log"
# Downloaded .debs and apt's lists are of no use in the image.
rm -rf "$ROOTFS"/var/cache/apt/archives/*.deb "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/log/*.log

if mkdir -p "$CACHE" 2>/dev/null && tar -C "$ROOTFS" --numeric-owner -cf "$TARBALL.tmp.$$" . 2>/dev/null; then
  mv "$TARBALL.tmp.$$" "$TARBALL"
  docker import - "$IMAGE" < "$TARBALL" >/dev/null
else
  tar -C "$ROOTFS" --numeric-owner -c . | docker import - "$IMAGE" >/dev/null
fi
echo "base image $IMAGE built with debootstrap ($SUITE, $VARIANT, $INCLUDE)"
