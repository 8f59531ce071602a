# Prometheus from Debian's `prometheus` package, for where prom/prometheus cannot be pulled
# (docker-compose.offline.yml). deploy/prometheus/prometheus.deb comes from
# `apt-get download prometheus` (deploy/offline/prepare.sh). Only the server and its web assets
# are unpacked (dpkg-deb -x): none of the package's scripts run and none of its dependencies
# (adduser, the UI's JavaScript libraries) are needed for the server and its HTTP API.
ARG BASE_IMAGE=debian:bookworm-slim

FROM ${BASE_IMAGE} AS unpack
COPY deploy/prometheus/prometheus.deb /tmp/prometheus.deb
RUN dpkg-deb -x /tmp/prometheus.deb /tmp/p

FROM ${BASE_IMAGE}
COPY --from=unpack /tmp/p/usr/bin/prometheus /usr/local/bin/prometheus
COPY --from=unpack /tmp/p/usr/share/prometheus /usr/share/prometheus
# nobody, as in prom/prometheus; compose mounts a named volume on /prometheus, seeded with this owner.
RUN mkdir -p /prometheus /etc/prometheus && chown 65534:65534 /prometheus
USER 65534
WORKDIR /prometheus
EXPOSE 9090
ENTRYPOINT ["/usr/local/bin/prometheus"]
CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus"]
