"""The 6-DOF GraspNet estimator (gsj.estimators.graspnet6dof): a trained VAE sampler + evaluator.

Train both networks first (docs/g6d-train.md), then

    gsj estimate --config configs/graspnet6dof.py --data-root W --camera kinect --scene 0 --view 0 \
        --out /tmp/g.npy --config.graspnet6dof.vae=runs/g6d_vae --config.graspnet6dof.evaluator=runs/g6d_eval

prints `scene 0 camera kinect view 0: N grasps on K objects (est score > 0.4: M) in T s`.
`gsj prep --config.estimator.name=graspnet6dof` reads the same section.

This is the estimator config of configs/estimator.py (gripper, seed, ...) with `name` set to
`graspnet6dof` and a `graspnet6dof` section. Presets: `refined` (default: samples, evaluator
gradient refinement, score = the evaluator's probability), `evaluator` (no refinement), `sampler`
(the VAE alone: score = its confidence; no evaluator needed).
"""

import importlib.util
from pathlib import Path

import ml_collections


def _estimator_config():
    path = Path(__file__).resolve().with_name("estimator.py")
    spec = importlib.util.spec_from_file_location("gsj_config_estimator_for_g6d", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.get_config()


def section():
    s = ml_collections.ConfigDict()
    s.vae = ""                     # a 'gsj g6d-train --config.network=vae' workdir
    s.evaluator = ""               # a 'gsj g6d-train --config.network=evaluator' workdir
    s.mode = "refined"             # 'sampler', 'evaluator' or 'refined'
    s.num_samples = 200            # latents drawn per object
    s.refine_steps = 10            # evaluator-gradient steps (the PyTorch port's refine_grasps default)
    s.refine_max_translation_m = 0.01  # alpha = min(this / |grad_t|, 1) (the PyTorch port's 0.01)
    s.min_object_points = 50       # fewer segmented pixels: the object is skipped (counted)
    s.width_margin_m = 0.01        # opening = the object's extent between the fingers + this (max width at most)
    # Off = the paper: the networks see one object's points, not the clutter around it. On: drop the
    # grasps whose gripper holds a point of the view's observed cloud (antipodal's check; what
    # graspnet-baseline's ModelFreeCollisionDetector does after its network).
    s.collision_check = False
    s.scene_voxel_m = 0.004        # the observed cloud's voxel for that check (antipodal's scene_voxel_m)
    s.min_score = 0.0
    s.nms_translation_m = 0.03
    s.nms_rotation_deg = 30.0
    s.max_per_object = 20
    s.max_per_view = 100
    return s


def get_config(preset=None):
    preset = preset or "refined"
    c = _estimator_config()
    c.name = "graspnet6dof"
    c.graspnet6dof = section()
    if preset in ("refined", "evaluator", "sampler"):
        c.graspnet6dof.mode = preset
    else:
        raise ValueError(f"unknown preset {preset!r}; choose refined, evaluator or sampler")
    return c
