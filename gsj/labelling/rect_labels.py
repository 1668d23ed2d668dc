"""Writes a labelled world's planar rectangle labels, ``scenes/scene_%04d/<camera>/rect/%04d.npy``.

One unit per scene (the third stage of ``gsj world-labels``, after grasp_label/ and
collision_label/): for every view of both cameras, the scene's dense labels become that view's
GraspNet-1Billion rectangle file (``gsj.rects.graspnet.view_rect_grasps``: what graspnetAPI's
``exam_generate_rectangle_grasp.py`` writes). Each file is written under a temporary name and
renamed; the scene's marker (``collision_label/.gsj_done/rect_scene_%04d.json``, so deleting
collision_label/ to relabel redoes them) comes last, so ``--resume`` redoes only unfinished
scenes. ``np.save`` of the same labels gives the same bytes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from gsj import atomic, graspnet
from gsj.errors import GsjError
from gsj.graspnet import rect_path
from gsj.rects.graspnet import view_rect_grasps


def rect_marker(root, scene: int) -> Path:
    return Path(root) / "collision_label" / ".gsj_done" / f"rect_scene_{int(scene):04d}.json"


def scene_views(root, scene: int) -> list[tuple[str, int]]:
    """(camera, view) of every view of a scene with an annotation (what loadGrasp reads)."""
    out = []
    for camera in graspnet.CAMERAS:
        if graspnet.camera_dir(root, scene, camera).is_dir():
            out += [(camera, v) for v in graspnet.view_ids(root, scene, camera)
                    if graspnet.annotation_path(root, scene, camera, v).is_file()]
    return out


def rects_done(root, scene: int) -> bool:
    return rect_marker(root, scene).is_file() and all(
        rect_path(root, scene, c, v).is_file() for c, v in scene_views(root, scene))


def label_scene_rects(root, cfg: dict, scene: int) -> dict:
    """Every view's rect/%04d.npy of one scene, then its marker; returns counts and seconds."""
    t0 = time.perf_counter()
    ids, _ = graspnet.scene_objects_in_table(root, scene)  # the order of collision_labels.npz's arr_i
    collision = graspnet.read_collision_labels(root, scene, ids)
    labels = {int(oid): graspnet.read_grasp_label(root, oid) for oid in ids.tolist()}
    max_friction = float(cfg.get("rect_max_friction", 1.0))
    n_views = n_rects = 0
    K_of = {}
    for camera, view in scene_views(root, scene):
        if camera not in K_of:
            K_of[camera] = graspnet.load_npy(graspnet.camera_dir(root, scene, camera) / "camK.npy",
                                              "camera intrinsics", (3, 3)).reshape(3, 3)
        obj_ids, T_cam_obj = graspnet.read_annotation(graspnet.annotation_path(root, scene, camera, view))
        objects = []
        for oid, T in zip(obj_ids.tolist(), T_cam_obj):
            if oid not in labels:
                raise GsjError(f"{graspnet.annotation_path(root, scene, camera, view)}: object {oid} is not "
                               f"in scene {scene}'s object_id_list.txt / collision labels")
            points, offsets, scores = labels[oid]
            objects.append((oid, points, offsets, scores, collision[oid], T))
        rects = view_rect_grasps(objects, K_of[camera], max_friction=max_friction)
        atomic.save_npy(rect_path(root, scene, camera, view), rects)
        n_views += 1
        n_rects += len(rects)
    seconds = time.perf_counter() - t0
    atomic.write_json(rect_marker(root, scene), dict(views=n_views, rects=n_rects, seconds=seconds))
    return dict(kind="rect", id=int(scene), views=n_views, rects=n_rects, seconds=seconds)


def rect_summary(root, scenes) -> dict:
    """Totals of the rect markers present: views, rects, seconds."""
    marks = [json.loads(rect_marker(root, s).read_text()) for s in scenes if rect_marker(root, s).is_file()]
    return dict(rect_views=sum(m["views"] for m in marks), rects=sum(m["rects"] for m in marks),
                rect_seconds=sum(m["seconds"] for m in marks))
