"""Overconfidence records from the Contact-GraspNet estimator: configs/prep.py with configs/cgn.py as its estimator.

Run (after `gsj cgn-train ... --workdir RUN`, or with the imported weights when checkpoint is ''):
  gsj prep --config configs/prep_cgn.py:quick --config.data_root=W --config.camera=kinect \
      --config.estimator.contact_graspnet.checkpoint=RUN --out runs/records/kinect_cgn
It prints what gsj prep prints (configs/prep.py), the records under
OUT/tfds/gsj_overconfidence/kinect_contact_graspnet/1.0.0/.
Presets: those of configs/prep.py (quick, tiny, paper, synthetic); the estimator section is
configs/cgn.py's (the antipodal estimator's gripper and seed, `name` = contact_graspnet and its
`contact_graspnet` settings), so every key of configs/cgn.py can be overridden under
--config.estimator.
"""

import importlib.util
from pathlib import Path


def _load(name: str):
    path = Path(__file__).resolve().with_name(name)
    spec = importlib.util.spec_from_file_location(f"gsj_config_{path.stem}_for_prep_cgn", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def get_config(preset=None):
    c = _load("prep.py").get_config(preset)
    c.estimator = _load("cgn.py").get_config("default")
    return c
