# The warpzone image: one binary, every component (`warpzone replay-server|learner|actor|eval`).
#
# Multi-stage: libtorch is laid out from the PyPI wheels, the workspace is compiled against it,
# and the runtime stage carries only the binary and the shared libraries it loads.
#
#   docker build -f deploy/Dockerfile -t warpzone .                      # with a registry
#   deploy/base/make-images.sh && docker build -f deploy/Dockerfile \
#     --build-arg BASE_IMAGE=warpzone-base:bookworm \
#     --build-arg BUILDER_IMAGE=warpzone-builder:bookworm -t warpzone .  # without one
#
# TORCH_FLAVOUR=cpu (default) gives a CPU-only image of about 0.7 GB; TORCH_FLAVOUR=cuda adds
# libtorch_cuda and the CUDA wheels (about 4 GB more) for a learner on an NVIDIA GPU.
# The ROM is not in the image: mount it and point WARPZONE_ROM at it (see docker-compose.yml).

ARG BASE_IMAGE=debian:bookworm-slim
ARG BUILDER_IMAGE=rust:1.95-bookworm

FROM ${BUILDER_IMAGE} AS libtorch
ARG TORCH_FLAVOUR=cpu
COPY deploy/fetch_libtorch.py /tmp/fetch_libtorch.py
RUN python3 /tmp/fetch_libtorch.py --flavour "${TORCH_FLAVOUR}" --out /opt/libtorch

FROM ${BUILDER_IMAGE} AS build
COPY --from=libtorch /opt/libtorch /opt/libtorch
ENV LIBTORCH=/opt/libtorch \
    LD_LIBRARY_PATH=/opt/libtorch/lib \
    CARGO_TERM_PROGRESS_WHEN=never
WORKDIR /src
COPY . .
# The Cargo profile: release for images you run; the compose test builds with image-test
# (Cargo.toml), which compiles in far less time and plays the same.
ARG CARGO_PROFILE=release
# LIBTORCH from the environment wins over the .libtorch default in .cargo/config.toml.
RUN case "${CARGO_PROFILE}" in dev|test) echo "CARGO_PROFILE=${CARGO_PROFILE}: use release or a custom profile" >&2; exit 1;; esac \
 && cargo build --profile "${CARGO_PROFILE}" --locked -p warpzone \
 && strip "target/${CARGO_PROFILE}/warpzone" \
 && install -m 0755 "target/${CARGO_PROFILE}/warpzone" /usr/local/bin/warpzone \
 && rm -rf target

# TensorBoard for the compose profile `tensorboard` (`--target tensorboard`).
FROM ${BUILDER_IMAGE} AS tensorboard
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3-venv \
 && rm -rf /var/lib/apt/lists/* \
 && python3 -m venv /opt/tensorboard \
 && /opt/tensorboard/bin/pip install --no-cache-dir "tensorboard==2.20.0"
ENTRYPOINT ["/opt/tensorboard/bin/tensorboard"]

FROM ${BASE_IMAGE} AS runtime
# Headers stay behind; the binary's rpath and LD_LIBRARY_PATH (for libtorch's own
# dependencies, which carry no rpath) both point here.
COPY --from=libtorch /opt/libtorch/lib /opt/libtorch/lib
COPY --from=libtorch /opt/libtorch/version.py /opt/libtorch/version.py
COPY --from=build /usr/local/bin/warpzone /usr/local/bin/warpzone
ENV LD_LIBRARY_PATH=/opt/libtorch/lib \
    WARPZONE_ROM=/assets/super-mario-bros.nes \
    RUST_LOG=info
# /secrets is where `warpzone certs` writes into a fresh volume, which takes this owner.
RUN mkdir -p /data /runs /assets /secrets \
 && groupadd -g 10001 warpzone && useradd -u 10001 -g warpzone -d /data -s /usr/sbin/nologin warpzone \
 && chown warpzone:warpzone /data /runs /secrets \
 && warpzone --version
USER warpzone
WORKDIR /data
ENTRYPOINT ["warpzone"]
CMD ["--help"]
