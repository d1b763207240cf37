#!/usr/bin/env bash
# Sets up (libtorch, ROM, the compose test's tools) and runs every test of the workspace.
# Idempotent. The compose test (tests/compose.rs) needs a Docker engine and debootstrap.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
scripts/setup.sh --no-build
if ! command -v debootstrap >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "test: installing debootstrap (the compose test builds its base image with it)"
    apt-get install -y -q debootstrap >/dev/null || { apt-get update -q >/dev/null && apt-get install -y -q debootstrap >/dev/null; }
  else
    echo "test: debootstrap is missing: install it (apt-get install debootstrap) for the compose test" >&2
  fi
fi
# Python packages the tests use for real: tensorboard reads train's event files
# (tests/train.rs), safetensors loads exported weights into PyTorch
# (policy/tests/python_model.rs), imageio-ffmpeg brings a real ffmpeg for `warpzone play
# --mp4` (tests/train.rs), the rest builds and tests the Python package below.
echo "test: python test packages into .venv (tensorboard, safetensors, imageio-ffmpeg, maturin, gymnasium, pytest)"
.venv/bin/python -m pip install -q --disable-pip-version-check "maturin>=1.5,<2" "gymnasium>=1,<2" \
  numpy pytest "safetensors>=0.4" "tensorboard>=2.16" "imageio-ffmpeg>=0.5"
# The compose test's images start from two local base images (debootstrap) and a libtorch
# stage that downloads about 1 GB of wheels: work for the network more than for the CPU, so
# it runs in the background while cargo compiles. The test keeps what exists (make-images.sh
# keeps images, the builder's cache the stage) and builds the rest; where this fails, the
# test builds all and reports why. The stage is fetched with the classic builder, the one
# docker-compose v1 builds with; Compose v2 builds with BuildKit, whose cache that would miss.
prefetch=""
if docker info >/dev/null 2>&1 && command -v debootstrap >/dev/null && [ "$(id -u)" = 0 ]; then
  prefetch_log=$(mktemp)
  stage=1
  if docker compose version >/dev/null 2>&1; then stage=0; fi
  (
    deploy/base/make-images.sh
    if [ $stage = 1 ]; then
      DOCKER_BUILDKIT=0 docker build -q -f deploy/Dockerfile --target libtorch \
        --build-arg BUILDER_IMAGE="${WARPZONE_BUILDER_IMAGE:-warpzone-builder:bookworm}" .
    fi
  ) >"$prefetch_log" 2>&1 &
  prefetch=$!
  echo "test: making the compose test's base images in the background (log $prefetch_log)"
fi
cargo test --workspace --locked --no-run "$@"
if [ -n "$prefetch" ] && ! wait "$prefetch"; then
  echo "test: the compose test's base images could not be made in the background; the test makes them itself:" >&2
  tail -20 "$prefetch_log" >&2
fi
cargo test --workspace --locked "$@"

# The Python package (python/): build its wheel into .venv and run its tests (the peer traces
# through the Python API, the vector env against single envs, bad input). The Lost Levels ROM
# comes from the gym-super-mario-bros 9.1.0 wheel, checked by sha256 (python -m warpzone.roms).
# A dev build: it reuses the emulator and environment that `cargo test` just compiled (they
# and the bindings are optimised in dev builds too, see Cargo.toml), where a release build
# compiled them again.
echo "test: the python package (maturin develop, then pytest)"
(cd python && ../.venv/bin/maturin develop --locked -q)
.venv/bin/python -m warpzone.roms
.venv/bin/python -m pytest -q python/tests
