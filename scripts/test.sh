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
cargo test --workspace --locked "$@"
