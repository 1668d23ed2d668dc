"""Overconfidence records from the 6-DOF GraspNet estimator: configs/prep.py with configs/graspnet6dof.py as its estimator.

Run (after `gsj g6d-train ... --config.network=vae --workdir VAE` and `... --config.network=evaluator
--workdir EVAL`, docs/g6d-train.md):
  gsj prep --config configs/prep_g6d.py:quick --config.data_root=W --config.camera=kinect \
      --config.estimator.graspnet6dof.vae=VAE --config.estimator.graspnet6dof.evaluator=EVAL \
      --config.estimator.graspnet6dof.mode=evaluator --out runs/records/kinect_g6d
It prints what gsj prep prints (configs/prep.py), the records under
OUT/tfds/gsj_overconfidence/kinect_graspnet6dof/1.0.0/.
Presets: those of configs/prep.py (quick, tiny, paper, synthetic); the estimator section is
configs/graspnet6dof.py's default (configs/estimator.py's gripper and seed, `name` = graspnet6dof,
its `graspnet6dof` section with mode `refined`), so every key of configs/graspnet6dof.py can be
overridden under --config.estimator.
"""

import importlib.util
from pathlib import Path


def _load(name: str):
    path = Path(__file__).resolve().with_name(name)
    spec = importlib.util.spec_from_file_location(f"gsj_config_{path.stem}_for_prep_g6d", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def get_config(preset=None):
    c = _load("prep.py").get_config(preset)
    c.estimator = _load("graspnet6dof.py").get_config("refined")
    return c
