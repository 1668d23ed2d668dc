#!/usr/bin/env bash
# One prepared script for a machine with an NVIDIA GPU and this checkout installed (pip install -e .):
#   bash benchmarks/gpu.sh            # full sizes (supervisor `paper` preset, ZF at 400x400)
#   bash benchmarks/gpu.sh --smoke    # tiny sizes, to check the script on a CPU
# Prints one table and a JSON line; record the figures with the card's name in RESULTS.md. At full
# sizes it then times the two estimators' training steps at the papers' sizes (cgn_paper, 6-DOF
# GraspNet's paper VAE and evaluator: what a scale run of issues 27 / 28 costs on that card), one
# JSON line each.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo "no nvidia-smi"
"$PY" -c "import jax, flax, optax, ml_collections; print('jax', jax.__version__, 'flax', flax.__version__, jax.devices())"
"$PY" benchmarks/gpu_bench.py "$@"
if [[ " $* " != *" --smoke "* ]]; then
  "$PY" benchmarks/cgn_train.py --presets quick --paper --steps 5
  "$PY" benchmarks/g6d_train.py --presets quick --paper --steps 5
fi
