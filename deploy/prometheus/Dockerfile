# Prometheus for the compose profile `monitoring`: Debian's package on the same base as the
# warpzone image, so a machine without a registry builds it like the others
# (deploy/base/make-images.sh, then WARPZONE_BASE_IMAGE=warpzone-base:bookworm).
#
#   docker build -f deploy/prometheus/Dockerfile -t warpzone-prometheus deploy/prometheus

ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BASE_IMAGE}
# The package's post-install makes the prometheus user; without an init system it starts
# nothing, which is what a container wants.
RUN apt-get update \
 && apt-get install -y --no-install-recommends prometheus \
 && rm -rf /var/lib/apt/lists/* \
 && mkdir -p /prometheus && chown prometheus:prometheus /prometheus
COPY prometheus.yml /etc/prometheus/prometheus.yml
RUN promtool check config /etc/prometheus/prometheus.yml
USER prometheus
EXPOSE 9090
ENTRYPOINT ["/usr/bin/prometheus"]
CMD ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus", \
     "--storage.tsdb.retention.time=15d", "--web.listen-address=0.0.0.0:9090"]
