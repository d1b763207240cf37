#!/usr/bin/env bash
# Issue 13's GPU check in one command: trains a pixel preset on one machine with a CUDA GPU
# (the learner on the GPU, an actor process on every core but two, the evaluator), plays the
# version the run's selection chose on 20 fresh episodes at epsilon 0.05, and prints that
# report with the run's whole-system rates (env frames/s of the fleet, learner updates/s).
#
# Made for the lent device machines, which have a GPU and a Python torch but no cargo and no
# network: build here (scripts/setup.sh), then run this there with the binary and the ROM
# carried (`target/release/warpzone`, `.assets`). libtorch is the machine's own torch: its
# lib folder goes on LD_LIBRARY_PATH, so the binary must be built against the same torch
# version (setup.sh pins it). Training, selection and evaluation take MINUTES + about one.
#
#   scripts/gpu/check.sh [PRESET] [MINUTES]        defaults: ppo-1-1, 8
#
# WARPZONE_DEVICE=cpu runs the same steps without a GPU (to try the script itself);
# RUN_DIR (default runs/gpu) holds the run; when OUT is set (the device machine sets it),
# the report, the summary, the resolved config and the logs are copied there.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

preset=${1:-ppo-1-1}
minutes=${2:-8}
device=${WARPZONE_DEVICE:-cuda}
bin=${WARPZONE_BIN:-target/release/warpzone}
runs=${RUN_DIR:-runs/gpu}
name="$preset-$(date -u +%Y%m%dT%H%M%SZ)"
run="$runs/$name"

step() { echo "gpu-check: $*" >&2; }

[ -x "$bin" ] || { step "$bin is missing: build it with scripts/setup.sh (or set WARPZONE_BIN)"; exit 2; }
py=python3
[ -x .venv/bin/python ] && py=.venv/bin/python

step "libtorch from the machine's torch"
torch_lib=$("$py" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))') || {
  step "no Python torch here: install torch (the version scripts/setup.sh pins) or run scripts/setup.sh"
  exit 2
}
export LD_LIBRARY_PATH="$torch_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"

if [ "$device" = cuda ]; then
  step "confirming CUDA before anything else"
  "$py" -c 'import torch, sys
if not torch.cuda.is_available():
    sys.exit("gpu-check: torch sees no CUDA device; run where one is, or WARPZONE_DEVICE=cpu")
print("gpu-check: torch", torch.__version__, "on", torch.cuda.get_device_name(0))'
fi
# doctor names what is missing (ROM, libtorch, CUDA); Docker is not needed here.
"$bin" doctor || true
step "$(nproc) cores; training $preset for $minutes minutes on $device into $run"

"$bin" train --preset "$preset" --minutes "$minutes" \
  --set "learner.device=$device" --set "run.dir=$runs" --set "run.name=$name" --set run.seed=1

step "20 fresh episodes at epsilon 0.05 of the chosen version"
"$bin" eval --config "$run/config.toml" --checkpoint "$run/eval/selected.safetensors" \
  --set eval.baseline.kind=none --episodes 20 --epsilon 0.05 --out "$run/final-eval"

"$py" - "$run" <<'EOF'
import json, os, sys

run = sys.argv[1]
summary = json.load(open(os.path.join(run, "summary.json")))
report = json.load(open(os.path.join(run, "final-eval", "report.json")))
flags, games, x = report["flags"], report["episodes"], report["max_x"]
print(f"run {run}: ended by {summary['ended']} after {summary['elapsed_s']:.0f} s")
print(f"  agent steps {summary['agent_steps']:,}  env frames {summary['env_frames']:,}")
print(f"  whole system: {summary['env_frames_per_s']:,.0f} env frames/s, "
      f"{summary.get('learner_updates_per_s') or 0:,.1f} learner updates/s "
      f"({summary.get('learner_updates') or 0:,.0f} updates)")
print(f"  training episodes {summary['episodes']:,}, {summary['flags']:,} reached the flag")
print(f"  evaluation (20 fresh episodes, epsilon 0.05): flags {flags}/{games} "
      f"({100 * flags / games:.0f}%), max x {x['mean']:,.0f} +- {x['std']:,.0f}")
EOF

if [ -n "${OUT:-}" ]; then
  mkdir -p "$OUT/$name"
  cp -r "$run/summary.json" "$run/config.toml" "$run/train.log" "$run/final-eval" "$run/logs" "$OUT/$name/" 2>/dev/null || true
  [ -f "$run/eval/selection.json" ] && cp "$run/eval/selection.json" "$OUT/$name/"
  step "copied the report, summary, config and logs to $OUT/$name"
fi
