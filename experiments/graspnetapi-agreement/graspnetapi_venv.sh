#!/usr/bin/env bash
# Builds graspnetAPI 1.2.11 (the reference for `graspnetapi_agreement.py`, beside this script) in its own venv.
#
#   bash experiments/graspnetapi-agreement/graspnetapi_venv.sh [VENV_DIR]      (default: .venv-graspnetapi; `make graspnetapi-venv`)
#
# graspnetAPI's own `pip install` is broken on current Python: its setup.py pins numpy==1.20.3,
# transforms3d==0.3.1 and open3d, which do not build on Python 3.11. So: its sdist from PyPI
# installed with --no-deps, its runtime dependencies by hand (current releases), autolab_core 1.1.1
# and grasp_nms 1.0.2 with --no-deps, and only these patches to graspnetAPI's source, none of them
# touching the evaluation's arithmetic:
#   * np.int -> int in dexnet's meshpy mesh.py and sdf.py (the alias is gone from numpy >= 1.24);
#   * `import open3d` optional: its only use on the evaluation path is voxel_sample_points (Open3D's
#     VoxelDownSample), replaced by the same operation in NumPy when open3d is absent (grid from
#     min_bound - v/2, per-voxel centroid);
#   * `import IPython` optional (debugging imports in dexnet).
# Downloads from PyPI (the one time this project fetches something for a benchmark); nothing of gsj
# depends on this venv.
set -euo pipefail
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
VENV="${1:-$ROOT/.venv-graspnetapi}"
PY="${PYTHON:-python3}"
STAMP="$VENV/.graspnetapi-1.2.11-ok"
if [ -f "$STAMP" ]; then
  echo "graspnetAPI venv ready: $VENV"
  exit 0
fi
test -x "$VENV/bin/python" || "$PY" -m venv "$VENV"
PIP=("$VENV/bin/python" -m pip install --quiet --disable-pip-version-check)
"${PIP[@]}" --upgrade pip
# graspnetAPI's and autolab_core's imports on the evaluation path (opencv headless: no GUI needed)
"${PIP[@]}" numpy scipy scikit-image scikit-learn matplotlib trimesh transforms3d tqdm pillow \
  opencv-python-headless ruamel.yaml multiprocess setproctitle joblib colorlog cvxopt cython setuptools wheel
"${PIP[@]}" --no-deps autolab_core==1.1.1
"${PIP[@]}" --no-deps --no-build-isolation grasp_nms==1.0.2

WORK="$(mktemp -d)"
trap 'rm -rf "$WORK"' EXIT
"$VENV/bin/python" -m pip download --quiet --disable-pip-version-check graspnetAPI==1.2.11 --no-deps \
  --no-binary :all: -d "$WORK"
tar xzf "$WORK"/graspnetAPI-1.2.11.tar.gz -C "$WORK"
SRC="$WORK/graspnetAPI-1.2.11"
"$VENV/bin/python" "$HERE/_graspnetapi_patch.py" "$SRC/graspnetAPI"
"${PIP[@]}" --no-deps --no-build-isolation "$SRC"
"$VENV/bin/python" -c "import graspnetAPI.utils.eval_utils as e; print('graspnetAPI', e.__file__)"
touch "$STAMP"
echo "graspnetAPI venv ready: $VENV"
