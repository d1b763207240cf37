#!/usr/bin/env bash
# Captures `warpzone train`'s progress line as a person sees it: the smoke preset in a tmux
# window of 80 and of 120 columns, the pane's text written to docs/screens/. Needs tmux.
#   scripts/docs/capture_train.sh [path/to/warpzone]   (default target/release/warpzone)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
bin=$(realpath "${1:-target/release/warpzone}")
command -v tmux >/dev/null || { echo "capture: tmux is missing (apt-get install tmux)" >&2; exit 1; }
out=docs/screens
mkdir -p "$out"
runs=$(mktemp -d)
trap 'rm -rf "$runs"; tmux kill-server 2>/dev/null || true' EXIT
for cols in 80 120; do
  session="wz$cols"
  tmux new-session -d -s "$session" -x "$cols" -y 12
  tmux send-keys -t "$session" "$bin train --preset smoke --set run.dir=$runs --set run.name=c$cols --set run.max_agent_steps=50000 --minutes 2; tmux wait-for -S done-$cols" Enter
  # The line is redrawn every 2 s: take the pane while the run is in its middle.
  for _ in $(seq 60); do
    if tmux capture-pane -p -t "$session" | grep -q "steps/s"; then break; fi
    sleep 1
  done
  sleep 10
  tmux capture-pane -p -t "$session" > "$out/train-$cols-columns.txt"
  tmux wait-for "done-$cols"
  tmux capture-pane -p -t "$session" > "$out/train-$cols-columns-end.txt"
  tmux kill-session -t "$session"
  echo "capture: $out/train-$cols-columns.txt"
done
