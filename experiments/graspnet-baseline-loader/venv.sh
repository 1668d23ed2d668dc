#!/usr/bin/env bash
# Builds the venv in which graspnet-baseline's own data loader runs on a generated world
# (tests/test_graspnet_baseline_loader.py, run_loader.py beside this script).
#
#   bash experiments/graspnet-baseline-loader/venv.sh [VENV_DIR]     (default: .venv-graspnet-baseline)
#
# It installs torch (CPU wheel from download.pytorch.org) and what the loader imports (numpy,
# scipy, Pillow, tqdm; no open3d: the loader and the tolerance script do not import it), then puts
# graspnet-baseline's files the loader needs, unmodified, at a pinned commit, into
# VENV_DIR/graspnet-baseline/ (its LICENSE with them: noncommercial research use; they are not
# copied into this repository):
#   dataset/graspnet_dataset.py  (GraspNetDataset, load_grasp_labels, collate_fn)
#   dataset/generate_tolerance_label.py  (the tolerance labels the loader opens)
#   utils/data_utils.py, train.py (read for its settings; not run: it needs the CUDA extensions)
# They come from the git directory in GRASPNET_BASELINE_GIT if set (a clone or mirror of
# github.com/graspnet/graspnet-baseline holding that commit), else from raw.githubusercontent.com.
# The loader does `from torch._six import container_abcs` (torch._six is gone since torch 2.0;
# container_abcs since 1.9): the venv gets a shim module torch/_six.py with
# `container_abcs = collections.abc`, in this venv only. Downloads (PyPI, PyTorch, GitHub) only
# here; nothing of gsj depends on this venv.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="${1:-$ROOT/.venv-graspnet-baseline}"
PY="${PYTHON:-python3}"
COMMIT=280c215129f759ed8649cb4e89fc5dfee55f4f80
STAMP="$VENV/.graspnet-baseline-$COMMIT-ok"
if [ -f "$STAMP" ]; then
  echo "graspnet-baseline venv ready: $VENV"
  exit 0
fi
test -x "$VENV/bin/python" || "$PY" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
"${PIP[@]}" --upgrade pip
# torch's CPU wheel from PyTorch's index; where that index cannot be reached, from a local wheel
# folder (TORCH_FIND_LINKS, default pip's find-links /opt/wheels) holding a torch-*+cpu wheel.
if ! "${PIP[@]}" --retries 1 --timeout 20 torch --index-url https://download.pytorch.org/whl/cpu; then
  echo "download.pytorch.org not reachable: torch's CPU wheel from ${TORCH_FIND_LINKS:-/opt/wheels}"
  "${PIP[@]}" filelock typing-extensions sympy networkx jinja2 fsspec
  "${PIP[@]}" --no-index --find-links "${TORCH_FIND_LINKS:-/opt/wheels}" torch
fi
"${PIP[@]}" numpy scipy Pillow tqdm
"$VENV/bin/python" -c "import torch; assert torch.version.cuda is None, torch.__version__; print('torch', torch.__version__, 'CPU')"

SRC="$VENV/graspnet-baseline"
mkdir -p "$SRC/dataset" "$SRC/utils"
for f in LICENSE dataset/graspnet_dataset.py dataset/generate_tolerance_label.py utils/data_utils.py train.py; do
  if [ -n "${GRASPNET_BASELINE_GIT:-}" ]; then
    git --git-dir="$GRASPNET_BASELINE_GIT" show "$COMMIT:$f" > "$SRC/$f.tmp"
  else
    curl -fsSL "https://raw.githubusercontent.com/graspnet/graspnet-baseline/$COMMIT/$f" -o "$SRC/$f.tmp"
  fi
  mv "$SRC/$f.tmp" "$SRC/$f"
done
echo "$COMMIT" > "$SRC/COMMIT"

# torch._six shim (this venv only)
TORCH_DIR="$("$VENV/bin/python" -c 'import os, torch; print(os.path.dirname(torch.__file__))')"
if [ ! -f "$TORCH_DIR/_six.py" ]; then
  cat > "$TORCH_DIR/_six.py" <<'PYEOF'
# Shim written by gsj's experiments/graspnet-baseline-loader/venv.sh: torch._six was removed in
# torch 2.0 (container_abcs already in 1.9); graspnet-baseline's loader imports it.
import collections.abc as container_abcs  # noqa: F401
string_classes = (str, bytes)
PYEOF
fi
"$VENV/bin/python" -c "
import sys; sys.path.insert(0, '$SRC/dataset')
import torch, graspnet_dataset as g
print('torch', torch.__version__, '| graspnet-baseline loader', g.__file__)"
touch "$STAMP"
echo "graspnet-baseline venv ready: $VENV"
