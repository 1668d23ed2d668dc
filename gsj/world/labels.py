"""Writes a world's dense grasp labels and collision labels (GraspNet-1Billion files), resumably.

  grasp_label/%03d_labels.npz                       per model: points (Np, 3), offsets
                                                    (Np, 300, 12, 4, 3) angle/depth/width,
                                                    scores (Np, 300, 12, 4), all float32
  collision_label/scene_%04d/collision_labels.npz   per scene: arr_i (Np_i, 300, 12, 4) bool
                                                    of the scene's i-th object (object_id_list order)
  scenes/scene_%04d/<camera>/rect/%04d.npy          per view: GraspNet's planar rectangle labels
                                                    (M, 7) float32 (gsj.world.rect_labels; config
                                                    key rect_labels)

Two Beam pipelines (the DirectRunner by default, like ``gsj prep``): one unit per object, then
one per scene (a scene needs its objects' grasp points and offsets). Each unit writes its file
under a temporary name, renames it, then writes its done marker (``grasp_label/.gsj_done/%03d.json``,
``collision_label/.gsj_done/scene_%04d.json``); ``--resume`` redoes only units without a marker
and refuses a different config (``grasp_label/labels.json``). The .npz files are zip archives
written with fixed timestamps, so the same world and config give the same bytes.
"""

from __future__ import annotations

import functools
import io
import json
import time
import zipfile
from pathlib import Path

import numpy as np

from gsj import atomic, configlib
from gsj.errors import GsjError
from gsj.world import graspnet
from gsj.testhooks import kill_after

LABELS_JSON = "labels.json"


def grasp_label_path(root, object_id: int) -> Path:
    return Path(root) / "grasp_label" / f"{int(object_id):03d}_labels.npz"


def collision_label_path(root, scene: int) -> Path:
    return Path(root) / "collision_label" / f"scene_{int(scene):04d}" / "collision_labels.npz"


def object_marker(root, object_id: int) -> Path:
    return Path(root) / "grasp_label" / ".gsj_done" / f"{int(object_id):03d}.json"


def scene_marker(root, scene: int) -> Path:
    return Path(root) / "collision_label" / ".gsj_done" / f"scene_{int(scene):04d}.json"


def encode_npz(arrays: dict[str, np.ndarray]) -> bytes:
    """np.savez_compressed's format with a fixed timestamp (deterministic bytes), no pickle."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.ascontiguousarray(arr), allow_pickle=False)
    return buf.getvalue()


def _gripper(cfg):
    from gsj.grasps.gripper import gripper_from_config
    from gsj.labels.config import resolve_config

    scene = resolve_config(cfg["scene"])
    return scene, gripper_from_config(scene.gripper)


def _mesh(root, object_id: int):
    mesh = graspnet.load_meshes(root, [object_id])[int(object_id)]
    if not mesh.is_watertight:
        raise GsjError(f"{graspnet.model_path(root, object_id)}: model {int(object_id)} is not a watertight "
                       "mesh: its inside is undefined, so its grasps cannot be labelled; repair or drop it")
    return mesh


def label_object(root, cfg: dict, object_id: int) -> dict:
    """Labels one model and writes grasp_label/%03d_labels.npz and its marker; returns counts."""
    from gsj.labels import dense

    t0 = time.perf_counter()
    scene, gripper = _gripper(cfg)
    mesh = _mesh(root, object_id)
    points = dense.sample_grasp_points(mesh, float(cfg["grasp_point_spacing_m"]),
                                       seed=int(cfg["seed"]) * 1000 + int(object_id))
    lab = dense.dense_object_labels(
        mesh, points, depths=tuple(cfg["depths_m"]), num_views=int(cfg["num_views"]),
        num_angles=int(cfg["num_angles"]), max_width=gripper.max_width,
        width_margin_m=float(cfg["width_margin_m"]), friction_grid=tuple(cfg["friction_grid"]),
        chunk_grasps=int(cfg["chunk_grasps"]), mode=scene.mode)
    atomic.write_bytes(grasp_label_path(root, object_id), encode_npz(
        {"points": points.astype(np.float32), "offsets": lab["offsets"], "scores": lab["scores"]}))
    seconds = time.perf_counter() - t0
    n = int(lab["scores"].size)
    atomic.write_json(object_marker(root, object_id), dict(points=int(len(points)), grasps=n, seconds=seconds))
    return dict(kind="object", id=int(object_id), points=int(len(points)), grasps=n, seconds=seconds)


def read_grasp_label(root, object_id: int):
    """(points (Np, 3), offsets (Np, V, A, D, 3), scores (Np, V, A, D)) of one model."""
    path = grasp_label_path(root, object_id)
    if not path.is_file():
        raise GsjError(f"{path}: grasp labels of object {int(object_id)} are missing (run 'gsj world-labels')")
    with np.load(path, allow_pickle=False) as f:
        return f["points"], f["offsets"], f["scores"]


def scene_objects_in_table(root, scene: int):
    """(object ids (n,), T_table_obj (n, 4, 4)) of a scene from its first view (either camera)."""
    for camera in graspnet.CAMERAS:
        views = graspnet.view_ids(root, scene, camera) if graspnet.camera_dir(root, scene, camera).is_dir() else []
        if views:
            v = graspnet.load_view(root, scene, camera, views[0])
            return v.object_ids, v.T_table_cam @ v.poses
    raise GsjError(f"{graspnet.scene_dir(root, scene)}: scene {scene} has no view to read its object poses from")


def label_scene(root, cfg: dict, scene: int) -> dict:
    """Collision labels of one scene -> collision_label/scene_%04d/collision_labels.npz + marker."""
    from gsj.labels import dense
    from gsj.labels.evaluate import model_points
    from gsj.labels.scene_points import table_points

    t0 = time.perf_counter()
    c, gripper = _gripper(cfg)
    ids, T_table_obj = scene_objects_in_table(root, scene)
    meshes = graspnet.load_meshes(root, ids)
    pts = []
    for oid, T in zip(ids.tolist(), T_table_obj):
        p = model_points(meshes[oid], c)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
    if c.with_table:
        pts.append(table_points(c.table_size, c.table_thickness, c.table_grid))
    objects = []
    for oid, T in zip(ids.tolist(), T_table_obj):
        points, offsets, _ = read_grasp_label(root, oid)
        objects.append((points, offsets, T))
    labels = dense.scene_collision_labels(objects, np.concatenate(pts) if pts else np.zeros((0, 3)), gripper)
    atomic.write_bytes(collision_label_path(root, scene),
                       encode_npz({f"arr_{i}": lab for i, lab in enumerate(labels)}))
    seconds = time.perf_counter() - t0
    n = int(sum(lab.size for lab in labels))
    atomic.write_json(scene_marker(root, scene), dict(objects=len(labels), grasps=n, seconds=seconds))
    return dict(kind="scene", id=int(scene), grasps=n, seconds=seconds)


def _check_labels_dir(root: Path, cfg: dict, resume: bool) -> None:
    manifest = root / "grasp_label" / LABELS_JSON
    existing = [d for d in (root / "grasp_label", root / "collision_label") if d.is_dir() and any(d.iterdir())]
    if not existing:
        return
    if not resume:
        raise GsjError(f"{existing[0]}: labels exist already; pass --resume to continue an interrupted "
                       "'gsj world-labels' run, or delete grasp_label/ and collision_label/ to relabel")
    if not manifest.is_file():
        raise GsjError(f"{existing[0]}: not written by 'gsj world-labels' (no {manifest.name}); cannot resume")
    try:
        old = json.loads(manifest.read_text())
    except (OSError, ValueError) as e:
        raise GsjError(f"{manifest}: unreadable ({e}); cannot resume") from e
    if old.get("config") != cfg:
        diff = sorted(k for k in set(old.get("config", {})) | set(cfg) if old.get("config", {}).get(k) != cfg.get(k))
        raise GsjError(f"{manifest}: --resume with a different labels config than the one these labels were "
                       f"started with (keys differ: {', '.join(diff)}); use the same config or relabel")


def _unit(fn, unit):
    result = fn(unit)
    kill_after("GSJ_TEST_KILL_AFTER_UNITS")  # tests: SIGKILL after the N-th done marker (the --resume tests)
    return result


def _run_beam(fn, units: list, beam_options) -> None:
    """Runs fn on every unit in a Beam pipeline (each unit writes its own files and marker)."""
    if not units:
        return
    import logging

    import apache_beam as beam
    from apache_beam.options.pipeline_options import PipelineOptions

    logging.getLogger("apache_beam").setLevel(logging.WARNING)
    logging.getLogger().addFilter(lambda r: not str(r.msg).startswith("apitools not found"))
    with beam.Pipeline(options=PipelineOptions(list(beam_options))) as p:
        _ = (p | "units" >> beam.Create(units, reshuffle=False)
             | "label" >> beam.Map(functools.partial(_unit, fn)))


def label_world(root, cfg, *, resume: bool = False, beam_options=()) -> dict:
    """Writes every missing grasp_label and collision_label file of a world; returns a summary."""
    from gsj.world.generate import remove_stale_temporaries

    t0 = time.perf_counter()
    root = Path(root)
    if not (root / "scenes").is_dir() or not (root / "models").is_dir():
        raise GsjError(f"--root {root}: not a GraspNet-1Billion root (needs scenes/ and models/; "
                       "generate one with 'gsj world')")
    cfg = json.loads(configlib.config_to_json(cfg))
    _check_values(cfg)
    _check_labels_dir(root, cfg, resume)
    for d in ("grasp_label", "collision_label"):
        if (root / d).is_dir():
            remove_stale_temporaries(root / d)
    scenes = graspnet.scene_ids(root)
    ids = sorted({int(i) for s in scenes for i in (graspnet.scene_dir(root, s) / "object_id_list.txt")
                  .read_text().split()})
    for oid in ids:  # refuse before anything is written: one line naming the model
        _mesh(root, oid)
    if cfg["scene"].get("mode") == "graspnetapi":
        from gsj.world.consumers import coarse_models

        coarse = coarse_models(root)
        if coarse:
            raise GsjError(f"{coarse[0]}; labels mode graspnetapi takes these vertices as the object's "
                           f"cloud ({len(coarse)} such model(s)); or label with --config.scene.mode=exact")
    atomic.write_json(root / "grasp_label" / LABELS_JSON, dict(config=cfg, format="GraspNet-1Billion"))
    todo_obj = [i for i in ids if not (object_marker(root, i).is_file() and grasp_label_path(root, i).is_file())]
    todo_scn = [s for s in scenes if not (scene_marker(root, s).is_file() and collision_label_path(root, s).is_file())]
    _run_beam(functools.partial(label_object, str(root), cfg), todo_obj, beam_options)
    _run_beam(functools.partial(label_scene, str(root), cfg), todo_scn, beam_options)
    # third stage: GraspNet's planar rect/%04d.npy of every view (gsj.world.rect_labels)
    from gsj.world import rect_labels

    todo_rect = [s for s in scenes if not rect_labels.rects_done(root, s)] if cfg.get("rect_labels", True) else []
    _run_beam(functools.partial(rect_labels.label_scene_rects, str(root), cfg), todo_rect, beam_options)
    obj = [json.loads(object_marker(root, i).read_text()) for i in ids]
    scn = [json.loads(scene_marker(root, s).read_text()) for s in scenes]
    return dict(root=str(root), objects=len(ids), scenes=len(scenes), labelled_objects=len(todo_obj),
                labelled_scenes=len(todo_scn), points=sum(o["points"] for o in obj),
                grasps=sum(o["grasps"] for o in obj), object_seconds=sum(o["seconds"] for o in obj),
                collision_grasps=sum(s["grasps"] for s in scn), scene_seconds=sum(s["seconds"] for s in scn),
                rect_scenes=len(todo_rect), **rect_labels.rect_summary(root, scenes),
                seconds=time.perf_counter() - t0)


def _check_values(cfg: dict) -> None:
    def need(ok, key, what):
        if not ok:
            raise GsjError(f"config key {key}={cfg.get(key)!r}: {what}")

    need(float(cfg["grasp_point_spacing_m"]) > 0, "grasp_point_spacing_m", "must be > 0 (metres)")
    need(int(cfg["num_views"]) >= 1, "num_views", "must be >= 1 (graspnetAPI and graspnet-baseline read 300)")
    need(int(cfg["num_angles"]) >= 1, "num_angles", "must be >= 1 (GraspNet: 12)")
    need(len(cfg["depths_m"]) >= 1 and all(float(d) > 0 for d in cfg["depths_m"]), "depths_m",
         "give positive depths in metres (GraspNet: 0.01, 0.02, 0.03, 0.04)")
    need(float(cfg["width_margin_m"]) >= 0, "width_margin_m", "must be >= 0")
    need(len(cfg["friction_grid"]) >= 1 and all(float(m) > 0 for m in cfg["friction_grid"]), "friction_grid",
         "give positive friction levels")
    need(int(cfg["chunk_grasps"]) >= 1, "chunk_grasps", "must be >= 1")
    need(isinstance(cfg.get("rect_labels", True), bool), "rect_labels", "must be True or False")
    need(0 < float(cfg.get("rect_max_friction", 1.0)) <= 10, "rect_max_friction",
         "must be a friction coefficient in (0, 10] (GraspNet's rect labels: 1.0)")
    from gsj.labels.config import resolve_config

    resolve_config(cfg["scene"])
