#!/usr/bin/env bash
# Everything docker-compose.offline.yml needs, made without a container registry:
#   1. the base image (debootstrap; deploy/offline/base-image.sh), cached by its contents
#   2. deploy/wheels/: every wheel of the image (pip download; deploy/offline/wheelhouse.sh)
#   3. deploy/prometheus/prometheus.deb: Debian's prometheus package (apt-get download)
# Needs root (debootstrap), debootstrap, docker, apt and a pip index for the host's Python 3.11.
set -euo pipefail
cd "$(dirname "$0")/../.."
BASE="${A2CPER_BASE_IMAGE:-a2cper-base:bookworm}"
if docker image inspect "$BASE" >/dev/null 2>&1; then echo "base image $BASE is there"; else deploy/offline/base-image.sh "$BASE"; fi
# (again when the requirements changed: a wheel the image now needs would be missing)
if [ -z "$(ls deploy/wheels/torch-*.whl 2>/dev/null)" ] \
   || [ "$(python3 deploy/deps.py --extras "${EXTRAS-tune}")" != "$(cat deploy/wheels/requirements.txt 2>/dev/null)" ]; then
  deploy/offline/wheelhouse.sh
fi
if [ ! -s deploy/prometheus/prometheus.deb ]; then
  tmp=$(mktemp -d)
  (cd "$tmp" && apt-get download -q prometheus 2>/dev/null)
  mv "$tmp"/prometheus_*.deb deploy/prometheus/prometheus.deb
  rmdir "$tmp"
fi
echo "offline build ready: docker compose -f docker-compose.yml -f docker-compose.offline.yml build"
