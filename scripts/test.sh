#!/usr/bin/env bash
# Sets up (libtorch, ROM) and runs every test of the workspace. Idempotent.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
scripts/setup.sh --no-build
cargo test --workspace --locked "$@"
