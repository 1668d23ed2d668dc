"""graspnetAPI 1.2.11's own evaluation of saved grasps: runs INSIDE the graspnetAPI venv.

    .venv-graspnetapi/bin/python experiments/graspnetapi-agreement/_graspnetapi_eval.py JOB.json

Called by ``graspnetapi_agreement.py`` beside it (which never imports graspnetAPI). JOB.json:
``{"root": DIR, "out": DIR, "views": [{"scene": s, "camera": c, "ann_id": v, "grasps": FILE.npy}]}``.
Reads and writes .npy / .json only (no pickle). Per view it does what ``GraspNetEval.eval_scene``
and ``eval_utils.eval_grasp`` do, with graspnetAPI's own functions, minus NMS and the top-k cut
(every grasp is evaluated, so each can be compared with gsj):

  * poses from the view's annotations/%04d.xml (xmlReader, parse_posevector), the table from
    create_table_points(1, 1, 0.05, -0.5, -0.5, -0.05, 0.008) through inv(cam0_wrt_table @
    camera_pose), models = the PLY's vertices through voxel_sample_points(0.008) (the vertices
    are read with trimesh, process=False: every vertex record, as open3d's read_point_cloud),
    dex-net models by load_dexnet_model(models/%03d/textured);
  * assignment by compute_closest_points over the posed model clouds;
  * collision_detection (outlier 0.05, empty_thresh 10, return_dexgrasps) -> empty, collision|empty,
    and a second call with empty_thresh=0 -> the raw collision (its collision mask alone);
  * get_grasp_score over fc_list 1.2 ... 0.2 with get_config()'s force-closure settings on every
    grasp that is not empty (eval_grasp skips colliding ones: we score them too, and combine).

Writes per view ``<out>/<k>_{object,collision,collision_or_empty,empty,score,contacts,no_contact}.npy``
(contacts: (N, 4, 3) p1, n1, p2, n2 from one close_fingers, NaN without contact; no_contact: why
none, see ``_no_contact_reason``) and
``<out>/result.json`` with the timings (seconds, wall and process CPU): model loading,
collision_detection, scoring.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np


def _vertices(path):
    import trimesh

    return np.asarray(trimesh.load(path, force="mesh", process=False).vertices, dtype=np.float64)


def _no_contact_reason(grasp, obj) -> int:
    """Why dex-net's close_fingers found no contact pair (diagnosis, graspnetAPI's own functions):
    1 = a jaw's line of action never enters the SDF's surface band (|sdf| < surface_thresh): no
    surface within half the width; 2 = every jaw line meets the band, but find_contact rejects a
    crossing (find_zero_crossing_quadratic returns None, which it does when the SDF is linear along
    the line: |quadratic coefficient| < 1e-10, as on a flat face); 3 = contacts found, a normal None."""
    from graspnetAPI.utils.dexnet.grasping.grasp import Grasp, ParallelJawPtGrasp3D

    n_samples = int(Grasp.samples_per_grid * float(obj.sdf.transform_pt_obj_to_grid(grasp.max_grasp_width_)) / 2)
    g1, g2 = grasp.endpoints
    found_all = True
    for start, axis in ((g1, grasp.axis_), (g2, -grasp.axis_)):
        loa = ParallelJawPtGrasp3D.create_line_of_action(start, axis, grasp.open_width, obj, n_samples,
                                                         min_width=grasp.close_width)
        if not any(obj.sdf.on_surface(p)[0] for p in loa):
            return 1
        found_all &= ParallelJawPtGrasp3D.find_contact(loa, obj)[0]
    return 3 if found_all else 2


def main(job_path: str) -> int:
    from graspnetAPI.utils.config import get_config
    from graspnetAPI.utils.dexnet.grasping.grasp_quality_config import GraspQualityConfigFactory
    from graspnetAPI.utils.eval_utils import (collision_detection, compute_closest_points,
                                              create_table_points, get_grasp_score, load_dexnet_model,
                                              parse_posevector, transform_points, voxel_sample_points)
    from graspnetAPI.utils.xmlhandler import xmlReader

    job = json.load(open(job_path))
    root, out = job["root"], job["out"]
    os.makedirs(out, exist_ok=True)
    config = get_config()
    fc_list = np.array([1.2, 1.0, 0.8, 0.6, 0.4, 0.2])
    fcq = {}
    for value_fc in fc_list:
        value_fc = round(value_fc, 2)
        config['metrics']['force_closure']['friction_coef'] = value_fc
        fcq[value_fc] = GraspQualityConfigFactory.create_config(config['metrics']['force_closure'])
    table = create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008)
    models, dexmodels = {}, {}
    results = []
    for k, v in enumerate(job["views"]):
        scene_dir = os.path.join(root, "scenes", "scene_%04d" % v["scene"], v["camera"])
        reader = xmlReader(os.path.join(scene_dir, "annotations", "%04d.xml" % v["ann_id"]))
        obj_list, pose_list = [], []
        for posevector in reader.getposevectorlist():
            obj_idx, mat = parse_posevector(posevector)
            obj_list.append(obj_idx)
            pose_list.append(mat)
        t0 = time.perf_counter()
        for obj_idx in obj_list:   # loaded once per model, as eval_scene does per scene
            if obj_idx not in models:
                d = os.path.join(root, "models", "%03d" % obj_idx)
                models[obj_idx] = voxel_sample_points(_vertices(os.path.join(d, "nontextured.ply")), 0.008)
                dexmodels[obj_idx] = load_dexnet_model(os.path.join(d, "textured"))
        t_models = time.perf_counter() - t0
        camera_pose = np.load(os.path.join(scene_dir, "camera_poses.npy"))[v["ann_id"]]
        align_mat = np.load(os.path.join(scene_dir, "cam0_wrt_table.npy"))
        table_trans = transform_points(table, np.linalg.inv(np.matmul(align_mat, camera_pose)))
        grasps = np.load(v["grasps"]).astype(np.float32).astype(np.float64)   # float64, as eval_scene hands them on after GraspGroup.nms
        n = len(grasps)

        t0, c0 = time.perf_counter(), time.process_time()
        model_trans = [transform_points(models[o], p) for o, p in zip(obj_list, pose_list)]
        seg = np.concatenate([np.full(len(m), i, np.int32) for i, m in enumerate(model_trans)])
        scene = np.concatenate(model_trans, axis=0)
        inst = seg[compute_closest_points(grasps[:, 13:16], scene)]
        scene = np.concatenate([scene, table_trans])
        grasp_list = [grasps[inst == i] for i in range(len(obj_list))]
        coll_list, empty_list, dex_list = collision_detection(
            grasp_list, model_trans, [dexmodels[o] for o in obj_list], pose_list, scene, outlier=0.05,
            empty_thresh=10, return_dexgrasps=True)
        t_collision, c_collision = time.perf_counter() - t0, time.process_time() - c0
        raw_list, _ = collision_detection(grasp_list, model_trans, [dexmodels[o] for o in obj_list],
                                          pose_list, scene, outlier=0.05, empty_thresh=0)

        obj = np.full(n, -1, np.int64)
        coll_or_empty = np.zeros(n, bool)
        empty = np.zeros(n, bool)
        collision = np.zeros(n, bool)
        score = np.full(n, -1.0)
        contacts = np.full((n, 4, 3), np.nan)
        reason = np.zeros(n, np.int64)
        t_score = c_score = 0.0
        for i, o in enumerate(obj_list):
            rows = np.flatnonzero(inst == i)
            if len(rows) == 0:
                continue
            obj[rows] = o
            coll_or_empty[rows] = coll_list[i]
            empty[rows] = empty_list[i]
            collision[rows] = raw_list[i]
            for r, g in zip(rows, dex_list[i]):
                if g is None:
                    continue
                t1, c1 = time.perf_counter(), time.process_time()
                score[r] = get_grasp_score(g, dexmodels[o], fc_list, fcq)
                t_score += time.perf_counter() - t1
                c_score += time.process_time() - c1
                found, cs = g.close_fingers(dexmodels[o], check_approach=False)  # diagnosis only
                if found and cs[0].normal is not None and cs[1].normal is not None:
                    contacts[r] = [cs[0].point, cs[0].normal, cs[1].point, cs[1].normal]
                else:
                    reason[r] = _no_contact_reason(g, dexmodels[o])
        for name, arr in (("object", obj), ("collision", collision), ("collision_or_empty", coll_or_empty),
                          ("empty", empty), ("score", score), ("contacts", contacts), ("no_contact", reason)):
            np.save(os.path.join(out, f"{k}_{name}.npy"), arr, allow_pickle=False)
        results.append(dict(n=int(n), t_models=t_models, t_collision=t_collision, t_score=t_score,
                            cpu_collision=c_collision, cpu_score=c_score))
        print(f"graspnetAPI: view {k}: {n} grasps, models {t_models:.2f} s, collision {t_collision:.3f} s, "
              f"scores {t_score:.2f} s", flush=True)
    with open(os.path.join(out, "result.json.tmp"), "w") as f:
        json.dump(dict(views=results, numpy=np.__version__), f)
    os.replace(os.path.join(out, "result.json.tmp"), os.path.join(out, "result.json"))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
