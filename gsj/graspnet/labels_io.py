"""GraspNet-1Billion's label files: where they lie, how they are written and read.

  grasp_label/%03d_labels.npz                       per model: points (Np, 3), offsets
                                                    (Np, 300, 12, 4, 3) angle/depth/width,
                                                    scores (Np, 300, 12, 4), all float32
  collision_label/scene_%04d/collision_labels.npz   per scene: arr_i (Np_i, 300, 12, 4) bool
                                                    of the scene's i-th object (object_id_list order)
  scenes/scene_%04d/<camera>/rect/%04d.npy          per view: planar rectangle labels (M, 7) float32

The writers of these files (the Beam labellers of a generated world) are ``gsj.labelling``;
the .npz files are zip archives with fixed timestamps (``encode_npz``), so the same labels give
the same bytes.
"""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np

from gsj.errors import GsjError
from gsj.graspnet import layout
from gsj.graspnet.views import load_view


def grasp_label_path(root, object_id: int) -> Path:
    return Path(root) / "grasp_label" / f"{int(object_id):03d}_labels.npz"


def collision_label_path(root, scene: int) -> Path:
    return Path(root) / "collision_label" / f"scene_{int(scene):04d}" / "collision_labels.npz"


def rect_path(root, scene: int, camera: str, view: int) -> Path:
    return layout.camera_dir(root, scene, camera) / "rect" / f"{int(view):04d}.npy"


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


def read_grasp_label(root, object_id: int):
    """(points (Np, 3), offsets (Np, V, A, D, 3), scores (Np, V, A, D)) of one model."""
    path = grasp_label_path(root, object_id)
    if not path.is_file():
        raise GsjError(f"{path}: grasp labels of object {int(object_id)} are missing (run 'gsj world-labels')")
    with np.load(path, allow_pickle=False) as f:
        return f["points"], f["offsets"], f["scores"]


def read_collision_labels(root, scene: int, object_ids) -> dict:
    """{object id: (Np, V, A, D) bool} of a scene; ``object_ids`` in collision_labels.npz's order
    (``scene_objects_in_table``'s)."""
    path = collision_label_path(root, scene)
    if not path.is_file():
        raise GsjError(f"{path}: collision labels of scene {scene} are missing (run 'gsj world-labels')")
    with np.load(path, allow_pickle=False) as f:
        return {int(oid): f[f"arr_{i}"] for i, oid in enumerate(np.asarray(object_ids).tolist())}


def scene_objects_in_table(root, scene: int):
    """(object ids (n,), T_table_obj (n, 4, 4)) of a scene from its first view (either camera)."""
    for camera in layout.CAMERAS:
        views = layout.view_ids(root, scene, camera) if layout.camera_dir(root, scene, camera).is_dir() else []
        if views:
            v = load_view(root, scene, camera, views[0])
            return v.object_ids, v.T_table_cam @ v.poses
    raise GsjError(f"{layout.scene_dir(root, scene)}: scene {scene} has no view to read its object poses from")
