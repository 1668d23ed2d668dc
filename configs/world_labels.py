"""Dense grasp labels and scene collision labels of a generated world (GraspNet-1Billion format).

Run (after gsj world):
  gsj world-labels --root runs/world_quick --config configs/world_labels.py:quick
writes grasp_label/%03d_labels.npz per model and collision_label/scene_%04d/collision_labels.npz
per scene, then prints a summary line such as
  world labels: 30 objects (4,126 grasp points, 59.4 M grasps), 8 scenes -> runs/world_quick (...)
Presets:
  quick     grasp points every 10 mm of surface (the quick world and the demo)
  graspnet  every 5 mm (GraspNet-1Billion's density is of this order; graspnet-baseline's loader then
            holds ~35 GiB for 87 models and train.py's 130 scenes: 7.5 mm fits 24 GiB, ~15 GiB;
            experiments/graspnet-baseline-loader/README.md)
  tiny      every 25 mm (unit tests)
The grid is graspnetAPI's: 300 views (generate_views), 12 angles, depths 0.01-0.04 m; the
scene points and gripper are the per-view labeller's (gsj.labels.config) in its mode
``graspnetapi`` (scene.mode), so the collision labels are its collision test in that mode.
"""

import ml_collections

from gsj.labels.config import default_config


def get_config(preset=None):
    preset = preset or "quick"
    c = ml_collections.ConfigDict()
    c.seed = 0
    c.grasp_point_spacing_m = 0.01   # one grasp point per voxel of this size on the surface
    # graspnetAPI's loadGrasp and graspnet-baseline hard-code 300 views x 12 angles x 4 depths.
    c.num_views = 300
    c.num_angles = 12
    c.depths_m = (0.01, 0.02, 0.03, 0.04)
    c.width_margin_m = 0.005         # jaw clearance each side beyond the farther contact
    c.friction_grid = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
    c.chunk_grasps = 400_000         # grasps per ray batch (memory ~ 300 B per grasp)
    # GraspNet's planar labels scenes/.../<camera>/rect/%04d.npy, as graspnetAPI's
    # exam_generate_rectangle_grasp.py makes them: non-colliding grasps with friction in
    # (0, rect_max_friction] whose approach is within 8.1 deg of the optical axis.
    c.rect_labels = True
    c.rect_max_friction = 1.0
    # The GT scene (model points, table) and the gripper of the per-view labeller, in mode
    # graspnetapi: GraspNet-format labels say what graspnetAPI 1.2.11's evaluation would (model
    # cloud = the PLY's vertices on Open3D's 8 mm grid, jaws closing to the centre, exits count;
    # exact normals). --config.scene.mode=exact gives gsj prep's exact ground truth instead.
    c.scene = default_config()
    c.scene.mode = "graspnetapi"
    if preset == "quick":
        pass
    elif preset == "graspnet":
        c.grasp_point_spacing_m = 0.005
    elif preset == "tiny":
        c.grasp_point_spacing_m = 0.025
    else:
        raise ValueError(f"unknown preset {preset!r} (known: quick, graspnet, tiny)")
    return c
