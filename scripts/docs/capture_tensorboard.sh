#!/usr/bin/env bash
# Screenshots TensorBoard's scalars page of a short `warpzone train --preset smoke` run in
# headless Chromium, as docs/screens/tensorboard-scalars.png. Needs chromium (Debian:
# apt-get install chromium) and tensorboard in .venv (scripts/test.sh installs it).
#   scripts/docs/capture_tensorboard.sh [path/to/warpzone]   (default target/release/warpzone)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
bin=$(realpath "${1:-target/release/warpzone}")
command -v chromium >/dev/null || { echo "capture: chromium is missing (apt-get install chromium)" >&2; exit 1; }
runs=$(mktemp -d)
port=6123
trap 'kill $tb 2>/dev/null || true; rm -rf "$runs"' EXIT
"$bin" train --preset smoke --set run.dir="$runs" --set run.name=smoke \
  --set run.max_agent_steps=40000 --minutes 3
.venv/bin/tensorboard --logdir "$runs" --port "$port" >/dev/null 2>&1 &
tb=$!
for _ in $(seq 60); do curl -sf "http://localhost:$port" >/dev/null && break; sleep 1; done
# The legacy scalars dashboard renders under virtual time; the time-series one does not.
chromium --headless --no-sandbox --enable-unsafe-swiftshader --hide-scrollbars \
  --window-size=1400,1100 --run-all-compositor-stages-before-draw --virtual-time-budget=90000 \
  --screenshot=docs/screens/tensorboard-scalars.png \
  "http://localhost:$port/?darkMode=false#scalars&tagFilter=charts%2F"
echo "capture: docs/screens/tensorboard-scalars.png"
