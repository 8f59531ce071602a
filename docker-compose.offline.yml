# The stack without a registry and without PyTorch's index: add this file to docker-compose.yml.
#
#   deploy/offline/prepare.sh      # base image (debootstrap), deploy/wheels/, Prometheus .deb
#   docker compose -f docker-compose.yml -f docker-compose.offline.yml up -d --build --scale ray-worker=2
#
# - The a2cper image builds FROM the local base image (A2CPER_BASE_IMAGE, default
#   a2cper-base:bookworm, made by deploy/offline/base-image.sh) and installs every wheel from
#   deploy/wheels/ (pip install --no-index --find-links).
# - Prometheus is built from Debian's prometheus package (deploy/prometheus/Dockerfile) instead of
#   being pulled; its healthcheck uses python3 (the base image has no wget).
# - Grafana has no Debian package, so it cannot be built here: it only starts with
#   `--profile grafana`, where its image can be pulled.
# Valid for docker-compose 1.29 and compose v2.

services:
  ray-head:
    build: &offline-build
      context: .
      dockerfile: deploy/Dockerfile
      args:
        BASE_IMAGE: ${A2CPER_BASE_IMAGE:-a2cper-base:bookworm}
        WHEELHOUSE: "1"

  ray-worker:
    build: *offline-build

  trainer:
    build: *offline-build

  prometheus:
    image: ${PROMETHEUS_IMAGE:-a2cper-prometheus:debian}
    build:
      context: .
      dockerfile: deploy/prometheus/Dockerfile
      args:
        BASE_IMAGE: ${A2CPER_BASE_IMAGE:-a2cper-base:bookworm}
    healthcheck:
      test:
        - CMD
        - python3
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9090/-/healthy', timeout=4).read()"

  grafana:
    profiles: ["grafana"]
