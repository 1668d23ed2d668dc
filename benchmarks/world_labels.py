"""Dense grasp labels (GraspNet-1Billion's grid) per second, their collision labels, and the cost of a world.

Run:  .venv/bin/python benchmarks/world_labels.py [--spacing 0.03] [--sample 3000]
Prints one JSON line. On the models of a generated world (configs/world.py:tiny's first 3
models: box, cylinder, ellipsoid):
- figures.dense_grasps_per_s: ``gsj.labels.dense.dense_object_labels`` (contacts on the exact
  mesh, min friction, width) over the full 300 x 12 x 4 grid of every grasp point;
- figures.collision_grasps_per_s: ``scene_collision_labels`` of those grid grasps in a scene
  (the 3 objects posed as in scene 0, plus the table slab);
- baseline.per_view_grasps_per_s: the per-view labeller ``gsj.labels.evaluate_view_grasps``
  (assignment, collision, empty and force closure: what gsj evaluate-grasps runs) on --sample
  grid grasps of the same objects, in a camera view of the same scene; ratio = dense / per-view.
  The dense path's labels agree with the per-view labeller's (``*_agreement`` figures).
- figures.tiny_world_labels_s: ``gsj.labelling.world_labels.label_world`` on that 1-scene world, wall clock
  (Beam DirectRunner included);
- projections: seconds for configs/world.py:quick (labels preset quick) and :graspnet (labels
  preset graspnet) from the grasp points their models get (sampled here) and the rates above.
Timing: one warm-up, then REPS rounds of dense, collision and per-view calls interleaved, medians.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from _common import REPS, emit, interleaved, median  # noqa: E402

from gsj import configlib  # noqa: E402
from gsj.grasps.gripper import GripperModel  # noqa: E402
from gsj.labels import dense  # noqa: E402
from gsj.labels.evaluate import cached_model_points, evaluate_view_grasps  # noqa: E402
from gsj.labels.scene_points import table_points  # noqa: E402
from gsj import graspnet  # noqa: E402
from gsj.world import objects  # noqa: E402
from gsj.world.generate import generate_world  # noqa: E402
from gsj.graspnet import scene_objects_in_table  # noqa: E402
from gsj.labelling.world_labels import label_world  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _config(name, **over):
    cfg = configlib.load_config(os.path.join(REPO, "configs", name))
    return configlib.apply_overrides(cfg, {k: str(v) for k, v in over.items()})


def _points_per_model(world_preset: str, spacing: float) -> tuple[list[int], float]:
    """Grasp points of every model of a world preset and its mean objects per scene."""
    cfg = _config(f"world.py:{world_preset}")
    meshes = objects.make_object_meshes(np.random.default_rng([int(cfg.seed), 0]), cfg)
    pts = [len(dense.sample_grasp_points(m, spacing)) for m in meshes.values()]
    return pts, 0.5 * (int(cfg.min_objects) + int(cfg.max_objects)), int(cfg.num_scenes)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--spacing", type=float, default=0.03, help="grasp point spacing of the timed models")
    ap.add_argument("--sample", type=int, default=3000, help="grid grasps the per-view labeller evaluates")
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="gsj_bench_labels_")
    root = os.path.join(tmp, "world")
    generate_world(_config("world.py:tiny", num_scenes=1, num_models=3, min_objects=3, max_objects=3),
                   root, progress=False)
    ids, T_table_obj = scene_objects_in_table(root, 0)
    meshes = graspnet.load_meshes(root, ids)
    gripper = GripperModel()
    lab_cfg = configlib.load_config(os.path.join(REPO, "configs", "world_labels.py:tiny"))
    sc = lab_cfg.scene
    pts = {o: dense.sample_grasp_points(meshes[o], args.spacing) for o in ids.tolist()}
    scene_pts = np.concatenate([cached_model_points(meshes[o], sc.voxel_size, sc.samples_per_voxel, sc.sample_seed)
                                @ T[:3, :3].T + T[:3, 3] for o, T in zip(ids.tolist(), T_table_obj)]
                               + [table_points(sc.table_size, sc.table_thickness, sc.table_grid)])
    labels = {}

    def run_dense():
        for o in ids.tolist():
            labels[o] = dense.dense_object_labels(meshes[o], pts[o])

    run_dense()
    objs = [(pts[o], labels[o]["offsets"], T) for o, T in zip(ids.tolist(), T_table_obj)]
    coll = {}

    def run_collision():
        coll["labels"] = dense.scene_collision_labels(objs, scene_pts, gripper)

    view = graspnet.load_view(root, 0, "kinect", 0)
    rng = np.random.default_rng(0)
    grids, sel_by = [], []
    for i, o in enumerate(view.object_ids.tolist()):
        g = dense.grid_grasp_arrays(pts[o], labels[o]["offsets"], view.poses[i])
        g[:, 16] = o
        sel = rng.choice(len(g), args.sample // len(ids), replace=False)
        grids.append(g[sel])
        sel_by.append((o, i, sel))
    sample = np.concatenate(grids)
    res = {}

    def run_per_view():
        res["r"] = evaluate_view_grasps(sample, view, meshes)

    times = interleaved({"dense": run_dense, "collision": run_collision, "per_view": run_per_view}, reps=REPS)
    n_dense = sum(lab["scores"].size for lab in labels.values())
    dense_rate = n_dense / median(times["dense"])
    coll_rate = n_dense / median(times["collision"])
    per_view_rate = len(sample) / median(times["per_view"])
    # agreement of the dense path with the per-view labeller on the sampled grasps
    mu_dense = np.concatenate([labels[o]["min_friction"].reshape(-1)[sel] for o, _, sel in sel_by])
    coll_dense = np.concatenate([coll["labels"][i].reshape(-1)[sel] for _, i, sel in sel_by])
    r = res["r"]
    both = np.isfinite(mu_dense) | np.isfinite(r["min_friction"])
    good_dense = (mu_dense <= 0.4)
    good_view = (r["min_friction"] <= 0.4)
    t0 = time.perf_counter()
    s = label_world(root, lab_cfg)
    world_s = time.perf_counter() - t0
    proj = {}
    for world_preset, labels_preset in (("quick", "quick"), ("graspnet", "graspnet")):
        spacing = float(configlib.load_config(os.path.join(REPO, "configs", f"world_labels.py:{labels_preset}"))
                        .grasp_point_spacing_m)
        per_model, objs_per_scene, n_scenes = _points_per_model(world_preset, spacing)
        grasps_obj = sum(per_model) * 14400
        grasps_scene = np.mean(per_model) * objs_per_scene * 14400 * n_scenes
        proj[world_preset] = dict(grasp_points=int(sum(per_model)), object_grasps=int(grasps_obj),
                                  object_s=grasps_obj / dense_rate, collision_grasps=int(grasps_scene),
                                  collision_s=grasps_scene / coll_rate,
                                  total_h=(grasps_obj / dense_rate + grasps_scene / coll_rate) / 3600)
    emit("world_labels",
         figures=dict(dense_grasps_per_s=round(dense_rate), collision_grasps_per_s=round(coll_rate),
                      grasps_timed=int(n_dense), tiny_world_labels_s=round(world_s, 2),
                      tiny_world_grasps=int(s["grasps"]),
                      collision_agreement=float((coll_dense == r["collision"]).mean()),
                      friction_agreement_at_0_4=float((good_dense == good_view)[both].mean()),
                      projection=proj),
         baseline=dict(per_view_grasps_per_s=round(per_view_rate), per_view_grasps=int(len(sample))),
         ratio=dict(dense_over_per_view=round(dense_rate / per_view_rate, 2),
                    collision_over_per_view=round(coll_rate / per_view_rate, 2)))


if __name__ == "__main__":
    main()
