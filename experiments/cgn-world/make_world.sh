#!/bin/bash
# Contact-GraspNet's CPU training world (issue 27): 200 generated scenes (configs/world.py:cgn_train)
# and their GraspNet-format dense labels (configs/world_labels.py:tiny), in one resumable command:
#   bash experiments/cgn-world/make_world.sh W [WORKERS]
# Run it again after an interruption: finished views, models and scenes are kept (--resume).
# WORKERS (default 2): the world's render processes and the labels' Beam workers.
set -euo pipefail
cd "$(dirname "$0")/../.."
W=${1:?usage: make_world.sh W [WORKERS]}
N=${2:-2}
GSJ=${GSJ:-.venv/bin/gsj}
resume() { [ -n "$(ls -A "$1" 2>/dev/null)" ] && echo --resume || true; }
echo "make_world: start $(date -u +%FT%TZ)"
/usr/bin/time -f "make_world: world %e s wall, %U s user, %S s sys" \
  "$GSJ" world --config configs/world.py:cgn_train --out "$W" --workers "$N" --no-progress $(resume "$W")
/usr/bin/time -f "make_world: world-labels %e s wall, %U s user, %S s sys" \
  "$GSJ" world-labels --root "$W" --config configs/world_labels.py:tiny \
  --beam-option=--direct_num_workers="$N" --beam-option=--direct_running_mode=multi_processing \
  $(resume "$W/grasp_label")
echo "make_world: done $(date -u +%FT%TZ)"
