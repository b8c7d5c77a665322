#!/usr/bin/env bash
# bail's DDPG collection beside the code that made the BAIL paper's batches (docs/results/ddpg_reference):
# HalfCheetah-v5 and Walker2d-v5, σ 0.5, 300 000 steps, seeds 0 and 1, each run pinned to one core.
#
#   bash experiments/ddpg_reference.sh REFERENCE_CODE TORCH_PYTHON OUT
#
# REFERENCE_CODE: a folder with lanyavik/BAIL 22ca5e6's spinup/spinup/algos/BAIL/{DDPG_col.py,utils.py}
#   (fetch the repository, then: git show 22ca5e6:spinup/spinup/algos/BAIL/DDPG_col.py > DIR/DDPG_col.py, ...)
# TORCH_PYTHON: the python of a virtual environment with torch==2.13.0 and this checkout (pip install -e .)
# Cost, measured on the project's 2-core AMD EPYC with both cores busy: a bail collection of 300 000 steps
# about 12 min of one core, the authors' code about 43 min (its PyTorch updates are one call per minibatch).
set -euo pipefail
code=$1; torch_python=$2; out=$3
root="$(cd "$(dirname "$0")/.." && pwd)"
mkdir -p "$out"
for env in HalfCheetah-v5 Walker2d-v5; do
  for seed in 0 1; do
    [ -f "$out/bail-$env-s$seed.h5" ] || bail collect --agent ddpg --env "$env" --noise 0.5 --steps 300000 \
      --seed "$seed" --out "$out/bail-$env-s$seed.h5" --quiet --resume
    [ -f "$out/reference-$env-s$seed.json" ] || "$torch_python" "$root/bench/reference_ddpg.py" --code "$code" \
      --env "$env" --seed "$seed" --steps 300000 --noise 0.5 --out "$out/reference-$env-s$seed.json"
  done
done
python "$root/experiments/ddpg_reference.py" "$out"
