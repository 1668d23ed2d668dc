#!/usr/bin/env bash
# Issue 28: does the VAE's coverage grow with training steps (the scale argument)? One quick VAE on
# a world's training scenes (gsj prep's split rule), resumed in segments to each of STEPS (max_steps
# is a resumable key: the segments are the uninterrupted run), its export copied to OUT/vae_at/S and
# scored by coverage.py on validation scenes VAL (clean depth); a quick evaluator (300 steps) only
# because the estimator loads one (coverage.py scores the VAE's samples by the ground truth).
#
#   experiments/g6d-recipe/vae_steps.sh W OUT "300 1000 2000" "127 128 129 130"     # resumable
# VAE_SETS: extra g6d-train flags for the VAE only, e.g. VAE_SETS="--config.model.scale=0.5
# --config.model.fc=512" (a wider VAE; the evaluator stays quick's).
set -euo pipefail
W=${1:?usage: vae_steps.sh WORLD OUT STEPS VAL_SCENES}; OUT=${2:?}; STEPS=${3:?}; VAL=${4:?}
PY=${PY:-.venv/bin/python}
mkdir -p "$OUT"
train() {  # network workdir steps [extra flags]
  $PY -m gsj.cli g6d-train --config configs/graspnet6dof_train.py:quick --workdir "$2" --config.network="$1" \
      --config.data.data_root="$W" --config.max_steps="$3" --config.progress=false "${@:4}"
}
[ -f "$OUT/evaluator/weights.npz" ] || train evaluator "$OUT/evaluator" 300 > "$OUT/evaluator.log" 2>&1
for s in $STEPS; do
  at="$OUT/vae_at/$s"
  if [ ! -f "$at/weights.npz" ]; then
    # shellcheck disable=SC2086  # VAE_SETS is a list of flags
    train vae "$OUT/vae" "$s" ${VAE_SETS:-} >> "$OUT/vae.log" 2>&1
    mkdir -p "$at.tmp" && cp "$OUT/vae/g6d.json" "$OUT/vae/weights.npz" "$at.tmp/" && mv "$at.tmp" "$at"
  fi
  [ -f "$at/coverage.json" ] || { $PY experiments/g6d-recipe/coverage.py --data-root "$W" --vae "$at" \
      --evaluator "$OUT/evaluator" --scenes $VAL --samples 32 200 --label-positives 16 100 > "$at/coverage.log" 2>&1 \
      && tail -1 "$at/coverage.log" > "$at/coverage.json"; }
  echo "== step $s"; grep '^| vae' "$at/coverage.log"
done
