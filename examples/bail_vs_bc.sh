#!/usr/bin/env bash
# BAIL vs plain BC on the shipped Hopper-v5 batch: default settings (100 000 updates, evaluation
# every 5 000 with 10 episodes), seeds 0-2, two runs at a time (one per core), then a summary.
set -euo pipefail
out=${1:-runs/bail-vs-bc}
for seed in 0 1 2; do
  taskset -c 0 bail train --algo bail --seed "$seed" --out "$out/bail-s$seed" --quiet > "$out-bail-s$seed.log" 2>&1 &
  taskset -c 1 bail train --algo bc --seed "$seed" --out "$out/bc-s$seed" --quiet > "$out-bc-s$seed.log" 2>&1 &
  wait
done
python "$(dirname "$0")/summarize_runs.py" "$out"
