#!/usr/bin/env bash
# Issue 28: does the VAE's KL weight decide its samples' coverage? Two more quick VAEs (300 steps, the
# paper_setting world's train scenes 0-6, val 7-8) at kl_weight 0.001 and 0.1 beside D's own (0.01,
# the PyTorch port's), each through coverage.py on the validation scenes 7-8 (clean depth).
#
#   experiments/g6d-recipe/kl_weight.sh D OUT     # D: a finished paper_setting demo; resumable
set -euo pipefail
D=${1:?usage: kl_weight.sh DEMO_OUT OUT}; OUT=${2:?usage: kl_weight.sh DEMO_OUT OUT}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
for kl in 0.001 0.1; do
  wd="$OUT/vae_kl$kl"
  [ -f "$wd/weights.npz" ] || $PY -m gsj.cli g6d-train --config configs/graspnet6dof_train.py:quick --workdir "$wd" \
      --config.network=vae --config.data.data_root="$D/world" "--config.data.train_scenes=(0, 1, 2, 3, 4, 5, 6)" \
      "--config.data.val_scenes=(7, 8)" --config.loss.kl_weight=$kl --config.progress=false
done
for vae in "$D/g6d_vae" "$OUT/vae_kl0.001" "$OUT/vae_kl0.1"; do
  echo "== $vae"
  $PY experiments/g6d-recipe/coverage.py --data-root "$D/world" --vae "$vae" --evaluator "$D/g6d_evaluator" \
      --scenes 7 8 --samples 32 200 --label-positives 16 100
done
