"""graspnetAPI 1.2.11's eval_scene on a dump folder: runs INSIDE the graspnetAPI venv.

    .venv-graspnetapi/bin/python experiments/graspnetapi-agreement/_graspnetapi_ap.py JOB.json

JOB.json: ``{"root": DIR, "dump": DIR, "camera": C, "scenes": {"<id>": [views]}, "out": DIR}``.
``GraspNetEval.eval_scene``'s body, verbatim, with two changes that touch no arithmetic: the views
are the ones listed (a generated world need not have 256), and the models are read as
``_graspnetapi_eval.py`` reads them (the PLY's vertices with trimesh instead of open3d's
read_point_cloud, no dex_models pickle cache). eval_grasp, collision_detection, get_grasp_score,
GraspGroup (its NMS: grasp_nms) are graspnetAPI's own. Writes ``<out>/scene_%04d.npy`` (V, 50, 6)
accuracies and ``<out>/result.json`` (wall and CPU seconds per scene, models included, and of its
model loading alone).
.npy / .json only (no pickle).
"""

import json
import os
import sys
import time

import numpy as np


def main(job_path: str) -> int:
    from graspnetAPI.grasp import GraspGroup
    from graspnetAPI.utils.config import get_config
    from graspnetAPI.utils.eval_utils import (create_table_points, eval_grasp, get_scene_name, load_dexnet_model,
                                              parse_posevector, transform_points, voxel_sample_points)
    from graspnetAPI.utils.xmlhandler import xmlReader
    import trimesh

    job = json.load(open(job_path))
    root, dump, camera, out = job["root"], job["dump"], job["camera"], job["out"]
    os.makedirs(out, exist_ok=True)
    timing = {}
    TOP_K = 50
    max_width = 0.1
    for scene_id, views in job["scenes"].items():
        scene_id = int(scene_id)
        t0, c0 = time.perf_counter(), time.process_time()
        config = get_config()
        table = create_table_points(1.0, 1.0, 0.05, dx=-0.5, dy=-0.5, dz=-0.05, grid_size=0.008)
        list_coe_of_friction = [0.2, 0.4, 0.6, 0.8, 1.0, 1.2]
        scene_dir = os.path.join(root, 'scenes', get_scene_name(scene_id), camera)
        reader = xmlReader(os.path.join(scene_dir, 'annotations', '%04d.xml' % (views[0],)))
        obj_list = [parse_posevector(p)[0] for p in reader.getposevectorlist()]
        model_list, dexmodel_list = [], []
        for obj_idx in obj_list:
            d = os.path.join(root, 'models', '%03d' % obj_idx)
            model_list.append(np.asarray(trimesh.load(os.path.join(d, 'nontextured.ply'), force='mesh',
                                                      process=False).vertices, dtype=np.float64))
            dexmodel_list.append(load_dexnet_model(os.path.join(d, 'textured')))
        model_sampled_list = [voxel_sample_points(m, 0.008) for m in model_list]
        t_models, c_models = time.perf_counter() - t0, time.process_time() - c0
        scene_accuracy = []
        for ann_id in views:
            grasp_group = GraspGroup().from_npy(os.path.join(dump, get_scene_name(scene_id), camera, '%04d.npy' % (ann_id,)))
            reader = xmlReader(os.path.join(scene_dir, 'annotations', '%04d.xml' % (ann_id,)))
            pose_list = [parse_posevector(p)[1] for p in reader.getposevectorlist()]
            camera_pose = np.load(os.path.join(scene_dir, 'camera_poses.npy'))[ann_id]
            align_mat = np.load(os.path.join(scene_dir, 'cam0_wrt_table.npy'))
            table_trans = transform_points(table, np.linalg.inv(np.matmul(align_mat, camera_pose)))
            gg_array = grasp_group.grasp_group_array
            min_width_mask = (gg_array[:, 1] < 0)
            max_width_mask = (gg_array[:, 1] > max_width)
            gg_array[min_width_mask, 1] = 0
            gg_array[max_width_mask, 1] = max_width
            grasp_group.grasp_group_array = gg_array
            grasp_list, score_list, collision_mask_list = eval_grasp(
                grasp_group, model_sampled_list, dexmodel_list, pose_list, config, table=table_trans,
                voxel_size=0.008, TOP_K=TOP_K)
            grasp_list = [x for x in grasp_list if len(x) != 0]
            score_list = [x for x in score_list if len(x) != 0]
            collision_mask_list = [x for x in collision_mask_list if len(x) != 0]
            if len(grasp_list) == 0:
                scene_accuracy.append(np.zeros((TOP_K, len(list_coe_of_friction))))
                continue
            grasp_list, score_list, collision_mask_list = (np.concatenate(grasp_list), np.concatenate(score_list),
                                                           np.concatenate(collision_mask_list))
            grasp_confidence = grasp_list[:, 0]
            indices = np.argsort(-grasp_confidence)
            grasp_list, score_list, collision_mask_list = grasp_list[indices], score_list[indices], collision_mask_list[indices]
            grasp_accuracy = np.zeros((TOP_K, len(list_coe_of_friction)))
            for fric_idx, fric in enumerate(list_coe_of_friction):
                for k in range(0, TOP_K):
                    if k + 1 > len(score_list):
                        grasp_accuracy[k, fric_idx] = np.sum(((score_list <= fric) & (score_list > 0)).astype(int)) / (k + 1)
                    else:
                        grasp_accuracy[k, fric_idx] = np.sum(((score_list[0:k + 1] <= fric) & (score_list[0:k + 1] > 0)).astype(int)) / (k + 1)
            scene_accuracy.append(grasp_accuracy)
        np.save(os.path.join(out, 'scene_%04d.npy' % scene_id), np.array(scene_accuracy), allow_pickle=False)
        timing[str(scene_id)] = dict(wall=time.perf_counter() - t0, cpu=time.process_time() - c0, views=len(views),
                                     models_wall=t_models, models_cpu=c_models)
        print(f"graspnetAPI eval_scene {scene_id}: {len(views)} views, AP {100 * np.mean(scene_accuracy):.2f}, "
              f"{timing[str(scene_id)]['wall']:.1f} s", flush=True)
    with open(os.path.join(out, 'result.json.tmp'), 'w') as f:
        json.dump(dict(scenes=timing), f)
    os.replace(os.path.join(out, 'result.json.tmp'), os.path.join(out, 'result.json'))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1]))
