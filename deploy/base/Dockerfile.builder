# The build stage's image where no registry is reachable: the debootstrap base plus what the
# workspace needs to compile (a C/C++ toolchain for torch-sys, python3 for fetching libtorch)
# and a Rust toolchain copied from the host by make-images.sh.
ARG BASE_IMAGE=warpzone-base:bookworm
FROM ${BASE_IMAGE}
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc g++ libc6-dev make pkg-config python3 ca-certificates binutils \
 && rm -rf /var/lib/apt/lists/*
COPY host-ca.crt /tmp/host-ca.crt
RUN if [ -s /tmp/host-ca.crt ]; then cat /tmp/host-ca.crt >> /etc/ssl/certs/ca-certificates.crt; fi; rm /tmp/host-ca.crt
COPY rust/ /usr/local/rust/
ENV PATH=/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    CARGO_HOME=/usr/local/cargo
RUN cargo --version && rustc --version
