#!/usr/bin/env bash
# The GPU figures of docs/performance.md in one run of at most 5 minutes: the device, bench/seeds.py's
# table and bench/run.py's figures (without the PyTorch reference). On a machine whose Python has JAX
# with CUDA, optax, h5py, safetensors, scipy, matplotlib and tqdm but not Gymnasium or MuJoCo, carry
# their wheels in .whl/ (downloaded where pip reaches PyPI, for that machine's Python, e.g. 3.12):
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#     --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 -d .whl \
#     gymnasium farama-notifications mujoco glfw
#   bash bench/device.sh            # from the repository root; SMOKE=1: tiny sizes (tests/test_bench.py)
set -euo pipefail
cd "$(dirname "$0")/.."
site=${TMPDIR:-/tmp}/bail-site
if compgen -G ".whl/*.whl" > /dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target "$site" .whl/*.whl
  export PYTHONPATH="$site:$PWD/src"
else
  export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
fi
export PYTHONUNBUFFERED=1
if command -v nvidia-smi > /dev/null; then
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
fi
if [ "${SMOKE:-0}" = 1 ]; then
  seeds=(--updates 20 --sizes 1 2 --algos bc iql); run=(--smoke)
else
  seeds=(--updates 2000); run=(--pipeline-updates 20000)
fi
timeout 150 python3 bench/seeds.py "${seeds[@]}"
timeout 140 python3 bench/run.py --skip-torch "${run[@]}"
