#!/usr/bin/env bash
# After `gsj demo --config configs/demo.py:paper_setting --out D`: training seeds 1 and 2 of every
# pair's supervisor, the one-branch supervisors (points only: seeds 0-2; depth only: seed 0), their
# comparison at the fused supervisor's kept count (seed 0), then collect.py's tables and figure. Resumable: every finished step is skipped.
#
#   experiments/paper-setting/run.sh D S [OUT]      # S: a scratch directory for the extra runs
#   ABLATE=cgn experiments/paper-setting/run.sh D S # the one-branch runs for these estimators only
set -euo pipefail
D=${1:?usage: run.sh DEMO_OUT SCRATCH [OUT]}; S=${2:?usage: run.sh DEMO_OUT SCRATCH [OUT]}
OUT=${3:-experiments/paper-setting}
PY=${PY:-.venv/bin/python}
SEEDS=experiments/supervisor-seeds/seeds.py
ABLATE=${ABLATE:-cgn g6d}
for est in cgn g6d; do
  [ -d "$D/records/$est" ] || { echo "run.sh: $D/records/$est missing: run the paper_setting demo first" >&2; exit 2; }
  $PY $SEEDS --out "$S/$est" --world "$D/world" --records "$D/records/$est" --no-prep --seeds 1,2 \
      --demo-config configs/demo.py:paper_setting
  case " $ABLATE " in *" $est "*) ;; *) continue ;; esac
  # the point branch alone over the same 3 seeds; the depth branch alone, seed 0
  for mode_seeds in points:0,1,2 depth:0; do
    mode=${mode_seeds%%:*}
    $PY $SEEDS --out "$S/$mode/$est" --world "$D/world" --records "$D/records/$est" --no-prep --seeds "${mode_seeds#*:}" \
        --demo-config configs/demo.py:paper_setting --train-override=--config.model.mode=$mode
  done
  for cam in kinect realsense; do
    cmp="$D/supervisor/$est/$cam/sweep_compare"
    [ -f "$cmp/sweep.json" ] || $PY -m gsj.cli sweep --workdir "$D/supervisor/$est/$cam" \
        --compare points="$S/points/$est/supervisor/$cam/seed_0" depth="$S/depth/$est/supervisor/$cam/seed_0" --out "$cmp"
  done
done
$PY experiments/paper-setting/collect.py --run "$D" --seeds-out "$S" --variant points="$S/points" --out "$OUT"
